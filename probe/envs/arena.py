"""Arenas: a flat floor for locomotion and the walled corridor of the paper.

Physics options are set here, once, for every PROBE scene: 0.005 s steps, pyramidal friction
cones, impratio 1 and no noslip iterations. GUIDE §4 measured elliptic cones with impratio 100
at about 3x the cost and composer's default noslip_iterations=5 at about 1.6x; neither is needed
for a trotting quadruped pushing boxes.
"""
from __future__ import annotations

from dataclasses import dataclass

from dm_control import composer

__all__ = ["PhysicsOptions", "FlatGround", "Corridor", "CorridorConfig", "WORLD_CONTYPE", "WORLD_CONAFFINITY"]

# World geoms (floor, walls, boxes) collide with each other and with the robot (contype 2).
WORLD_CONTYPE = 1
WORLD_CONAFFINITY = 3


@dataclass(frozen=True)
class PhysicsOptions:
    timestep: float = 0.005
    cone: str = "pyramidal"
    impratio: float = 1.0
    noslip_iterations: int = 0
    iterations: int = 20
    ls_iterations: int = 10


def _apply_options(root, options: PhysicsOptions):
    root.option.timestep = options.timestep
    root.option.cone = options.cone
    root.option.impratio = options.impratio
    root.option.noslip_iterations = options.noslip_iterations
    root.option.iterations = options.iterations
    root.option.ls_iterations = options.ls_iterations


class FlatGround(composer.Arena):
    """An infinite plane (visual extent ``size`` m)."""

    def _build(self, name: str = "flat", size: float = 20.0, options: PhysicsOptions = PhysicsOptions()):
        super()._build(name=name)
        _apply_options(self._mjcf_root, options)
        self._mjcf_root.asset.add(
            "texture", name="grid", type="2d", builtin="checker", width=256, height=256,
            rgb1=[0.35, 0.37, 0.4], rgb2=[0.3, 0.32, 0.35],
        )
        self._mjcf_root.asset.add("material", name="grid", texture="grid", texrepeat=[8, 8], reflectance=0.1)
        self._floor = self._mjcf_root.worldbody.add(
            "geom", name="floor", type="plane", size=[size, size, 0.1], material="grid",
            contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, friction=[1.0, 0.005, 0.0001],
            priority=1,  # foot-floor contacts use the floor's (randomised) friction; boxes outrank it
        )
        self._mjcf_root.worldbody.add("light", name="sun", pos=[0, 0, 4], dir=[0, 0, -1], directional=True)

    @property
    def floor(self):
        return self._floor


@dataclass(frozen=True)
class CorridorConfig:
    """Geometry of the corridor (m). Defaults from the authors' public implementation (GUIDE §2):
    side walls at y = ±1.05 (0.1 m thick, inner faces at ±1.0), back wall at x = -0.75, front
    wall at x = 4.5, goal region x > goal_x."""

    half_width: float = 1.0
    back_x: float = -0.75
    front_x: float = 4.5
    goal_x: float = 3.4
    wall_thickness: float = 0.1
    wall_height: float = 0.5

    def __post_init__(self):
        if not (self.back_x < 0 < self.goal_x < self.front_x):
            raise ValueError(
                f"CorridorConfig: need back_x < 0 < goal_x < front_x, got {self.back_x}, {self.goal_x}, {self.front_x}"
            )
        if self.half_width <= 0.3:
            raise ValueError(f"CorridorConfig.half_width must exceed the robot's width (0.3 m), got {self.half_width}")


class Corridor(FlatGround):
    """The paper's walled corridor; the robot starts at the origin facing +x."""

    def _build(self, config: CorridorConfig = CorridorConfig(), options: PhysicsOptions = PhysicsOptions(),
               name: str = "corridor"):
        super()._build(name=name, size=10.0, options=options)
        self._config = c = config
        t, h = c.wall_thickness, c.wall_height
        length = c.front_x - c.back_x
        cx = (c.front_x + c.back_x) / 2
        walls = {
            "wall_left": ([cx, c.half_width + t / 2, h / 2], [length / 2 + t, t / 2, h / 2]),
            "wall_right": ([cx, -c.half_width - t / 2, h / 2], [length / 2 + t, t / 2, h / 2]),
            "wall_back": ([c.back_x - t / 2, 0, h / 2], [t / 2, c.half_width + t, h / 2]),
            "wall_front": ([c.front_x + t / 2, 0, h / 2], [t / 2, c.half_width + t, h / 2]),
        }
        self._walls = [
            self._mjcf_root.worldbody.add(
                "geom", name=n, type="box", pos=p, size=s, rgba=[0.55, 0.55, 0.6, 1],
                contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
            )
            for n, (p, s) in walls.items()
        ]
        goal_len = c.front_x - c.goal_x
        # The goal region is drawn, never collided with.
        self._mjcf_root.worldbody.add(
            "geom", name="goal", type="box", pos=[c.goal_x + goal_len / 2, 0, 0.001],
            size=[goal_len / 2, c.half_width, 0.001], rgba=[0.6, 0.3, 0.8, 0.4], contype=0, conaffinity=0,
        )

    @property
    def config(self) -> CorridorConfig:
        return self._config

    @property
    def walls(self):
        return self._walls

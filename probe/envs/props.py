"""Box obstacles: movable (free body) or static (fixed to the world)."""
from __future__ import annotations

from dm_control import composer, mjcf

from probe.envs.arena import WORLD_CONAFFINITY, WORLD_CONTYPE

__all__ = ["Box"]

_COLOURS = {False: [0.95, 0.8, 0.1, 1.0], True: [0.85, 0.15, 0.15, 1.0]}  # movable yellow, static red


class Box(composer.Entity):
    """A box prop. Size, mass and friction are placeholders rewritten per episode in the compiled
    model (no recompilation); a static box has no joint, so nothing the robot does moves it.

    Args:
        static: fixed to the world if True, else attached with a free joint by the task.
        name: MJCF namespace of the prop.
    """

    def _build(self, static: bool, name: str = "box"):
        self._static = bool(static)
        self._mjcf_root = mjcf.RootElement(model=name)
        self._body = self._mjcf_root.worldbody.add("body", name="body")
        self._geom = self._body.add(
            "geom", name="geom", type="box", size=[0.2, 0.2, 0.2], mass=1.0, rgba=_COLOURS[self._static],
            contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, friction=[0.8, 0.005, 0.0001], condim=3,
            # Highest priority: every contact of the box (floor, robot) uses the box's own friction.
            priority=2,
        )

    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def static(self) -> bool:
        return self._static

    @property
    def body(self):
        return self._body

    @property
    def geom(self):
        return self._geom

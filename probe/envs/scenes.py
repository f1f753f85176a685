"""Scene sampling for the Easy / Medium / Hard corridors.

A scene is the set of boxes of one episode: for each obstacle slot, whether it is present,
whether it is static, its planar pose and size, and its mass and friction. Slots follow the
arena's layout: the first ``n_movable`` slots hold movable boxes, the rest static ones.

Ranges come from the authors' public implementation (GUIDE §2): movable boxes of mass
U(0.5, 1.5) kg at x ∈ [0.7, 2.0]; static boxes behind the movable one with a gap U(0, 0.35) m;
friction U(0.5, 1.2); orientation 0. Box depth along the corridor (``w``) is fixed at 0.4 m by
the authors; PROBE samples it (default 0.3–0.5 m) so that the ORM's shape estimate has two
dimensions to recover. Everything is drawn from the ``numpy.random.RandomState`` passed in.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from probe.errors import UserError

__all__ = ["DIFFICULTIES", "SCENE_KINDS", "SceneConfig", "Scene", "SceneError", "sample_scene", "N_OBSTACLES"]

DIFFICULTIES = ("easy", "medium", "hard")
# "empty" (no box) is not one of the paper's categories: it is for sanity checks and tests.
N_OBSTACLES = {"easy": 1, "medium": 2, "hard": 3, "empty": 0}
SCENE_KINDS = tuple(N_OBSTACLES)


class SceneError(UserError, ValueError):
    """A scene that cannot be sampled (bad difficulty, or boxes that cannot be placed)."""


@dataclass
class SceneConfig:
    """Ranges of the scene sampler (m, kg). ``half_width`` is the corridor's inner half width."""

    half_width: float = 1.0
    goal_x: float = 3.4
    movable_x: tuple[float, float] = (0.7, 2.0)
    movable_length: tuple[float, float] = (0.4, 1.7)
    static_length: tuple[float, float] = (0.4, 1.0)
    width: tuple[float, float] = (0.3, 0.5)
    height: float = 0.4
    static_gap: tuple[float, float] = (0.0, 0.35)
    mass: tuple[float, float] = (0.5, 1.5)
    friction: tuple[float, float] = (0.5, 1.2)
    # Probability that the single box of an Easy scene is static (the paper's Table I has both).
    easy_static_prob: float = 0.5
    # Narrowest free passage (m) left beside static boxes, so that the goal stays reachable.
    min_passage: float = 0.6
    # Free space kept between any box and the robot's start pose at the origin, and the goal.
    start_clearance: float = 0.45
    goal_clearance: float = 0.2
    max_tries: int = 200

    def __post_init__(self):
        for name in ("movable_x", "movable_length", "static_length", "width", "static_gap", "mass", "friction"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise SceneError(f"SceneConfig.{name}: low {lo} > high {hi}")


@dataclass
class Scene:
    """Boxes of one episode; every array has shape (n_slots,).

    ``x, y, yaw`` is the box centre's pose in the corridor frame (robot starts at the origin facing
    +x); ``w`` is the box's extent along its local x axis (along the corridor at yaw 0) and ``l``
    along its local y axis (across the corridor).
    """

    difficulty: str
    present: np.ndarray
    static: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    w: np.ndarray
    l: np.ndarray
    h: np.ndarray
    mass: np.ndarray
    friction: np.ndarray
    extras: dict = field(default_factory=dict)

    @property
    def n_slots(self) -> int:
        return self.present.shape[0]

    def pose_size(self) -> np.ndarray:
        """(n_slots, 5) array of (x, y, yaw, w, l)."""
        return np.stack([self.x, self.y, self.yaw, self.w, self.l], axis=-1)


def _empty(difficulty, n_movable, n_static, cfg):
    n = n_movable + n_static
    # Absent boxes are parked outside the corridor, spread out so they never touch.
    park_x = -3.0 - 1.5 * np.arange(n)
    return Scene(
        difficulty=difficulty,
        present=np.zeros(n, bool),
        static=np.arange(n) >= n_movable,
        x=park_x.astype(float),
        y=np.full(n, 3.0),
        yaw=np.zeros(n),
        w=np.full(n, 0.4),
        l=np.full(n, 0.4),
        h=np.full(n, cfg.height),
        mass=np.ones(n),
        friction=np.full(n, 0.8),
    )


def _overlaps(a, b, margin=0.02):
    """Axis-aligned overlap of two (x, y, w, l) boxes (orientation 0 at spawn)."""
    return abs(a[0] - b[0]) < (a[2] + b[2]) / 2 + margin and abs(a[1] - b[1]) < (a[3] + b[3]) / 2 + margin


def _passable(statics, cfg):
    """True if every row of static boxes leaves a gap >= min_passage somewhere across the corridor."""
    for i, s in enumerate(statics):
        row = [t for t in statics if abs(t[0] - s[0]) < (t[2] + s[2]) / 2]
        spans = sorted((t[1] - t[3] / 2, t[1] + t[3] / 2) for t in row)
        edge, best = -cfg.half_width, 0.0
        for lo, hi in spans:
            best = max(best, lo - edge)
            edge = max(edge, hi)
        best = max(best, cfg.half_width - edge)
        if best < cfg.min_passage:
            return False
    return True


def sample_scene(
    difficulty: str,
    random_state: np.random.RandomState,
    cfg: SceneConfig = SceneConfig(),
    n_movable: int = 1,
    n_static: int = 2,
) -> Scene:
    """Samples one scene of the given difficulty.

    Easy: one box, movable or static. Medium: a movable box with a static one behind it. Hard: a
    movable box with two static ones behind it. Static boxes overlap the movable one across the
    corridor, so that pushing it can make an indirect contact.

    Raises:
        SceneError: unknown difficulty, too few slots, or no valid placement within max_tries.
    """
    if difficulty not in N_OBSTACLES:
        raise SceneError(f"unknown difficulty '{difficulty}'; expected one of {SCENE_KINDS}")
    n_boxes = N_OBSTACLES[difficulty]
    if n_boxes == 0:
        return _empty(difficulty, n_movable, n_static, cfg)
    need_static = n_boxes - 1 if difficulty != "easy" else 1
    if n_movable < 1 or n_static < need_static:
        raise SceneError(
            f"difficulty '{difficulty}' needs 1 movable and {need_static} static slot(s); "
            f"the arena has {n_movable} movable and {n_static} static"
        )
    rs = random_state
    u = lambda rng: float(rs.uniform(*rng))  # noqa: E731
    hw = cfg.half_width
    for _ in range(cfg.max_tries):
        scene = _empty(difficulty, n_movable, n_static, cfg)
        placed = []  # (slot, x, y, w, l)
        easy_static = difficulty == "easy" and rs.uniform() < cfg.easy_static_prob
        # The front box: movable (slot 0) or, for a static Easy scene, the first static slot.
        w0 = u(cfg.width)
        l0 = u(cfg.static_length if easy_static else cfg.movable_length)
        l0 = min(l0, 2 * hw - 0.02)
        x0 = u(cfg.movable_x)
        y0 = float(rs.uniform(-(hw - l0 / 2), hw - l0 / 2))
        placed.append((n_movable if easy_static else 0, x0, y0, w0, l0))
        if difficulty in ("medium", "hard"):
            n_rear = n_boxes - 1
            for k in range(n_rear):
                ws, ls = u(cfg.width), u(cfg.static_length)
                xs = x0 + w0 / 2 + u(cfg.static_gap) + ws / 2
                # Across the corridor the static box overlaps the movable one's span, so that a push
                # can carry the movable box into it.
                lo = max(-(hw - ls / 2), y0 - (l0 + ls) / 2 + 0.05)
                hi = min(hw - ls / 2, y0 + (l0 + ls) / 2 - 0.05)
                if lo > hi:
                    break
                # Rejection across the corridor only: the x gap stays as drawn.
                for _ in range(20):
                    ys = float(rs.uniform(lo, hi))
                    if not any(_overlaps((xs, ys, ws, ls), p[1:]) for p in placed):
                        placed.append((n_movable + k, xs, ys, ws, ls))
                        break
                else:
                    break
            if len(placed) != n_boxes:
                continue
        boxes = [p[1:] for p in placed]
        if any(_overlaps(a, b) for i, a in enumerate(boxes) for b in boxes[i + 1:]):
            continue
        if any(b[0] - b[2] / 2 < cfg.start_clearance or b[0] + b[2] / 2 > cfg.goal_x - cfg.goal_clearance for b in boxes):
            continue
        statics = [p[1:] for p in placed if p[0] >= n_movable]
        if statics and not _passable(statics, cfg):
            continue
        for slot, x, y, w, l in placed:
            scene.present[slot] = True
            scene.x[slot], scene.y[slot], scene.w[slot], scene.l[slot] = x, y, w, l
            scene.mass[slot] = u(cfg.mass)
            scene.friction[slot] = u(cfg.friction)
        return scene
    raise SceneError(
        f"could not place the boxes of a '{difficulty}' scene in {cfg.max_tries} tries; "
        "widen the SceneConfig ranges (corridor half_width, lengths, min_passage)"
    )

"""Episode tasks: a diseased plant, its spray point in the lane beside it, a free start pose.

The spray point lies on the perpendicular to the plant's row line, on one side, at the offset
(plant radius + 0.25 m up to + 0.55 m) that is clearest of every surface; it must be at least
``SPRAY_CLEARANCE_M`` from every plant and stone surface (and the fence) and on a free cell of
the planning grid.
The start is a random free pose (clearance >= ``START_CLEARANCE_M``, random yaw) with an A*
path to the spray point; all randomness comes from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ugv_stack.errors import TaskError
from ugv_stack.field import FieldMap
from ugv_stack.messages import Pose2D
from ugv_stack.planning import Grid, astar, path_length, subgoal_in_sight

SPRAY_CLEARANCE_M = 0.25  # spray point to the nearest plant surface, at least [m]
START_CLEARANCE_M = 0.30  # start to the nearest surface, at least [m]
MIN_START_GOAL_M = 0.8  # a start this close to the goal is too easy [m]


@dataclass(frozen=True)
class Task:
    """One episode's target: plant ``plant_index`` / ``crop_id``, ``goal`` (spray point [m]),
    ``start`` pose and the A* ``path`` (n, 2) [m] of length ``path_length_m``."""

    plant_index: int
    crop_id: str
    goal: tuple[float, float]
    start: Pose2D
    path: np.ndarray
    path_length_m: float


def spray_point(
    fm: FieldMap, grid: Grid, plant_index: int, side: int
) -> tuple[float, float] | None:
    """The spray point beside plant ``plant_index`` on ``side`` (+1 left of the row's direction,
    -1 right), or None when that side has no clear spot."""
    row = fm.crop_rows[int(fm.plant_rows[plant_index])]
    a, b = np.asarray(row.start, float), np.asarray(row.end, float)
    u = b - a
    norm = float(np.linalg.norm(u))
    u = np.array([1.0, 0.0]) if norm < 1e-9 else u / norm
    n = np.array([-u[1], u[0]]) * side
    p = fm.plants[plant_index]
    r = float(fm.plant_radii[plant_index])
    best, best_clear = None, -math.inf
    for off in np.arange(r + SPRAY_CLEARANCE_M, r + 0.55 + 1e-9, 0.02):
        q = p + n * off
        if not fm.inside(q[0], q[1], START_CLEARANCE_M):
            break
        if fm.clearance(q[0], q[1]) < SPRAY_CLEARANCE_M:  # plants, stones and the fence
            continue
        i, j = grid.cell(q[0], q[1])
        if not grid.free[i, j]:
            continue
        clear = fm.clearance(q[0], q[1])
        if clear > best_clear + 1e-6:
            best, best_clear = (float(q[0]), float(q[1])), clear
    return best


def sample_task(
    fm: FieldMap,
    grid: Grid,
    rng: np.random.Generator,
    *,
    max_path_m: float | None = None,
    start: Pose2D | None = None,
    goal: tuple[float, float] | None = None,
    tries: int = 200,
) -> Task:
    """Draw a reachable task; ``start`` / ``goal`` fix either end (a test's constructed case).

    Raises RuntimeError when no task is found within ``tries`` draws.
    """
    if len(fm.plants) == 0 and goal is None:
        raise TaskError(f"field {fm.name!r} has no plants to spray")
    for _ in range(tries):
        if goal is None:
            k = int(rng.integers(len(fm.plants)))
            side = 1 if rng.random() < 0.5 else -1
            g = spray_point(fm, grid, k, side) or spray_point(fm, grid, k, -side)
            if g is None:
                continue
        else:
            k = _nearest_plant(fm, goal)
            g = (float(goal[0]), float(goal[1]))
        for _ in range(20 if start is None else 1):
            s = start if start is not None else _free_pose(fm, grid, rng, g, max_path_m)
            if s is None:
                continue
            path = astar(grid, (s.x, s.y), g)
            if path is None:
                if start is None or goal is None:
                    continue
                path = np.array([[s.x, s.y], [g[0], g[1]]])  # a constructed case: straight line
            length = path_length(path)
            if start is None and max_path_m is not None and length > max_path_m:
                continue
            crop_id = fm.plant_ids[k] if k >= 0 else ""
            return Task(k, crop_id, g, s, path, length)
        if goal is not None and start is not None:
            break
    raise TaskError(f"could not place a reachable task in field {fm.name!r}")


def _nearest_plant(fm: FieldMap, xy: tuple[float, float]) -> int:
    if len(fm.plants) == 0:
        return -1
    return int(np.argmin(np.hypot(fm.plants[:, 0] - xy[0], fm.plants[:, 1] - xy[1])))


def _free_pose(
    fm: FieldMap,
    grid: Grid,
    rng: np.random.Generator,
    goal: tuple[float, float],
    max_path_m: float | None,
) -> Pose2D | None:
    """A random free pose, at least MIN_START_GOAL_M from ``goal`` (within ``max_path_m``)."""
    for _ in range(50):
        if max_path_m is None:
            x = float(rng.uniform(START_CLEARANCE_M, fm.width - START_CLEARANCE_M))
            y = float(rng.uniform(START_CLEARANCE_M, fm.height - START_CLEARANCE_M))
        else:
            rad = float(rng.uniform(MIN_START_GOAL_M, max(max_path_m, MIN_START_GOAL_M)))
            ang = float(rng.uniform(-math.pi, math.pi))
            x, y = goal[0] + rad * math.cos(ang), goal[1] + rad * math.sin(ang)
        yaw = float(rng.uniform(-math.pi, math.pi))
        if not fm.inside(x, y, START_CLEARANCE_M):
            continue
        if math.hypot(x - goal[0], y - goal[1]) < MIN_START_GOAL_M:
            continue
        if fm.clearance(x, y) < START_CLEARANCE_M or not grid.free[grid.cell(x, y)]:
            continue
        return Pose2D(x, y, yaw)
    return None


class PathTracker:
    """Progress along a global path (n, 2) [m]: remaining length and the local sub-goal.

    The remaining length ``d`` is the path length from the robot's projection on the path to
    its end, plus the robot's distance to that projection (so ``d`` is the straight distance to
    the goal at the end). Progress never goes back more than the search window.
    """

    WINDOW = 40  # segments searched ahead of the last progress index

    def __init__(self, path: np.ndarray, lookahead_m: float) -> None:
        self.path = np.asarray(path, dtype=np.float64)
        if len(self.path) == 1:
            self.path = np.vstack([self.path, self.path])
        seg = np.diff(self.path, axis=0)
        self._seg = seg
        self._len = np.linalg.norm(seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._len)])
        self.total = float(self._cum[-1])
        self.lookahead_m = float(lookahead_m)
        self.index = 0
        self._carrot_index = 0

    def remaining(self, x: float, y: float) -> float:
        """Remaining path length [m] from (x, y); advances the progress index."""
        k0 = self.index
        k1 = min(k0 + self.WINDOW, len(self._seg))
        a, s, n = self.path[k0:k1], self._seg[k0:k1], self._len[k0:k1]
        rel = np.array([x, y]) - a
        t = np.clip(np.einsum("ij,ij->i", rel, s) / np.maximum(n * n, 1e-12), 0.0, 1.0)
        foot = a + t[:, None] * s
        dist = np.hypot(foot[:, 0] - x, foot[:, 1] - y)
        j = int(np.argmin(dist))
        self.index = k0 + j
        return float(self.total - self._cum[self.index] - t[j] * n[j] + dist[j])

    @property
    def carrot_index(self) -> int:
        """The path vertex the carrot search starts from (the runtime's ``progress``)."""
        return self._carrot_index

    def subgoal(
        self,
        x: float,
        y: float,
        goal: tuple[float, float],
        grid: Grid | None = None,
        min_clearance: float = 0.0,
    ) -> tuple[float, float]:
        """The carrot ``lookahead_m`` along the path, or ``goal`` itself once within reach.

        Same rule as the runtime's: :func:`ugv_stack.planning.lookahead_point` (nearest vertex in
        a 40-vertex window, never going back, then ``lookahead_m`` along the path), vectorised;
        with a ``grid`` and ``min_clearance`` > 0, the goal only when the straight line to it is
        clear and otherwise :func:`ugv_stack.planning.visible_carrot`.
        """
        if math.hypot(goal[0] - x, goal[1] - y) <= self.lookahead_m and (
            grid is None or min_clearance <= 0.0
        ):
            return (float(goal[0]), float(goal[1]))  # the common case, without the lookahead
        p = subgoal_in_sight(
            self.path,
            (x, y),
            goal,
            self._lookahead(x, y),
            self._carrot_index,
            grid,
            min_clearance,
            self.lookahead_m,
        )
        return (float(p[0]), float(p[1]))

    def _lookahead(self, x: float, y: float) -> np.ndarray:
        k0 = self._carrot_index
        win = self.path[k0 : k0 + 40]
        k = k0 + int(np.argmin(np.hypot(win[:, 0] - x, win[:, 1] - y)))
        self._carrot_index = k
        target = self._cum[k] + self.lookahead_m
        i = int(np.searchsorted(self._cum, target, side="left"))
        if i >= len(self._cum):
            return self.path[-1].copy()
        m = i - 1
        u = (target - self._cum[m]) / max(self._len[m], 1e-12)
        return self.path[m] + self._seg[m] * u

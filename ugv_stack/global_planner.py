"""The robot's global plan to a goal, shared by the onboard runtime and the training environment.

A* (:func:`ugv_stack.planning.astar`) on a grid inflated by ``inflation_m``, with an extra cost
on every cell within ``walkway_half_width_m`` of a person's mapped walking line, so paths cross
walkways short instead of running along them. The environment hands the policy sub-goals on this
same path (``ugv/FarmNav-v2``): a policy trained or evaluated on the shortest path instead meets
people on the headlands that the runtime's path never uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugv_stack.field import FieldMap
from ugv_stack.planning import Grid, astar, build_grid
from ugv_stack.safety.walkways import Walkways


@dataclass(frozen=True)
class PlanConfig:
    """Global-plan parameters (SI units); the runtime's defaults."""

    inflation_m: float = 0.20  # the path keeps the robot centre this far from surfaces: the
    # supervisor refuses less than footprint 0.105 + clearance 0.05 m, so plan wider [m]
    walkway_half_width_m: float = 0.55  # people's walking lines from the map, +/- this [m]
    walkway_cost: float = 3.0  # extra A* cost per walkway cell (cross them short)
    snap_m: float = 0.3  # a start or goal in a blocked cell snaps to free within this [m]
    goal_tolerance_m: float = 0.12  # the path ends at the goal itself unless this close [m]


def walkway_mask(fm: FieldMap, grid: Grid, half_width: float) -> np.ndarray:
    """Grid cells within ``half_width`` [m] of any person's walking line in the field map."""
    nx, ny = grid.free.shape
    if not fm.people:
        return np.zeros((nx, ny), dtype=bool)
    xs = (np.arange(nx) + 0.5) * grid.resolution
    ys = (np.arange(ny) + 0.5) * grid.resolution
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    d = Walkways(fm.people).distance(np.column_stack([gx.ravel(), gy.ravel()]))
    return (d < half_width).reshape(nx, ny)


class GlobalPlanner:
    """Walkway-aware A* over one field map (grid and walkway mask built once).

    ``grid``: an existing grid of ``fm`` (any inflation) whose clearance to reuse, instead of
    computing it again.
    """

    def __init__(
        self,
        fm: FieldMap,
        config: PlanConfig = PlanConfig(),  # noqa: B008 - frozen dataclass
        grid: Grid | None = None,
    ) -> None:
        self.field = fm
        self.config = config
        self.grid: Grid = (
            build_grid(fm, inflation=config.inflation_m)
            if grid is None
            else grid.inflated(config.inflation_m)
        )
        self.walkway = walkway_mask(fm, self.grid, config.walkway_half_width_m)
        self._cost = np.where(self.walkway, config.walkway_cost, 0.0)

    def in_walkway(self, x: float, y: float) -> bool:
        return bool(self.walkway[self.grid.cell(x, y)])

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> np.ndarray | None:
        """The path (n, 2) [m, field frame] from ``start`` that ends at ``goal``; None when
        there is none (also for a start or goal outside the field)."""
        if not (self.field.inside(*start) and self.field.inside(*goal)):
            return None
        path = astar(self.grid, start, goal, snap_m=self.config.snap_m, extra_cost=self._cost)
        if path is not None and np.hypot(*(path[-1] - np.asarray(goal, dtype=float))) > (
            self.config.goal_tolerance_m
        ):
            path = np.vstack([path, [goal[0], goal[1]]])
        return path

"""An omniscient reachability check: could any robot have done this episode within the rules?

The SIL benchmark's people ignore the robot and walk up to 1.5 m/s; the robot drives at most
0.22 m/s and must keep 0.5 m from every person while it moves. Some episodes cannot be done
by any robot under those rules (a person pacing an alley with gaps shorter than the time to
cross it). :func:`reachable` bounds what is possible, so a benchmark can tell "the robot failed"
from "nothing could have succeeded".

It searches space-time on a grid (``cell_m``) in steps of ``dt`` with the true future of the
walkers (:class:`sim.people.Walkers`): the set of cells the robot's centre can occupy at each
step grows by a disk of radius ``v_max * dt`` plus half a cell (a holonomic robot: no heading,
no acceleration limit, at least ``v_max`` in every direction, so the bound is optimistic) and
keeps only cells that are

* ``footprint + plant_clearance`` from every plant and stone surface and ``footprint`` from the
  fence (the supervisor's crop rule),
* after a move: ``footprint + person radius + moving_clear_m`` from every walker's centre at
  every ``sub_s`` within the step,
* when staying put: ``footprint + person radius`` (no contact: standing near a passing person
  is allowed).

It succeeds when a cell within ``goal_tol_m`` of the goal is reached within ``time_limit_s``
(the spray's standstill is not included). Units: m, s; field frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from sim.people import Walkers
from ugv_stack.field import FieldMap


@dataclass(frozen=True)
class OracleConfig:
    cell_m: float = 0.055  # grid resolution [m]: v_max * dt is two cells ...
    dt: float = 0.5  # search step [s] ...
    sub_s: float = 0.1  # walker positions checked this often within a step [s]
    v_max: float = 0.22  # robot top speed [m/s] (TurtleBot3 Burger)
    footprint_m: float = 0.105  # robot footprint radius [m]
    plant_clearance_m: float = 0.05  # footprint to plant / stone surface [m]
    moving_clear_m: float = 0.5  # footprint to person surface while moving [m]
    goal_tol_m: float = 0.12  # reached: centre this close to the goal [m]


@dataclass(frozen=True)
class OracleResult:
    feasible: bool
    time_s: float | None  # earliest arrival [s] (None: not within the limit)
    start_blocked: bool  # the start itself breaks the static clearance (a bad task)


def _disk(radius_cells: float) -> np.ndarray:
    r = int(math.floor(radius_cells))
    i, j = np.mgrid[-r : r + 1, -r : r + 1]
    return i * i + j * j <= radius_cells * radius_cells + 1e-9


def static_free(fm: FieldMap, cfg: OracleConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells (nx, ny) where the robot's centre keeps the static clearances; cell centres x, y."""
    nx = int(math.ceil(fm.width / cfg.cell_m))
    ny = int(math.ceil(fm.height / cfg.cell_m))
    xs = (np.arange(nx) + 0.5) * cfg.cell_m
    ys = (np.arange(ny) + 0.5) * cfg.cell_m
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    fence = np.minimum(np.minimum(gx, gy), np.minimum(fm.width - gx, fm.height - gy))
    free = fence >= cfg.footprint_m
    c, r = fm.static_circles()
    need = cfg.footprint_m + cfg.plant_clearance_m
    for (cx, cy), rad in zip(c, r, strict=True):
        free &= (gx - cx) ** 2 + (gy - cy) ** 2 >= (rad + need) ** 2
    return free, gx, gy


def reachable(
    fm: FieldMap,
    start: tuple[float, float],
    goal: tuple[float, float],
    walkers: Walkers,
    time_limit_s: float,
    t0: float = 0.0,
    config: OracleConfig | None = None,
) -> OracleResult:
    """Whether a robot starting at rest at ``start`` at walker time ``t0`` [s] can reach
    ``goal`` within ``time_limit_s`` under the rules (see the module docstring)."""
    cfg = config or OracleConfig()
    free, gx, gy = static_free(fm, cfg)
    si = min(int(start[0] / cfg.cell_m), free.shape[0] - 1)
    sj = min(int(start[1] / cfg.cell_m), free.shape[1] - 1)
    if not free[si, sj]:
        return OracleResult(False, None, True)
    at_goal = (gx - goal[0]) ** 2 + (gy - goal[1]) ** 2 <= cfg.goal_tol_m**2
    # One step's moves: a disk half a cell wider than v_max * dt, so that the grid's moves are
    # at least as fast as v_max in every direction (the bound stays optimistic).
    step = _disk(cfg.v_max * cfg.dt / cfg.cell_m + 0.5)
    reach = np.zeros_like(free)
    reach[si, sj] = True
    contact = cfg.footprint_m + walkers.radii  # (K,) centre distance for a contact
    moving = contact + cfg.moving_clear_m
    subs = max(1, int(round(cfg.dt / cfg.sub_s)))
    n_steps = int(math.ceil(time_limit_s / cfg.dt))
    for k in range(1, n_steps + 1):
        move_ok = free.copy()
        stay_ok = free.copy()
        if len(walkers):
            for s in range(subs + 1):
                t = t0 + (k - 1) * cfg.dt + s * cfg.dt / subs
                for (px, py), d_move, d_stay in zip(
                    walkers.positions(t), moving, contact, strict=True
                ):
                    d2 = (gx - px) ** 2 + (gy - py) ** 2
                    move_ok &= d2 >= d_move * d_move
                    stay_ok &= d2 >= d_stay * d_stay
        reach = (reach & stay_ok) | (binary_dilation(reach, structure=step) & move_ok)
        if (reach & at_goal).any():
            return OracleResult(True, k * cfg.dt, False)
        if not reach.any():
            return OracleResult(False, None, False)
    return OracleResult(False, None, False)

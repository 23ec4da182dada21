"""Global planning on the field grid: an inflated occupancy grid and A* (8-connected).

Used by the environment and the runtime to hand the learned local policy a nearby sub-goal
(a "carrot" ``lookahead`` metres along the path), and by evaluation for the shortest
collision-free path length (``path_ratio``). Grid cells are ``resolution`` metres; a cell is
blocked when its centre is closer than ``inflation`` to a plant, stone or fence surface.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from ugv_stack.field import FieldMap

RESOLUTION_M = 0.1  # grid cell size [m]
INFLATION_M = 0.15  # robot radius 0.105 m + margin [m]


@dataclass
class Grid:
    """Occupancy grid over the field; ``free[i, j]`` is cell (x = (i + 0.5) * res, y = ...)."""

    free: np.ndarray
    clearance: np.ndarray  # [m] distance from each cell centre to the nearest surface
    resolution: float

    def cell(self, x: float, y: float) -> tuple[int, int]:
        i = min(max(int(x / self.resolution), 0), self.free.shape[0] - 1)
        j = min(max(int(y / self.resolution), 0), self.free.shape[1] - 1)
        return i, j

    def center(self, i: int, j: int) -> tuple[float, float]:
        return ((i + 0.5) * self.resolution, (j + 0.5) * self.resolution)


def build_grid(
    fm: FieldMap, resolution: float = RESOLUTION_M, inflation: float = INFLATION_M
) -> Grid:
    nx, ny = int(math.ceil(fm.width / resolution)), int(math.ceil(fm.height / resolution))
    xs = (np.arange(nx) + 0.5) * resolution
    ys = (np.arange(ny) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    clr = np.minimum.reduce([gx, gy, fm.width - gx, fm.height - gy])
    centres, radii = fm.static_circles()
    for (cx, cy), r in zip(centres, radii, strict=True):
        i0, i1 = (
            max(int((cx - r - 1.0) / resolution), 0),
            min(int((cx + r + 1.0) / resolution) + 1, nx),
        )
        j0, j1 = (
            max(int((cy - r - 1.0) / resolution), 0),
            min(int((cy + r + 1.0) / resolution) + 1, ny),
        )
        sub = np.hypot(gx[i0:i1, j0:j1] - cx, gy[i0:i1, j0:j1] - cy) - r
        clr[i0:i1, j0:j1] = np.minimum(clr[i0:i1, j0:j1], sub)
    return Grid(clr >= inflation, clr, resolution)


_MOVES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


def astar(
    grid: Grid,
    start: tuple[float, float],
    goal: tuple[float, float],
    prefer_clear_m: float = 0.35,
    snap_m: float = 0.3,
    extra_cost: np.ndarray | None = None,
) -> np.ndarray | None:
    """Shortest 8-connected path [m] from ``start`` to ``goal`` as (n, 2), or None.

    Cells closer than ``prefer_clear_m`` to a surface cost a little more, so paths keep to lane
    centres. Start and goal in blocked cells snap to the nearest free cell within ``snap_m``
    (the path then ends at that cell's centre, never inside the obstacle). ``extra_cost`` (the
    grid's shape, >= 0) adds a per-cell cost, e.g. to keep off people's walking lines.
    """
    s = _snap(grid, *grid.cell(*start), snap_m)
    g = _snap(grid, *grid.cell(*goal), snap_m)
    if s is None or g is None:
        return None
    free, clr, _res = grid.free, grid.clearance, grid.resolution
    penalty = np.where(clr < prefer_clear_m, (prefer_clear_m - clr) / prefer_clear_m * 2.0, 0.0)
    if extra_cost is not None:
        penalty = penalty + np.maximum(extra_cost, 0.0)
    nx, ny = free.shape
    gi, gj = g
    dist = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(math.hypot(s[0] - gi, s[1] - gj), 0.0, s)]
    closed = set()
    while heap:
        _, d, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == g:
            break
        closed.add(c)
        ci, cj = c
        for di, dj in _MOVES:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < nx and 0 <= nj < ny) or not free[ni, nj]:
                continue
            if di and dj and not (free[ci + di, cj] and free[ci, cj + dj]):
                continue  # no corner cutting
            nd = d + (1.4142135623730951 if di and dj else 1.0) * (1.0 + penalty[ni, nj])
            n = (ni, nj)
            if nd < dist.get(n, math.inf):
                dist[n] = nd
                parent[n] = c
                heapq.heappush(heap, (nd + math.hypot(ni - gi, nj - gj), nd, n))
    if g not in dist:
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    cells.reverse()
    pts = np.array([grid.center(i, j) for i, j in cells])
    if grid.free[grid.cell(*start)]:
        pts[0] = start
    if grid.free[grid.cell(*goal)]:
        pts[-1] = goal
    return pts


def _snap(grid: Grid, i: int, j: int, snap_m: float) -> tuple[int, int] | None:
    if grid.free[i, j]:
        return (i, j)
    r = int(math.ceil(snap_m / grid.resolution))
    best, best_d = None, math.inf
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            a, b = i + di, j + dj
            if 0 <= a < grid.free.shape[0] and 0 <= b < grid.free.shape[1] and grid.free[a, b]:
                d = di * di + dj * dj
                if d < best_d:
                    best, best_d = (a, b), d
    return best


def path_length(path: np.ndarray) -> float:
    """Length [m] of a polyline (n, 2)."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def lookahead_point(
    path: np.ndarray, position: tuple[float, float], lookahead: float, progress: int = 0
) -> tuple[np.ndarray, int]:
    """The point ``lookahead`` metres along ``path`` past the vertex nearest ``position``.

    ``progress`` is the index reached so far (the search never goes back); returns the carrot
    (2,) and the new progress index.
    """
    p = np.asarray(position, dtype=np.float64)
    window = path[progress : progress + 40]
    k = progress + int(np.argmin(np.linalg.norm(window - p, axis=1)))
    remaining = lookahead
    cur = path[k]
    for m in range(k, len(path) - 1):
        seg = path[m + 1] - path[m]
        seg_len = float(np.linalg.norm(seg))
        if seg_len >= remaining:
            return path[m] + seg * (remaining / max(seg_len, 1e-12)), k
        remaining -= seg_len
        cur = path[m + 1]
    return cur.copy(), k

"""Global planning on the field grid: an inflated occupancy grid and A* (8-connected).

Used by the environment and the runtime to hand the learned local policy a nearby sub-goal
(a "carrot" ``lookahead`` metres along the path), and by evaluation for the shortest
collision-free path length (``path_ratio``). Grid cells are ``resolution`` metres; a cell is
blocked when its centre is closer than ``inflation`` to a plant, stone or fence surface.
"""

from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ugv_stack.field import FieldMap
from ugv_stack.jit import kernel

RESOLUTION_M = 0.1  # grid cell size [m]
INFLATION_M = 0.15  # robot radius 0.105 m + margin [m]
LOS_CLEARANCE_M = 0.16  # a sub-goal's straight line keeps the robot centre this far from
# plants and stones (footprint 0.105 m + the supervisor's plant clearance 0.05 m) [m]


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

    def cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cell` for arrays of x, y [m]: (i, j) index arrays."""
        nx, ny = self.free.shape
        i = np.minimum(np.maximum((np.asarray(x) / self.resolution).astype(np.intp), 0), nx - 1)
        j = np.minimum(np.maximum((np.asarray(y) / self.resolution).astype(np.intp), 0), ny - 1)
        return i, j

    def center(self, i: int, j: int) -> tuple[float, float]:
        return ((i + 0.5) * self.resolution, (j + 0.5) * self.resolution)

    def inflated(self, inflation: float) -> Grid:
        """This grid with ``free`` recomputed for ``inflation`` [m] (the clearance is shared):
        equal to :func:`build_grid` of the same field with that inflation, without redoing it."""
        return Grid(self.clearance >= inflation, self.clearance, self.resolution)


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
_SQRT2 = 1.4142135623730951
_GRAPH_CACHE: dict[bytes, tuple] = {}
_GRAPH_CACHE_SIZE = 4


def _step_costs(
    grid: Grid, prefer_clear_m: float, extra_cost: np.ndarray | None
) -> list[np.ndarray]:
    """Per move in ``_MOVES`` order, the (nx, ny) cost of stepping from each cell to its
    neighbour (NaN where the move is not allowed: off the grid, into a blocked cell, or cutting
    a blocked corner). The same float arithmetic as the reference expansion:
    ``step * (1 + penalty[neighbour])``."""
    free, clr = grid.free, grid.clearance
    penalty = np.where(clr < prefer_clear_m, (prefer_clear_m - clr) / prefer_clear_m * 2.0, 0.0)
    if extra_cost is not None:
        penalty = penalty + np.maximum(extra_cost, 0.0)
    nx, ny = free.shape
    pad = np.zeros((nx + 2, ny + 2), bool)
    pad[1:-1, 1:-1] = free
    ppad = np.zeros((nx + 2, ny + 2))
    ppad[1:-1, 1:-1] = penalty

    def shifted(a, di, dj):
        return a[1 + di : 1 + di + nx, 1 + dj : 1 + dj + ny]

    out = []
    for di, dj in _MOVES:
        ok = free & shifted(pad, di, dj)
        if di and dj:
            ok &= shifted(pad, di, 0) & shifted(pad, 0, dj)
        step = _SQRT2 if di and dj else 1.0
        out.append(np.where(ok, step * (1.0 + shifted(ppad, di, dj)), np.nan))
    return out


def _graph(grid: Grid, prefer_clear_m: float, extra_cost: np.ndarray | None) -> tuple:
    """The grid's 8-connected graph over flat cell indices ``k = i * ny + j``: cell ``k``'s
    moves (in ``_MOVES`` order) go to ``nbr[off[k]:off[k + 1]]`` at costs ``cst[...]``, plus the
    reversed graph as a sparse matrix; cached per grid content, ``prefer_clear_m`` and
    ``extra_cost``."""
    extra = None if extra_cost is None else np.asarray(extra_cost, dtype=np.float64)
    key = b"".join(
        [
            np.asarray(grid.free.shape, np.int64).tobytes(),
            np.float64(prefer_clear_m).tobytes(),
            np.packbits(grid.free).tobytes(),
            np.asarray(grid.clearance, np.float64).tobytes(),
            b"-" if extra is None else b"+" + extra.tobytes(),
        ]
    )
    hit = _GRAPH_CACHE.get(key)
    if hit is not None:
        return hit
    nx, ny = grid.free.shape
    costs = np.stack([c.ravel() for c in _step_costs(grid, prefer_clear_m, extra)], axis=1)
    offsets = np.array([di * ny + dj for di, dj in _MOVES])
    allowed = ~np.isnan(costs)  # (N, 8)
    src, move = np.nonzero(allowed)  # row-major: per cell, moves in _MOVES order
    dst = src + offsets[move]
    w = costs[src, move]
    # Adjacency in CSR form as flat Python lists (cell k's moves: nbr/cst[off[k]:off[k + 1]]):
    # a handful of objects for the garbage collector, not one tuple per move.
    off = [0, *np.cumsum(allowed.sum(axis=1)).tolist()]
    nbr, cst = dst.tolist(), w.tolist()
    # The reversed graph (edge n -> k for each move k -> n) for the cost-to-go search.
    fin = np.isfinite(w)
    reverse = csr_matrix((w[fin], (dst[fin], src[fin])), shape=(nx * ny, nx * ny))
    hit = (off, nbr, cst, nx, ny, reverse)
    if len(_GRAPH_CACHE) >= _GRAPH_CACHE_SIZE:
        _GRAPH_CACHE.clear()
    _GRAPH_CACHE[key] = hit
    return hit


@functools.lru_cache(maxsize=4)
def _hypot_table(nx: int, ny: int) -> np.ndarray:
    """``math.hypot(a, b)`` for 0 <= a < nx, 0 <= b < ny (numpy's hypot can differ by an ulp)."""
    t = np.array([[math.hypot(a, b) for b in range(ny)] for a in range(nx)]).reshape(nx, ny)
    t.flags.writeable = False
    return t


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

    The graph (moves and their costs) is built once per grid and costs and cached; the search
    is the reference A* (Euclidean heuristic, ties broken by cell index) on flat indices, so it
    returns the same path as :func:`astar_reference`.
    """
    s = _snap(grid, *grid.cell(*start), snap_m)
    g = _snap(grid, *grid.cell(*goal), snap_m)
    if s is None or g is None:
        return None
    off, nbr, cst, nx, ny, reverse = _graph(grid, prefer_clear_m, extra_cost)
    src, dst = s[0] * ny + s[1], g[0] * ny + g[1]
    # Exact cost-to-go to the goal (scipy's C Dijkstra on the reversed graph). A relaxation
    # whose cost so far plus cost-to-go exceeds the optimum (beyond float noise) cannot lie on
    # an optimal path, so it is skipped: the search then expands little more than the optimal
    # corridor, and every node on it gets the same distance and parent as in the full search.
    # The search radius starts near the straight-line cost and grows until it reaches the start
    # (exact within the radius; beyond it the cost-to-go exceeds the optimum anyway).
    gi, gj = g
    hyp = _hypot_table(nx, ny)  # math.hypot(di, dj): the reference's heuristic, bit for bit
    limit, reached = 2.0 * float(hyp[abs(s[0] - gi), abs(s[1] - gj)]) + 10.0, -1
    while True:
        to_go = dijkstra(reverse, directed=True, indices=dst, limit=limit)
        best = float(to_go[src])
        if math.isfinite(best):
            break
        n_reached = int(np.isfinite(to_go).sum())
        if n_reached == reached:  # nothing new within the larger radius: unreachable
            return None
        limit, reached = 3.0 * limit, n_reached
    bound = best + 1e-9 * max(1.0, best)
    to_go = to_go.tolist()
    h = hyp[np.abs(np.arange(nx) - gi)][:, np.abs(np.arange(ny) - gj)].ravel()
    inf = math.inf
    dist = [inf] * (nx * ny)
    dist[src] = 0.0
    parent = [-1] * (nx * ny)
    closed = bytearray(nx * ny)
    heap = [(float(h[src]), 0.0, src)]
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        _, d, c = pop(heap)
        if closed[c]:
            continue
        if c == dst:
            break
        closed[c] = 1
        for e in range(off[c], off[c + 1]):
            n = nbr[e]
            nd = d + cst[e]
            if nd < dist[n] and nd + to_go[n] <= bound:
                dist[n] = nd
                parent[n] = c
                push(heap, (nd + float(h[n]), nd, n))
    if dist[dst] == inf:
        return None
    cells = [dst]
    while cells[-1] != src:
        cells.append(parent[cells[-1]])
    cells.reverse()
    k = np.array(cells)
    res = grid.resolution
    pts = np.column_stack([(k // ny + 0.5) * res, (k % ny + 0.5) * res])
    if grid.free[grid.cell(*start)]:
        pts[0] = start
    if grid.free[grid.cell(*goal)]:
        pts[-1] = goal
    return pts


def astar_reference(
    grid: Grid,
    start: tuple[float, float],
    goal: tuple[float, float],
    prefer_clear_m: float = 0.35,
    snap_m: float = 0.3,
    extra_cost: np.ndarray | None = None,
) -> np.ndarray | None:
    """The straightforward A* that :func:`astar` reproduces (kept for tests and reference)."""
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

    ``progress`` is the index reached so far (the search never goes back; the nearest vertex is
    looked for among the next 40); returns the carrot (2,) and the new progress index.
    """
    path = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
    if not 0 <= progress < len(path):
        raise ValueError(f"lookahead_point: progress {progress} outside a path of {len(path)}")
    return _lookahead_kernel(
        path, float(position[0]), float(position[1]), float(lookahead), int(progress)
    )


@kernel
def _lookahead_kernel(path, px, py, lookahead, progress):
    n = path.shape[0]
    k, best = progress, math.inf
    for m in range(progress, min(progress + 40, n)):  # nearest vertex (first of equals)
        dx, dy = path[m, 0] - px, path[m, 1] - py
        d2 = dx * dx + dy * dy
        if d2 < best:
            k, best = m, d2
    remaining = lookahead
    out = np.empty(2)
    for m in range(k, n - 1):
        sx, sy = path[m + 1, 0] - path[m, 0], path[m + 1, 1] - path[m, 1]
        seg_len = math.sqrt(sx * sx + sy * sy)
        if seg_len >= remaining:
            f = remaining / max(seg_len, 1e-12)
            out[0], out[1] = path[m, 0] + sx * f, path[m, 1] + sy * f
            return out, k
        remaining -= seg_len
    out[0], out[1] = path[n - 1, 0], path[n - 1, 1]
    return out, k


def line_clear(
    grid: Grid,
    a: tuple[float, float],
    b: tuple[float, float],
    min_clearance: float,
    skip_m: float = 0.1,
    step_m: float = 0.05,
) -> bool:
    """Whether the segment a -> b [m] keeps ``min_clearance`` [m] from every mapped surface
    (grid clearance at samples every ``step_m``), ignoring its first ``skip_m`` (the robot may
    already stand closer than that to a plant). A few dozen samples, early exit; ValueError for
    a non-finite end point or sampling setting."""
    ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(bx) and math.isfinite(by)):
        raise ValueError(f"line_clear: end points must be finite, got {a!r} -> {b!r}")
    if not (step_m > 0 and math.isfinite(step_m) and math.isfinite(skip_m + min_clearance)):
        raise ValueError(
            f"line_clear: step_m must be positive and finite, skip_m and min_clearance finite, "
            f"got {step_m!r}, {skip_m!r} and {min_clearance!r}"
        )
    return _line_clear_kernel(
        grid.clearance,
        ax,
        ay,
        bx - ax,
        by - ay,
        float(min_clearance),
        float(skip_m),
        float(step_m),
        1.0 / grid.resolution,
    )


@kernel
def _line_clear_kernel(clr, ax, ay, dx, dy, min_clearance, skip_m, step_m, inv):
    length = math.hypot(dx, dy)
    if length <= skip_m:
        return True
    nx, ny = clr.shape
    n = int(math.ceil((length - skip_m) / step_m))
    for k in range(n + 1):
        f = min(skip_m + k * step_m, length) / length
        i = min(max(int((ax + dx * f) * inv), 0), nx - 1)
        j = min(max(int((ay + dy * f) * inv), 0), ny - 1)
        if clr[i, j] < min_clearance:
            return False
    return True


def visible_carrot(
    path: np.ndarray,
    position: tuple[float, float],
    carrot: np.ndarray,
    progress: int,
    grid: Grid,
    min_clearance: float,
) -> np.ndarray:
    """``carrot`` if the straight line to it from ``position`` is clear (:func:`line_clear`),
    else the farthest path vertex between ``progress`` and the carrot that is: a policy steering
    straight at a carrot behind a plant's corner cuts the corner. The carrot when none is."""
    if line_clear(grid, position, carrot, min_clearance):
        return carrot
    p = np.asarray(position, dtype=np.float64)
    ahead = path[progress:]
    d = np.hypot(*(ahead - np.asarray(carrot, dtype=np.float64)).T)
    last = progress + int(np.argmin(d))  # the vertex the carrot lies at
    for k in range(last, progress, -1):
        if line_clear(grid, p, path[k], min_clearance):
            return path[k].copy()
    return carrot


def subgoal_in_sight(
    path: np.ndarray,
    position: tuple[float, float],
    goal: tuple[float, float],
    carrot: np.ndarray,
    progress: int,
    grid: Grid | None,
    min_clearance: float,
    reach_m: float,
) -> np.ndarray:
    """The sub-goal rule of the runtime and the simulator alike: ``goal`` once within
    ``reach_m`` [m] and in line of sight, else ``carrot`` (the lookahead point) if in sight, else
    the farthest path vertex that is (:func:`visible_carrot`). Without a grid or with
    ``min_clearance`` 0: the goal once within reach, else the carrot."""
    los = grid is not None and min_clearance > 0.0
    near = math.hypot(goal[0] - position[0], goal[1] - position[1]) <= reach_m
    if near and (not los or line_clear(grid, position, goal, min_clearance)):
        return np.array([float(goal[0]), float(goal[1])])
    if los:
        return visible_carrot(path, position, carrot, progress, grid, min_clearance)
    return np.asarray(carrot, dtype=np.float64)

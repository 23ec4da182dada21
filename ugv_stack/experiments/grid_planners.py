"""Grid planners for the paper's crop-field grids: A*, Dijkstra, exact dynamic programming.

Pure numpy and the standard library (no torch), PythonRobotics style. A map is a list of row
strings, top row first (``S`` start, ``F`` free, ``H`` crop plant, ``G`` goal); a cell is
(row, col); a move is one cell LEFT (0), DOWN (1), RIGHT (2) or UP (3), FrozenLake's numbering.
The grid is 4-connected and ``H`` cells are blocked. Costs and lengths are in moves.

* :func:`astar` (Manhattan heuristic, admissible and consistent on this grid) and
  :func:`dijkstra` return the shortest S -> G path, its length, the nodes expanded and the
  planning wall time.
* :func:`optimal_success` is exact finite-horizon dynamic programming over the FrozenLake
  transition model: the best achievable probability of reaching G within ``max_steps`` moves,
  and the (time-dependent) policy achieving it. With slips this is the ceiling no learner can
  beat; without slips it is 1.0 whenever G is reachable within the horizon.
* :func:`replan_policy` is the closed-loop A* baseline (at every step take the first move of
  A* from the current cell: what A* does on a robot that slips), and
  :func:`success_probability` the exact success probability of any policy table.

The transition model here (:func:`move`, the slip rule in :func:`transition`) is the one
``sim.grid.FarmGridEnv`` steps with.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ugv_stack.errors import UserError

MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))  # (d_row, d_col) for LEFT, DOWN, RIGHT, UP
SLIP_OFFSETS = (-1, 0, 1)  # slippery: action + offset (mod 4), each with probability 1/3

Cell = tuple[int, int]


def validate_desc(desc: Sequence[str]) -> list[str]:
    """Check a map (rectangular, only S F H G, exactly one S and one G); returns it as a list.

    Raises UserError with one line naming the problem.
    """
    if isinstance(desc, str) or not isinstance(desc, Sequence) or len(desc) == 0:
        raise UserError("grid map must be a non-empty list of row strings")
    rows = [str(r) for r in desc]
    if len(rows[0]) == 0 or any(len(r) != len(rows[0]) for r in rows):
        lengths = sorted({len(r) for r in rows})
        raise UserError(f"grid map is not rectangular: row lengths {lengths}")
    bad = sorted(set("".join(rows)) - set("SFHG"))
    if bad:
        raise UserError(f"grid map has characters {''.join(bad)!r}; only S, F, H, G are allowed")
    for ch, name in (("S", "start"), ("G", "goal")):
        n = "".join(rows).count(ch)
        if n != 1:
            raise UserError(f"grid map needs exactly one {ch} ({name}) cell, found {n}")
    return rows


def find_cell(desc: Sequence[str], ch: str) -> Cell:
    """(row, col) of the first ``ch`` in the map."""
    for r, row in enumerate(desc):
        c = row.find(ch)
        if c >= 0:
            return r, c
    raise UserError(f"grid map has no {ch!r} cell")


def move(desc: Sequence[str], cell: Cell, action: int) -> Cell:
    """The cell reached from ``cell`` by ``action`` (the same cell when it bumps the border)."""
    dr, dc = MOVES[action]
    r, c = cell[0] + dr, cell[1] + dc
    if 0 <= r < len(desc) and 0 <= c < len(desc[0]):
        return r, c
    return cell


# -- shortest paths ---------------------------------------------------------------------------
@dataclass
class PlanResult:
    """A planned path: cells from start to goal, its length [moves], nodes expanded, time [s]."""

    path: list[Cell]
    moves: int
    expanded: int
    time_s: float


def _search(desc: Sequence[str], start: Cell | None, heuristic: bool) -> PlanResult:
    """Best-first search on the 4-connected grid (H blocked); A* when ``heuristic``.

    A node counts as expanded when it is taken off the open list for the first time. Ties in
    f are broken towards larger g (deeper nodes), then by insertion order.
    """
    desc = validate_desc(desc)
    t0 = time.perf_counter()
    nrow, ncol = len(desc), len(desc[0])
    s = find_cell(desc, "S") if start is None else start
    g_cell = find_cell(desc, "G")

    def h(c: Cell) -> int:
        return abs(c[0] - g_cell[0]) + abs(c[1] - g_cell[1]) if heuristic else 0

    g = {s: 0}
    parent: dict[Cell, Cell] = {}
    closed: set[Cell] = set()
    open_list = [(h(s), 0, 0, s)]  # (f, -g, tie counter, cell)
    counter = 0
    while open_list:
        _, neg_g, _, c = heapq.heappop(open_list)
        if c in closed:
            continue
        closed.add(c)
        if c == g_cell:
            break
        for a in range(4):
            n = move(desc, c, a)
            if n == c or desc[n[0]][n[1]] == "H" or n in closed:
                continue
            ng = -neg_g + 1
            if ng < g.get(n, nrow * ncol + 1):
                g[n], parent[n] = ng, c
                counter += 1
                heapq.heappush(open_list, (ng + h(n), -ng, counter, n))
    else:
        raise UserError(f"no path from {s} to the goal {g_cell} avoiding the crops")
    path = [g_cell]
    while path[-1] != s:
        path.append(parent[path[-1]])
    path.reverse()
    return PlanResult(path, len(path) - 1, len(closed), time.perf_counter() - t0)


def astar(desc: Sequence[str], start: Cell | None = None) -> PlanResult:
    """A* with the Manhattan heuristic from ``start`` (default the S cell) to G."""
    return _search(desc, start, heuristic=True)


def dijkstra(desc: Sequence[str], start: Cell | None = None) -> PlanResult:
    """Dijkstra (uniform cost, unit move cost) from ``start`` (default the S cell) to G."""
    return _search(desc, start, heuristic=False)


def plan_actions(desc: Sequence[str], path: Sequence[Cell]) -> list[int]:
    """The actions (0 LEFT, 1 DOWN, 2 RIGHT, 3 UP) that walk ``path`` cell by cell."""
    actions = []
    for a_cell, b_cell in zip(path[:-1], path[1:], strict=True):
        d = (b_cell[0] - a_cell[0], b_cell[1] - a_cell[1])
        if d not in MOVES:
            raise UserError(f"path step {a_cell} -> {b_cell} is not one 4-connected move")
        actions.append(MOVES.index(d))
    return actions


# -- the transition model and exact dynamic programming -------------------------------------
def transition(desc: Sequence[str], slippery: bool) -> tuple[np.ndarray, np.ndarray]:
    """The FrozenLake model as arrays over cell indices ``row * cols + col``.

    Returns ``nxt`` (n, 4, k) int: the cells an intended action can lead to, each with
    probability 1/k (k = 3 slippery: intended and both perpendiculars; k = 1 otherwise), and
    ``landing`` (n,) int: 1 for G, -1 for H, 0 for S/F.
    """
    desc = validate_desc(desc)
    ncol = len(desc[0])
    n = len(desc) * ncol
    offsets = SLIP_OFFSETS if slippery else (0,)
    nxt = np.zeros((n, 4, len(offsets)), dtype=np.intp)
    for i in range(n):
        cell = divmod(i, ncol)
        for a in range(4):
            for k, o in enumerate(offsets):
                r, c = move(desc, cell, (a + o) % 4)
                nxt[i, a, k] = r * ncol + c
    flat = "".join(desc)
    landing = np.array([{"G": 1, "H": -1}.get(ch, 0) for ch in flat], dtype=np.int8)
    return nxt, landing


@dataclass
class OptimalResult:
    """Exact optimum over ``horizon`` moves: success probability from S, and the policy.

    ``policy[t, i]`` is the best action at cell index ``i`` after ``t`` moves (``horizon - t``
    moves left); ``values[t, i]`` its success probability.
    """

    success: float
    policy: np.ndarray
    values: np.ndarray
    horizon: int


def optimal_success(desc: Sequence[str], slippery: bool, max_steps: int) -> OptimalResult:
    """Best achievable P(reach G within ``max_steps`` moves) by backward induction.

    V_0 = 0; V_k(s) = max_a mean_{s' ~ slip(s, a)} U_k(s') with U_k(G) = 1, U_k(H) = 0 and
    U_k(s') = V_{k-1}(s') otherwise. Ties between actions go to the lowest action number.
    """
    if int(max_steps) < 1:
        raise UserError(f"max_steps must be >= 1, got {max_steps}")
    desc = validate_desc(desc)
    nxt, landing = transition(desc, slippery)
    n = nxt.shape[0]
    T = int(max_steps)
    values = np.zeros((T + 1, n))
    policy = np.zeros((T, n), dtype=np.int8)
    v_next = np.zeros(n)  # V_0: no moves left
    for t in range(T - 1, -1, -1):
        u = np.where(landing == 1, 1.0, np.where(landing == -1, 0.0, v_next))
        q = u[nxt].mean(axis=2)  # (n, 4)
        policy[t] = q.argmax(axis=1)
        v_next = q.max(axis=1)
        values[t] = v_next
    i_s = _index(desc, find_cell(desc, "S"))
    return OptimalResult(float(values[0, i_s]), policy, values[:T], T)


def success_probability(
    desc: Sequence[str], policy: np.ndarray, slippery: bool, max_steps: int | None = None
) -> float:
    """Exact P(reach G within the horizon from S) of a policy table.

    ``policy`` is (n,) (stationary: one action per cell index; horizon ``max_steps``) or
    (T, n) (time-indexed: action at cell ``i`` after ``t`` moves; horizon T).
    """
    desc = validate_desc(desc)
    nxt, landing = transition(desc, slippery)
    pol = np.asarray(policy, dtype=np.intp)
    if pol.ndim == 1:
        if max_steps is None or int(max_steps) < 1:
            raise UserError("a stationary policy needs max_steps >= 1")
        pol = np.broadcast_to(pol, (int(max_steps), pol.shape[0]))
    n = nxt.shape[0]
    v = np.zeros(n)
    rows = np.arange(n)
    for t in range(pol.shape[0] - 1, -1, -1):
        u = np.where(landing == 1, 1.0, np.where(landing == -1, 0.0, v))
        v = u[nxt[rows, pol[t]]].mean(axis=1)
    return float(v[_index(desc, find_cell(desc, "S"))])


def open_loop_policy(desc: Sequence[str], actions: Sequence[int]) -> np.ndarray:
    """The time-indexed table of a fixed action sequence played blindly (open loop)."""
    desc = validate_desc(desc)
    n = len(desc) * len(desc[0])
    return np.repeat(np.asarray(actions, dtype=np.int8)[:, None], n, axis=1)


def replan_policy(desc: Sequence[str]) -> np.ndarray:
    """Closed-loop A*: for every free cell, the first move of A* from that cell, as (n,) ints.

    Crop cells and cells with no path get action 0 (they are never acted in / cannot succeed).
    """
    desc = validate_desc(desc)
    ncol = len(desc[0])
    pol = np.zeros(len(desc) * ncol, dtype=np.int8)
    for r, row in enumerate(desc):
        for c, ch in enumerate(row):
            if ch in "HG":
                continue
            try:
                plan = astar(desc, start=(r, c))
            except UserError:
                continue
            pol[r * ncol + c] = plan_actions(desc, plan.path[:2])[0]
    return pol


def nominal_path(
    desc: Sequence[str], policy: np.ndarray, max_steps: int, start: Cell | None = None
) -> list[Cell]:
    """The cells a policy visits without slips from S: until G, H, a revisit or ``max_steps``.

    ``policy`` is (n,) or (T, n) as in :func:`success_probability`.
    """
    desc = validate_desc(desc)
    ncol = len(desc[0])
    pol = np.asarray(policy)
    cell = find_cell(desc, "S") if start is None else start
    path, seen = [cell], {cell}
    for t in range(int(max_steps)):
        if pol.ndim == 2 and t >= pol.shape[0]:
            break
        row = pol[t] if pol.ndim == 2 else pol
        cell = move(desc, cell, int(row[cell[0] * ncol + cell[1]]))
        path.append(cell)
        if desc[cell[0]][cell[1]] in "HG" or cell in seen:
            break
        seen.add(cell)
    return path


def _index(desc: Sequence[str], cell: Cell) -> int:
    return cell[0] * len(desc[0]) + cell[1]

"""``ugv/FarmPlane-v0``: the paper's 2-D continuous plane with rectangular obstacles.

## Description
The environment of the paper's section "Experimentation - Continuous Action Spaces": a point
agent in the square [0, 20] x [0, 20] (the paper gives no unit; "units" below) moves from a
fixed start to a fixed goal past axis-aligned rectangular obstacles. The three layouts
"simple", "moderate" and "complex" are the paper's Scenarios 1, 2 and 3, as data in
``ugv_stack/experiments/paper_layouts.json`` (``layouts()["continuous_2d"]``).

## Action Space
``Box(-1, 1, (2,), float32)``: the displacement (dx, dy) [units] of one step, clipped to
[-1, 1] per axis; the new position is clipped to the square.

## Observation Space
``Box(0, 20, (2,), float32)``: the agent's position (x, y) [units], as the paper says. With
``normalise=True`` it is ``position / 10 - 1`` in ``Box(-1, 1, (2,))`` instead: an optional
variant for networks that prefer inputs of order one (the paper, and the default, use the raw
position; the learners here train on either).

## Rewards
As the paper's list and the authors' code (``layouts()["continuous_2d"]["reward"]``). On the
step that reaches the goal (distance < ``goal_radius`` = 0.7) the reward is +5 and nothing
else. Otherwise the sum of:

* ``obstacle`` -2: the new position is within ``obstacle_buffer`` (0.2) of an obstacle
  (the rectangle grown by 0.2 on every side, edges included), or the move was refused because
  it would have entered an obstacle (see "Collisions").
* ``boundary`` -1: the new position is closer than ``boundary_margin`` (0.3, the authors'
  value; the paper only says "too close") to any edge of the square.
* ``revisit`` -0.5: the new position lies in a cell of a ``revisit_cell`` x ``revisit_cell``
  (1 x 1) grid that the agent already occupied in this episode (the start's cell counts; so
  does staying in the same cell). The paper says only "revisiting the same states"; the
  authors' code compares exact float positions (which almost never repeat) in a set never
  cleared between episodes, so we discretise, per episode.
* ``step`` -0.01 every step.
* ``distance`` -d / d0: d the distance from the new position to the goal, d0 the start-goal
  distance (the paper's "potential-based" term; -1 at the start).

Each term is in ``info["reward_terms"]`` (zeros included, so every step has the same keys).

## Collisions
The paper: "a penalty of -2 for colliding with or approaching obstacles"; it names no episode
end other than the goal and the step limit. With ``collision="block"`` (default) a move whose
straight segment would touch an obstacle (the rectangle itself, not its buffer) is refused: the
agent stays where it was, gets the -2 (and, staying in its cell, the revisit -0.5) and
``info["collided"]`` is True. The episode goes on, as the paper's has no "collision" ending;
ending it there would also make crash episodes short and so count towards the "mean steps
< 30" convergence test. Refusing the move keeps the learned paths physical (they never cross an
obstacle), so their lengths compare. ``collision="pass"`` is the authors' code: the agent moves
through obstacles and only pays the -2 per step inside the buffer.

## Starting State
Always the same start; the default start and goal depend on the scenario (``DEFAULT_ROUTES``:
the two pairs of the JSON's ``starts_goals_seen_in_code`` for "simple" and "moderate", and the
authors' "complex" run, whose start is free in that layout; the paper's path lengths agree). ``start=`` / ``goal=`` choose others; both must lie outside every obstacle's
buffer and inside the square. ``obstacles=`` (a list of [x, y, width, height]) replaces the
scenario's layout.

## Episode End
Terminated on reaching the goal (``info["outcome"] = "success"``); truncated after
``max_steps`` (100) steps (``"timeout"``). ``info["outcome"]`` is None while running;
``info["path_length"]`` is the distance [units] travelled so far in this episode (also as
``info["travelled_m"]``, the column the project's training metrics record; the plane's unit
stands in for metres there).

## Version History
* v0: first version.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ugv_stack.experiments import layouts

SCENARIOS = ("simple", "moderate", "complex")
COLLISIONS = ("block", "pass")

# Start and goal per scenario [units]. "simple": the JSON's first pair seen in the authors'
# code, (1, 8) -> (16, 1); "moderate": its second, (1, 1) -> (14, 17.5); "complex": the
# authors' run named after that layout (LaukikPatade/DRL-Path-Planner, "2D Continuous/
# FINAL_ALGOS/.../main.py", "td3_complex"), (2.5, 17.5) -> (16, 1), because (1, 8) lies inside
# the complex layout's obstacle [1, 3, 3, 7]. The paper's table agrees: its greedy path lengths
# (20.02, 21.60, 22.41 for TD3) are each at least the straight start-goal distance less the goal
# radius (15.9, 20.3, 20.6); the code's other "simple" route, (1, 1) -> (18, 15), is 21.3 and
# cannot give 20.02.
DEFAULT_ROUTES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "simple": ((1.0, 8.0), (16.0, 1.0)),
    "moderate": ((1.0, 1.0), (14.0, 17.5)),
    "complex": ((2.5, 17.5), (16.0, 1.0)),
}

BOUNDARY_MARGIN = 0.3  # [units] "too close to the boundary" (the authors' value)
REVISIT_CELL = 1.0  # [units] side of the grid cells that define a revisited state
REWARDS = {"goal": 5.0, "obstacle": -2.0, "boundary": -1.0, "revisit": -0.5, "step": -0.01}


def _config() -> dict:
    return layouts()["continuous_2d"]


def scenario_obstacles(scenario: str) -> list[tuple[float, float, float, float]]:
    """The paper's rectangles [x_bottom_left, y_bottom_left, width, height] [units]."""
    maps = _config()["layouts"]
    if scenario not in maps:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {list(SCENARIOS)}")
    return [tuple(float(v) for v in r) for r in maps[scenario]]


def in_buffer(p: Sequence[float], rect: Sequence[float], buffer: float) -> bool:
    """True if point ``p`` is inside ``rect`` grown by ``buffer`` on every side (edges count)."""
    x, y, w, h = rect
    return x - buffer <= p[0] <= x + w + buffer and y - buffer <= p[1] <= y + h + buffer


def segment_hits_rect(p0: Sequence[float], p1: Sequence[float], rect: Sequence[float]) -> bool:
    """True if the segment p0 -> p1 touches the closed rectangle (Liang-Barsky clipping)."""
    x, y, w, h = rect
    t0, t1 = 0.0, 1.0
    d = (p1[0] - p0[0], p1[1] - p0[1])
    for k, lo, hi in ((0, x, x + w), (1, y, y + h)):
        if d[k] == 0.0:
            if not lo <= p0[k] <= hi:
                return False
            continue
        a, b = (lo - p0[k]) / d[k], (hi - p0[k]) / d[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 > t1:
            return False
    return True


class FarmPlaneEnv(gym.Env):
    """The paper's 2-D continuous plane; see the module docstring for the full contract."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: str = "simple",
        obstacles: Sequence[Sequence[float]] | None = None,
        start: Sequence[float] | None = None,
        goal: Sequence[float] | None = None,
        collision: str = "block",
        normalise: bool = False,
        revisit_cell: float = REVISIT_CELL,
        boundary_margin: float = BOUNDARY_MARGIN,
    ) -> None:
        cfg = _config()
        lo, hi = (float(v) for v in cfg["space"])
        self.low, self.high = lo, hi
        self.max_steps = int(cfg["max_steps"])
        self.goal_radius = float(cfg["goal_radius"])
        self.buffer = float(cfg["obstacle_buffer"])
        if collision not in COLLISIONS:
            raise ValueError(f"collision: expected one of {list(COLLISIONS)}, got {collision!r}")
        if not (revisit_cell > 0 and math.isfinite(revisit_cell)):
            raise ValueError(f"revisit_cell: must be a finite number > 0, got {revisit_cell!r}")
        self.scenario = scenario if obstacles is None else "custom"
        if obstacles is None:
            self.obstacles = scenario_obstacles(scenario)
        else:
            self.obstacles = [tuple(float(v) for v in r) for r in obstacles]
            for r in self.obstacles:
                if len(r) != 4 or r[2] <= 0 or r[3] <= 0:
                    raise ValueError(f"obstacle {list(r)}: expected [x, y, width > 0, height > 0]")
        route = DEFAULT_ROUTES.get(scenario, DEFAULT_ROUTES["simple"])
        self.start = np.array(route[0] if start is None else start, dtype=np.float64)
        self.goal = np.array(route[1] if goal is None else goal, dtype=np.float64)
        for name, p in (("start", self.start), ("goal", self.goal)):
            self._check_free(name, p)
        self.d0 = float(np.linalg.norm(self.goal - self.start))
        if self.d0 < self.goal_radius:
            raise ValueError("start lies within the goal radius")
        self.collision = collision
        self.normalise = normalise
        self.revisit_cell = float(revisit_cell)
        self.boundary_margin = float(boundary_margin)
        self.n_cells = int(math.ceil((hi - lo) / self.revisit_cell))
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        if normalise:
            self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        else:
            self.observation_space = gym.spaces.Box(lo, hi, (2,), np.float32)
        self.pos = self.start.copy()
        self.t = 0
        self.travelled = 0.0
        self.visited: set[tuple[int, int]] = set()

    def _check_free(self, name: str, p: np.ndarray) -> None:
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{name}: expected (x, y), got {p.tolist()}")
        if not (self.low <= p[0] <= self.high and self.low <= p[1] <= self.high):
            raise ValueError(f"{name} {p.tolist()} lies outside [{self.low}, {self.high}]^2")
        for r in self.obstacles:
            if in_buffer(p, r, self.buffer):
                raise ValueError(
                    f"{name} {p.tolist()} lies within {self.buffer} of obstacle {list(r)}"
                )

    # -- helpers --------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        if self.normalise:
            mid, half = (self.high + self.low) / 2, (self.high - self.low) / 2
            return ((self.pos - mid) / half).astype(np.float32)
        return self.pos.astype(np.float32)

    def _cell(self, p: np.ndarray) -> tuple[int, int]:
        c = np.floor((p - self.low) / self.revisit_cell).astype(int)
        c = np.clip(c, 0, self.n_cells - 1)
        return int(c[0]), int(c[1])

    def near_obstacle(self, p: Sequence[float]) -> bool:
        """True if ``p`` is within the buffer of (or inside) any obstacle."""
        return any(in_buffer(p, r, self.buffer) for r in self.obstacles)

    def near_boundary(self, p: Sequence[float]) -> bool:
        """True if ``p`` is closer than ``boundary_margin`` to an edge of the square."""
        m = self.boundary_margin
        return min(p[0] - self.low, self.high - p[0], p[1] - self.low, self.high - p[1]) < m

    def _info(self, outcome: str | None, terms: dict, collided: bool) -> dict[str, Any]:
        return {
            "outcome": outcome,
            "is_success": outcome == "success",
            "reward_terms": terms,
            "collided": collided,
            "position": self.pos.copy(),
            "distance_to_goal": float(np.linalg.norm(self.goal - self.pos)),
            "path_length": self.travelled,
            "travelled_m": self.travelled,
            "steps": self.t,
        }

    # -- gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = self.start.copy()
        self.t = 0
        self.travelled = 0.0
        self.visited = {self._cell(self.pos)}
        return self._obs(), self._info(None, {}, False)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        self.t += 1
        new = np.clip(self.pos + a, self.low, self.high)
        collided = self.collision == "block" and any(
            segment_hits_rect(self.pos, new, r) for r in self.obstacles
        )
        if not collided:
            self.travelled += float(np.linalg.norm(new - self.pos))
            self.pos = new
        d = float(np.linalg.norm(self.goal - self.pos))
        terms = dict.fromkeys(("goal", "obstacle", "boundary", "revisit", "step", "distance"), 0.0)
        outcome = None
        if d < self.goal_radius:
            terms["goal"] = REWARDS["goal"]
            outcome = "success"
        else:
            if collided or self.near_obstacle(self.pos):
                terms["obstacle"] = REWARDS["obstacle"]
            if self.near_boundary(self.pos):
                terms["boundary"] = REWARDS["boundary"]
            cell = self._cell(self.pos)
            if cell in self.visited:
                terms["revisit"] = REWARDS["revisit"]
            self.visited.add(cell)
            terms["step"] = REWARDS["step"]
            terms["distance"] = -d / self.d0
        terminated = outcome == "success"
        truncated = not terminated and self.t >= self.max_steps
        if truncated:
            outcome = "timeout"
        reward = float(sum(terms.values()))
        return self._obs(), reward, terminated, truncated, self._info(outcome, terms, collided)


def plot_layout(ax, env: FarmPlaneEnv, title: str = "") -> None:
    """Draw ``env``'s obstacles (black), buffers (grey outline), start (green), goal and its
    radius (red) on a matplotlib axis, as the paper's figure of the plane."""
    import matplotlib.patches as mpatches

    for x, y, w, h in env.obstacles:
        ax.add_patch(mpatches.Rectangle((x, y), w, h, color="black", alpha=0.8))
        b = env.buffer
        ax.add_patch(
            mpatches.Rectangle(
                (x - b, y - b), w + 2 * b, h + 2 * b, fill=False, ec="grey", lw=0.6, ls="--"
            )
        )
    ax.add_patch(mpatches.Circle(env.goal, env.goal_radius, color="red", alpha=0.3))
    ax.scatter(*env.start, color="green", s=80, zorder=5, label="start")
    ax.scatter(*env.goal, color="red", s=80, zorder=5, label="goal")
    ax.set_xlim(env.low, env.high)
    ax.set_ylim(env.low, env.high)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)

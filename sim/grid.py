"""``ugv/FarmGrid-v0``: the paper's discrete crop-field grid (FrozenLake-v1 semantics).

## Description
The paper's Stage 1 (section "Experimentation - Discrete Action Spaces") builds on Gymnasium's
FrozenLake-v1: a robot moves cell by cell over a crop field from the start ``S`` to the goal
``G``; ``H`` cells are crop plants (FrozenLake's holes): driving into one ends the episode.
``F`` cells are free ground. Maps are lists of row strings, top row first; the paper's two maps
are ``ugv_stack.experiments.layouts()["grid_maps"]`` ("8x8", and "10x10", which is 15 rows x
10 columns in the authors' code).

## Action Space
``Discrete(4)``, FrozenLake's numbering: 0 LEFT, 1 DOWN, 2 RIGHT, 3 UP (one cell). A move into
the border leaves the robot where it is (the step still counts).

With ``is_slippery=True`` the robot moves in the intended direction with probability 1/3 and
in each of the two perpendicular directions with probability 1/3 (FrozenLake's rule), drawn
from ``self.np_random``.
The move rule (``move``) lives in ``ugv_stack.experiments.grid_planners``, whose dynamic
programming computes the exact optimum on this same model.

## Observation Space
``Box(0, 1, (rows * cols,), float32)``: the one-hot vector of the cell index
``row * cols + col`` (the paper's "binary feature vector" of the state).

## Rewards
Sparse, as FrozenLake and the paper: +1 on reaching ``G``, 0 otherwise (a crop contact is not
penalised, it only ends the episode). ``info["reward_terms"] = {"goal": r}``.

## Starting State
The ``S`` cell.

## Episode End
Terminated on reaching ``G`` (``info["outcome"] = "success"``) or entering an ``H`` cell
(``"crop_contact"``). Truncated after ``max_steps`` moves (default 200, FrozenLake's time
limit for its 8x8 map; the paper does not state one) with outcome ``"timeout"``.
``info["outcome"]`` is None while the episode runs; ``info["cell"]`` is (row, col),
``info["steps"]`` the moves so far, ``info["is_success"]``.

## Arguments
``map_name`` a key of the paper's maps ("8x8", "10x10"), or ``desc`` a custom map (list of row
strings over ``SFHG``, rectangular, exactly one S and one G); ``is_slippery``; ``max_steps``.

## Version History
* v0: first version.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ugv_stack.errors import UserError
from ugv_stack.experiments.grid_planners import MOVES, find_cell, move, validate_desc

__all__ = ["FarmGridEnv", "MOVES", "find_cell", "move", "paper_map", "validate_desc"]

LEFT, DOWN, RIGHT, UP = 0, 1, 2, 3
ACTION_NAMES = ("LEFT", "DOWN", "RIGHT", "UP")
MAX_STEPS = 200  # FrozenLake-v1's TimeLimit for its 8x8 map [moves]


def paper_map(map_name: str) -> list[str]:
    """The paper's map ``map_name`` ("8x8" or "10x10") as row strings, top row first."""
    from ugv_stack.experiments import layouts

    maps = {k: v for k, v in layouts()["grid_maps"].items() if k != "note"}
    if map_name not in maps:
        raise UserError(f"unknown grid map {map_name!r}; expected one of {', '.join(maps)}")
    return list(maps[map_name])


class FarmGridEnv(gym.Env):
    """The paper's crop-field grid with FrozenLake-v1 dynamics (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        map_name: str | None = "8x8",
        desc: Sequence[str] | None = None,
        is_slippery: bool = False,
        max_steps: int = MAX_STEPS,
    ) -> None:
        self.desc = validate_desc(desc) if desc is not None else paper_map(str(map_name))
        if int(max_steps) < 1:
            raise UserError(f"max_steps must be >= 1, got {max_steps}")
        self.nrow, self.ncol = len(self.desc), len(self.desc[0])
        self.n_states = self.nrow * self.ncol
        self.is_slippery = bool(is_slippery)
        self.max_steps = int(max_steps)
        self.start = find_cell(self.desc, "S")
        self.goal = find_cell(self.desc, "G")
        self.action_space = gym.spaces.Discrete(4)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.n_states,), np.float32)
        self._eye = np.eye(self.n_states, dtype=np.float32)
        self.cell = self.start
        self._steps = 0

    def index(self, cell: tuple[int, int]) -> int:
        """Cell index ``row * cols + col`` (the position of the 1 in the observation)."""
        return cell[0] * self.ncol + cell[1]

    def _obs(self) -> np.ndarray:
        return self._eye[self.index(self.cell)].copy()

    def _info(self, outcome: str | None, reward: float) -> dict[str, Any]:
        return {
            "outcome": outcome,
            "is_success": outcome == "success",
            "reward_terms": {"goal": reward},
            "cell": self.cell,
            "steps": self._steps,
        }

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.cell = self.start
        self._steps = 0
        return self._obs(), self._info(None, 0.0)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = int(action)
        if not 0 <= a < 4:
            raise UserError(f"grid action must be 0..3 (LEFT, DOWN, RIGHT, UP), got {action!r}")
        if self.is_slippery:
            a = (a + int(self.np_random.integers(3)) - 1) % 4  # intended or a perpendicular
        self.cell = move(self.desc, self.cell, a)
        self._steps += 1
        ch = self.desc[self.cell[0]][self.cell[1]]
        outcome = {"G": "success", "H": "crop_contact"}.get(ch)
        reward = 1.0 if ch == "G" else 0.0
        terminated = outcome is not None
        truncated = not terminated and self._steps >= self.max_steps
        if truncated:
            outcome = "timeout"
        return self._obs(), reward, terminated, truncated, self._info(outcome, reward)

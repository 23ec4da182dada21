"""Run one episode of the FarmNav env with a simple policy and keep what a picture needs.

Policies: ``"random"`` (uniform actions from a seeded generator) and ``"scripted"`` (the
pure-pursuit follower of ``ugv_stack.bridge.sim`` on the env's global path and true pose), or
any callable ``policy(obs, info) -> action``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sim.env import FarmNavEnv
from ugv_stack.messages import Pose2D
from ugv_stack.policy.observation import twist_to_action


@dataclass
class EpisodeResult:
    """Outcome and traces of one episode (field frame, metres, seconds)."""

    outcome: str
    steps: int
    time_s: float
    path_length_m: float
    travelled_m: float
    min_person_dist_m: float
    episode_return: float
    goal: tuple[float, float]
    crop_id: str
    trajectory: np.ndarray  # (n, 3) x, y, yaw
    people_tracks: np.ndarray  # (n, k, 2)
    global_path: np.ndarray
    events: list[tuple[float, float, str]] = field(default_factory=list)
    reward_sums: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready summary (no arrays; inf as None)."""

        def num(x: float) -> float | None:
            return round(float(x), 4) if math.isfinite(x) else None

        return {
            "outcome": self.outcome,
            "steps": self.steps,
            "time_s": num(self.time_s),
            "path_length_m": num(self.path_length_m),
            "travelled_m": num(self.travelled_m),
            "min_person_dist_m": num(self.min_person_dist_m),
            "return": num(self.episode_return),
            "goal": [num(self.goal[0]), num(self.goal[1])],
            "crop_id": self.crop_id,
            "events": [{"x": num(x), "y": num(y), "kind": k} for x, y, k in self.events],
            "reward_terms": {k: num(v) for k, v in self.reward_sums.items()},
        }


def scripted_policy(env: FarmNavEnv) -> Callable[[np.ndarray, dict], np.ndarray]:
    """Pure pursuit on the env's current global path, from the true pose in ``info``."""
    from ugv_stack.bridge.sim import PurePursuit

    state: dict = {"path_id": None, "pp": None}

    def act(obs: np.ndarray, info: dict) -> np.ndarray:
        path = env.global_path
        if state["path_id"] != id(path):
            state["path_id"], state["pp"] = id(path), PurePursuit(path, goal_tolerance_m=0.05)
        cmd = state["pp"].command(Pose2D(*info["pose"]), env.last_scan)
        return twist_to_action(cmd.v, cmd.w, env.layout)

    return act


def run_episode(
    env: FarmNavEnv,
    policy: str | Callable[[np.ndarray, dict], np.ndarray] = "scripted",
    *,
    seed: int | None = None,
    options: dict | None = None,
) -> EpisodeResult:
    """Reset ``env`` with ``seed`` / ``options`` and run it to the end with ``policy``."""
    obs, info = env.reset(seed=seed, options=options)
    if policy == "random":
        rng = np.random.default_rng(seed)

        def act(o, i):
            return rng.uniform(-1.0, 1.0, 2).astype(np.float32)

    elif policy == "scripted":
        act = scripted_policy(env)
    elif callable(policy):
        act = policy
    else:
        raise ValueError(f"unknown policy {policy!r}; choose 'random' or 'scripted'")
    people = [env.world.people_positions()]
    total, sums = 0.0, {}
    while True:
        obs, r, terminated, truncated, info = env.step(act(obs, info))
        total += r
        for k, v in info["reward_terms"].items():
            sums[k] = sums.get(k, 0.0) + v
        people.append(env.world.people_positions())
        if terminated or truncated:
            break
    k = len(env.world.walkers)
    return EpisodeResult(
        outcome=info["outcome"],
        steps=info["steps"],
        time_s=info["time_s"],
        path_length_m=info["path_length_m"],
        travelled_m=info["travelled_m"],
        min_person_dist_m=info["min_person_dist_m"],
        episode_return=total,
        goal=info["goal"],
        crop_id=info["crop_id"],
        trajectory=np.array(env.trajectory),
        people_tracks=np.array(people).reshape(len(people), k, 2),
        global_path=np.array(env.global_path),
        events=[(e.x, e.y, e.kind) for e in env.contacts],
        reward_sums=sums,
    )

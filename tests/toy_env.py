"""A tiny continuous task for learning tests: drive a point to the origin.

Observation: position (x, y) in [-1, 1]^2 padded with zeros to ``n_obs``; action: velocity in
[-1, 1]^2 (0.1 per step); reward -|p| per step, +5 on reaching within 0.1; 30 steps at most.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

# Trainer overrides that fit the toy task: small networks, a short warm-up, one environment.
TOY = {
    "hidden": [64, 64],
    "batch_size": 128,
    "learning_starts": 300,
    "updates_per_step": 1.0,
    "n_envs": 1,
    "reward_scale": 1.0,
    "buffer_size": 20000,
}


class PointGoal(gym.Env):
    def __init__(self, n_obs: int = 4) -> None:
        self.n_obs = n_obs
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (n_obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.p = np.zeros(2)
        self.t = 0

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.n_obs, np.float32)
        o[:2] = self.p
        return o

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p = self.np_random.uniform(-1.0, 1.0, 2)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.p = np.clip(self.p + 0.1 * np.clip(action, -1, 1), -1.0, 1.0)
        self.t += 1
        d = float(np.linalg.norm(self.p))
        done = d < 0.1
        r = -d + (5.0 if done else 0.0)
        trunc = self.t >= 30 and not done
        outcome = "success" if done else ("timeout" if trunc else None)
        return self._obs(), r, done, trunc, {"outcome": outcome, "reward_terms": {"dist": -d}}


def evaluate(actor_fn, episodes: int = 20, seed: int = 123) -> float:
    """Mean return of a deterministic policy ``actor_fn(obs) -> action``."""
    env = PointGoal()
    total = 0.0
    for k in range(episodes):
        o, _ = env.reset(seed=seed + k)
        while True:
            o, r, te, tr, _ = env.step(actor_fn(o))
            total += r
            if te or tr:
                break
    return total / episodes

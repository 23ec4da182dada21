"""Uniform replay buffer over numpy arrays (seeded sampling, savable)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class ReplayBuffer:
    """Ring buffer of (obs, act, rew, next_obs, done) with ``done`` = terminated only."""

    def __init__(self, capacity: int, n_obs: int, n_act: int) -> None:
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, n_obs), np.float32)
        self.next_obs = np.zeros((capacity, n_obs), np.float32)
        self.act = np.zeros((capacity, n_act), np.float32)
        self.rew = np.zeros((capacity, 1), np.float32)
        self.done = np.zeros((capacity, 1), np.float32)
        self.pos = 0
        self.size = 0

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Add a batch of transitions (leading dimension = environments)."""
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.act[idx], self.next_obs[idx] = obs, act, next_obs
        self.rew[idx, 0], self.done[idx, 0] = rew, done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        i = rng.integers(0, self.size, size=batch)
        return {
            "obs": self.obs[i],
            "act": self.act[i],
            "rew": self.rew[i],
            "next_obs": self.next_obs[i],
            "done": self.done[i],
        }

    def save(self, path: str | Path) -> None:
        n = self.size
        np.savez_compressed(
            path,
            obs=self.obs[:n],
            act=self.act[:n],
            rew=self.rew[:n],
            next_obs=self.next_obs[:n],
            done=self.done[:n],
            pos=self.pos,
        )

    def load(self, path: str | Path) -> None:
        d = np.load(path)
        n = min(len(d["obs"]), self.capacity)
        self.obs[:n], self.act[:n], self.rew[:n] = d["obs"][:n], d["act"][:n], d["rew"][:n]
        self.next_obs[:n], self.done[:n] = d["next_obs"][:n], d["done"][:n]
        self.size, self.pos = n, int(d["pos"]) % self.capacity

"""Uniform replay buffer over numpy arrays (seeded sampling, savable), and n-step returns."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np


class ReplayBuffer:
    """Ring buffer of (obs, act, rew, next_obs, done) with ``done`` = terminated only.

    ``discounted=True`` adds a ``disc`` column: the factor on the bootstrap value of each
    transition (gamma^m for an m-step return, :class:`NStepAdder`); without it the learner uses
    its own gamma."""

    def __init__(self, capacity: int, n_obs: int, n_act: int, discounted: bool = False) -> None:
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, n_obs), np.float32)
        self.next_obs = np.zeros((capacity, n_obs), np.float32)
        self.act = np.zeros((capacity, n_act), np.float32)
        self.rew = np.zeros((capacity, 1), np.float32)
        self.done = np.zeros((capacity, 1), np.float32)
        self.disc = np.zeros((capacity, 1), np.float32) if discounted else None
        self.pos = 0
        self.size = 0

    def _columns(self) -> dict[str, np.ndarray]:
        cols = {
            "obs": self.obs,
            "act": self.act,
            "rew": self.rew,
            "next_obs": self.next_obs,
            "done": self.done,
        }
        if self.disc is not None:
            cols["disc"] = self.disc
        return cols

    def add(self, obs, act, rew, next_obs, done, disc=None) -> None:
        """Add a batch of transitions (leading dimension = environments); ``disc`` exactly when
        the buffer is ``discounted``."""
        if (disc is None) != (self.disc is None):
            raise ValueError("ReplayBuffer.add: pass disc exactly when the buffer is discounted")
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.act[idx], self.next_obs[idx] = obs, act, next_obs
        self.rew[idx, 0], self.done[idx, 0] = rew, done
        if self.disc is not None:
            self.disc[idx, 0] = disc
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        i = rng.integers(0, self.size, size=batch)
        return {k: v[i] for k, v in self._columns().items()}

    def save(self, path: str | Path) -> None:
        n = self.size
        np.savez_compressed(path, pos=self.pos, **{k: v[:n] for k, v in self._columns().items()})

    def load(self, path: str | Path) -> None:
        d = np.load(path)
        if ("disc" in d) != (self.disc is not None):
            raise ValueError(
                f"{path}: saved with{'' if 'disc' in d else 'out'} n-step discounts, "
                f"but this run uses {'n-step' if self.disc is not None else 'one-step'} returns"
            )
        n = min(len(d["obs"]), self.capacity)
        for k, col in self._columns().items():
            col[:n] = d[k][:n]
        self.size, self.pos = n, int(d["pos"]) % self.capacity


class NStepAdder:
    """Writes each environment's transitions into ``buffer`` as n-step ones (Sutton & Barto 7.1).

    From ``n`` consecutive steps of one environment, (s_t, a_t, r_t + gamma r_t+1 + ... +
    gamma^(n-1) r_t+n-1, s_t+n, done, gamma^n). An episode's end flushes its last steps with
    shorter sums (m < n steps, gamma^m): ``done`` = 1 after a termination, 0 after a truncation
    (the learner bootstraps from the final observation). ``buffer`` must be ``discounted``."""

    def __init__(self, buffer: ReplayBuffer, n_envs: int, n: int, gamma: float) -> None:
        if n < 1:
            raise ValueError(f"NStepAdder: n must be >= 1, got {n}")
        self.buffer, self.n, self.gamma = buffer, int(n), float(gamma)
        self._pending: list[deque] = [deque() for _ in range(n_envs)]

    def _emit(self, steps: list, next_obs: np.ndarray, done: float, out: list) -> None:
        ret = 0.0
        for k, (_, _, r) in enumerate(steps):
            ret += self.gamma**k * float(r)
        o, a, _ = steps[0]
        out.append((o, a, ret, next_obs, done, self.gamma ** len(steps)))

    def add(self, obs, act, rew, next_obs, term, trunc) -> None:
        """One vector step: ``next_obs`` is each environment's final observation where its
        episode ended (``term`` or ``trunc``), else the next one."""
        out: list = []
        for i, q in enumerate(self._pending):
            q.append((obs[i].copy(), act[i].copy(), rew[i]))
            if term[i] or trunc[i]:
                steps = list(q)
                for j in range(len(steps)):
                    self._emit(steps[j:], next_obs[i], float(bool(term[i])), out)
                q.clear()
            elif len(q) == self.n:
                self._emit(list(q), next_obs[i], 0.0, out)
                q.popleft()
        if out:
            o, a, r, nx, d, g = zip(*out, strict=True)
            self.buffer.add(np.stack(o), np.stack(a), r, np.stack(nx), d, g)

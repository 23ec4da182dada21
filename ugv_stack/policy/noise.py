"""Exploration noise processes over normalised actions (numpy, seeded)."""

from __future__ import annotations

import numpy as np


class GaussianNoise:
    """Independent N(0, sigma^2) per step (TD3)."""

    def __init__(self, sigma: float, shape: tuple[int, int], rng: np.random.Generator) -> None:
        self.sigma, self.shape, self.rng = sigma, shape, rng

    def sample(self) -> np.ndarray:
        return self.rng.normal(0.0, self.sigma, size=self.shape)

    def reset(self, i: int) -> None:
        """Nothing to reset for environment ``i``."""


class OrnsteinUhlenbeckNoise:
    """dx = theta * (mu - x) dt + sigma * sqrt(dt) * N(0, 1), one process per environment (DDPG)."""

    def __init__(
        self,
        sigma: float,
        shape: tuple[int, int],
        rng: np.random.Generator,
        theta: float = 0.15,
        dt: float = 1.0,
        mu: float = 0.0,
    ) -> None:
        self.sigma, self.theta, self.dt, self.mu = sigma, theta, dt, mu
        self.shape, self.rng = shape, rng
        self.x = np.zeros(shape)

    def sample(self) -> np.ndarray:
        self.x = (
            self.x
            + self.theta * (self.mu - self.x) * self.dt
            + self.sigma * np.sqrt(self.dt) * self.rng.normal(size=self.shape)
        )
        return self.x.copy()

    def reset(self, i: int) -> None:
        self.x[i] = 0.0

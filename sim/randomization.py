"""Domain-randomisation switches and their per-episode draw.

Each switch is a (low, high) range drawn uniformly once per episode, or None to keep the nominal
value. ``DomainRandomization()`` switches everything on with moderate ranges;
``DomainRandomization.off()`` switches everything off (same as passing ``randomize=None``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DomainRandomization:
    """Ranges drawn per episode; None disables a switch.

    ``lidar_noise_std`` [m], ``lidar_dropout`` [probability per beam], ``latency_steps``
    [control steps, integers, inclusive], ``wheel_friction`` [Coulomb coefficient; lower means
    more slip], ``mass_scale`` [factor on body and LiDAR mass], ``people_speed_scale`` [factor].
    """

    lidar_noise_std: tuple[float, float] | None = (0.005, 0.03)
    lidar_dropout: tuple[float, float] | None = (0.0, 0.05)
    latency_steps: tuple[int, int] | None = (0, 2)
    wheel_friction: tuple[float, float] | None = (0.5, 1.2)
    mass_scale: tuple[float, float] | None = (0.85, 1.3)
    people_speed_scale: tuple[float, float] | None = (0.75, 1.25)

    @classmethod
    def off(cls) -> DomainRandomization:
        return cls(None, None, None, None, None, None)

    def sample(self, rng: np.random.Generator) -> Randomized:
        """Draw one episode's values (always the same number of draws, for determinism)."""
        u = rng.random(6)

        def pick(rng_: tuple[float, float] | None, x: float, default: float) -> float:
            return default if rng_ is None else float(rng_[0] + x * (rng_[1] - rng_[0]))

        lat = 0
        if self.latency_steps is not None:
            lo, hi = self.latency_steps
            lat = int(lo + min(int(u[2] * (hi - lo + 1)), hi - lo))
        return Randomized(
            lidar_noise_std=None
            if self.lidar_noise_std is None
            else pick(self.lidar_noise_std, u[0], 0.0),
            lidar_dropout=None if self.lidar_dropout is None else pick(self.lidar_dropout, u[1], 0),
            latency_steps=lat,
            wheel_friction=pick(self.wheel_friction, u[3], NOMINAL_WHEEL_FRICTION),
            mass_scale=pick(self.mass_scale, u[4], 1.0),
            people_speed_scale=pick(self.people_speed_scale, u[5], 1.0),
        )


NOMINAL_WHEEL_FRICTION = 1.0  # rubber on soil [-]


@dataclass(frozen=True)
class Randomized:
    """One episode's drawn values; None for the LiDAR terms means "use the LidarConfig"."""

    lidar_noise_std: float | None = None
    lidar_dropout: float | None = None
    latency_steps: int = 0
    wheel_friction: float = NOMINAL_WHEEL_FRICTION
    mass_scale: float = 1.0
    people_speed_scale: float = 1.0

"""A hand-written goal-seeking policy over the same observation (no learning, no torch).

Turns toward the sub-goal and drives when roughly facing it; slows when the front sectors are
close. A baseline for benchmarks and a stand-in for the learned policy in runtime tests.
"""

from __future__ import annotations

import math

import numpy as np

from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout


class HeadingPolicy:
    """obs -> (v [m/s], w [rad/s]); ``layout`` as the learned policies' cards."""

    def __init__(self, layout: ObservationLayout = DEFAULT_LAYOUT, k_w: float = 2.5) -> None:
        self.layout = layout
        self.k_w = k_w

    def __call__(self, obs: np.ndarray) -> tuple[float, float]:
        n = self.layout.n_sectors
        angle = float(obs[n + 1]) * math.pi
        front = obs[n // 2 - 2 : n // 2 + 2].min() * self.layout.range_norm_m
        w = max(-self.layout.w_max, min(self.layout.w_max, self.k_w * angle))
        v = self.layout.v_max * max(0.0, math.cos(angle)) ** 4
        v *= min(1.0, max(0.0, (front - 0.15) / 0.3))
        return v, w

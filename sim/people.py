"""Walking people, evaluated fast: the same motion as :meth:`PersonPath.position`.

People follow their waypoints at their speed (times ``speed_scale`` for domain randomisation),
starting ``phase`` metres along the path; they ignore the robot (the worst case).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence

import numpy as np

from ugv_stack.field import PersonPath
from ugv_stack.safety.geometry import arc_points


class Walkers:
    """Positions [m] and velocities [m/s] of ``paths`` at time ``t`` [s], precomputed polylines."""

    def __init__(
        self,
        paths: Sequence[PersonPath],
        phases: Sequence[float] | None = None,
        speed_scale: Sequence[float] | None = None,
    ) -> None:
        self.paths = list(paths)
        k = len(self.paths)
        self.phases = np.zeros(k) if phases is None else np.asarray(phases, float)
        scale = np.ones(k) if speed_scale is None else np.asarray(speed_scale, float)
        self.speeds = np.array([p.speed for p in self.paths], float) * scale
        self.radii = np.array([p.radius for p in self.paths], float)
        self._poly = [p.polyline() for p in self.paths]
        self._seg = [np.diff(q, axis=0) for q in self._poly]
        self._len = [np.linalg.norm(s, axis=1) for s in self._seg]
        self._cum = [np.concatenate([[0.0], np.cumsum(n)]) for n in self._len]
        self.lengths = np.array([c[-1] for c in self._cum], float)  # walked loop length [m]
        self._cum_list = [c.tolist() for c in self._cum]
        self._cache_t: float | None = None
        self._cache_pos = np.zeros((k, 2))

    def __len__(self) -> int:
        return len(self.paths)

    def _locate(self, i: int, t: float) -> tuple[int, float]:
        cum = self._cum_list[i]
        total = cum[-1]
        if total <= 0:
            return 0, 0.0
        s = (float(self.speeds[i]) * t + float(self.phases[i])) % total
        j = min(max(bisect_right(cum, s) - 1, 0), len(cum) - 2)
        return j, (s - cum[j]) / max(cum[j + 1] - cum[j], 1e-12)

    def positions(self, t: float) -> np.ndarray:
        """(k, 2) positions [m] at ``t`` [s] (a fresh array)."""
        if t == self._cache_t:
            return self._cache_pos.copy()
        out = np.zeros((len(self.paths), 2))
        for i in range(len(self.paths)):
            if self._cum_list[i][-1] <= 0:
                out[i] = self._poly[i][0]
                continue
            j, u = self._locate(i, t)
            out[i] = self._poly[i][j] + u * self._seg[i][j]
        self._cache_t, self._cache_pos = t, out
        return out.copy()

    def velocities(self, t: float) -> np.ndarray:
        """(k, 2) velocities [m/s] at ``t`` [s] (along the current leg)."""
        out = np.zeros((len(self.paths), 2))
        for i in range(len(self.paths)):
            if self._cum[i][-1] <= 0:
                continue
            j, _ = self._locate(i, t)
            out[i] = self._seg[i][j] / max(self._len[i][j], 1e-12) * self.speeds[i]
        return out

    def positions_at(self, times: np.ndarray) -> np.ndarray:
        """(k, T, 2) positions [m] at each of ``times`` [s], vectorised over the times."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        out = np.zeros((len(self.paths), len(t), 2))
        for i, cum in enumerate(self._cum):
            if cum[-1] <= 0:
                out[i] = self._poly[i][0]
                continue
            s = (float(self.speeds[i]) * t + float(self.phases[i])) % cum[-1]
            j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
            u = (s - cum[j]) / np.maximum(cum[j + 1] - cum[j], 1e-12)
            out[i] = self._poly[i][j] + u[:, None] * self._seg[i][j]
        return out

    def route_clearance(self, route: np.ndarray, dt: float) -> float:
        """Smallest distance [m] from the point ``route[n]`` at time ``n dt`` [s] to any
        walker's body surface (inf without walkers)."""
        route = np.asarray(route, dtype=np.float64).reshape(-1, 2)
        if not len(self.paths) or not len(route):
            return float("inf")
        q = self.positions_at(np.arange(len(route)) * dt)  # (k, T, 2)
        d = np.hypot(q[..., 0] - route[:, 0], q[..., 1] - route[:, 1]) - self.radii[:, None]
        return float(d.min())

    def min_clearance(self, xy: tuple[float, float], horizon_s: float, dt: float = 0.1) -> float:
        """Smallest distance [m] from ``xy`` to any walker's body surface over [0, horizon_s]."""
        t = np.arange(0.0, horizon_s + 1e-9, dt)
        return self.route_clearance(np.broadcast_to(np.asarray(xy, np.float64), (len(t), 2)), dt)


def predicted_clearance(
    pose: tuple[float, float, float],
    twist: tuple[float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    radii: np.ndarray,
    horizon_s: float = 2.0,
    dt: float = 0.1,
) -> float:
    """Smallest distance [m] from the robot's centre to any person's body surface over the next
    ``horizon_s`` [s], both moving on as now: the robot on the arc of ``twist`` (v [m/s], w
    [rad/s]) from ``pose`` (x, y, yaw), people in a straight line at ``velocities`` [m/s].

    This is what a tracker-based observation can predict (constant velocity), unlike the
    walkers' true future, which turns at waypoints no sensor sees. Inf without people.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if not len(pos):
        return float("inf")
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    t = np.arange(0.0, horizon_s + 1e-9, dt)
    r = arc_points(pose, np.array([twist], dtype=np.float64), t)[0]  # (T, 2), the supervisor's
    rx, ry = r[:, 0], r[:, 1]
    px = pos[:, :1] + vel[:, :1] * t  # (k, T)
    py = pos[:, 1:] + vel[:, 1:] * t
    d = np.hypot(px - rx, py - ry) - np.asarray(radii, dtype=np.float64).reshape(-1, 1)
    return float(d.min())

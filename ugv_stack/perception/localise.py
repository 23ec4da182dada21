"""Scan-to-map localisation: keeps ``map -> odom`` right by matching LiDAR returns to the field map.

Wheel odometry drifts (here about 0.2 m over a 40 s drive), and the stack trusts the field frame:
the supervisor protects plants at their mapped positions and the people tracker ignores returns
on mapped plants. With 0.2 m of drift, mapped plants become "people" that stop the robot next to
them for good. As AMCL does for Nav2 (REP-105), the EKF keeps ``odom -> base_footprint``
continuous and this stage corrects ``map -> odom``.

Per scan, :func:`match_step` moves the returns into the field frame with the current estimate,
pairs each with the nearest mapped surface (a plant or stone circle, or one of the four fence
lines) within ``gate_m``, and takes one Gauss-Newton step on the point-to-surface distances with
Huber weights, over (dx, dy) [m] and a rotation dyaw [rad] about the robot. Run every scan, one
step is a filter: drift between scans is millimetres, far below the plant spacing (0.25 m and
more), so a return never pairs with the wrong plant. A step is refused (None) when fewer than
``min_points`` returns on fewer than ``min_landmarks`` landmarks were paired or the information
is degenerate in some direction (``min_info``); the runtime applies an accepted step times
``gain``, clipped to ``max_step_m`` / ``max_step_rad``.

Not a global localiser: it needs a start pose within ``gate_m`` of the truth (the mission's start
pose), and it trusts the map: plants that are not where the map says pull the estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ugv_stack.field import FieldMap
from ugv_stack.messages import Pose2D


@dataclass(frozen=True)
class LocaliseConfig:
    """Matching and acceptance parameters (metres, radians)."""

    gate_m: float = 0.12  # returns farther than this from every mapped surface are not paired
    huber_m: float = 0.03  # residuals beyond this get weight huber / |r|
    min_points: int = 12
    min_landmarks: int = 3  # distinct plants, stones or fence sides
    min_info: float = 20.0  # smallest eigenvalue of the (x, y) information [1/m^2]
    gain: float = 0.5  # share of an accepted step applied per scan
    max_step_m: float = 0.05
    max_step_rad: float = 0.03
    max_range_m: float = 3.5


@dataclass(frozen=True)
class MatchStep:
    """One accepted Gauss-Newton step in the field frame: translation (dx, dy) [m] and rotation
    ``dyaw`` [rad] about the robot; ``points`` paired returns, ``landmarks`` distinct landmarks,
    ``rms_m`` their residual before the step."""

    dx: float
    dy: float
    dyaw: float
    points: int
    landmarks: int
    rms_m: float


class MapMatcher:
    """The field's plants, stones and fence, indexed for :meth:`step`."""

    def __init__(self, field: FieldMap, config: LocaliseConfig | None = None) -> None:
        self.config = config or LocaliseConfig()
        self.width, self.height = float(field.width), float(field.height)
        c, r = field.static_circles()
        self._centers = np.asarray(c, dtype=np.float64).reshape(-1, 2)
        self._radii = np.asarray(r, dtype=np.float64).reshape(-1)
        self._tree = cKDTree(self._centers) if len(self._centers) else None
        self._rmax = float(self._radii.max()) if len(self._radii) else 0.0

    def step(self, pts: np.ndarray, pose: Pose2D) -> MatchStep | None:
        """One step from ``pose`` (field frame) for returns ``pts`` (n, 2) [m] in the robot frame,
        or None when the match is not trustworthy (see the module docstring)."""
        cfg = self.config
        if len(pts) == 0:
            return None
        r2 = np.einsum("ij,ij->i", pts, pts)
        pts = pts[r2 <= cfg.max_range_m**2]
        if len(pts) < cfg.min_points:
            return None
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        rel = np.column_stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]])
        world = rel + (pose.x, pose.y)
        n = len(world)
        res = np.full(n, np.inf)  # signed distance to the paired surface [m]
        nx, ny = np.zeros(n), np.zeros(n)  # its outward normal
        lm = np.full(n, -1, dtype=np.int64)  # landmark id: circle index, or -1..-4 fence side
        if self._tree is not None:
            d, i = self._tree.query(world, k=1, distance_upper_bound=self._rmax + cfg.gate_m)
            ok = np.isfinite(d) & (d > 1e-9)
            i = np.where(ok, i, 0)
            e = d - self._radii[i]
            ok &= np.abs(e) <= cfg.gate_m
            res[ok] = e[ok]
            diff = world[ok] - self._centers[i[ok]]
            nx[ok], ny[ok] = diff[:, 0] / d[ok], diff[:, 1] / d[ok]
            lm[ok] = i[ok]
        big = len(self._centers)
        for k, (e, gx, gy) in enumerate(
            (
                (world[:, 0], -1.0, 0.0),  # x = 0 side; residual measured into the field
                (self.width - world[:, 0], 1.0, 0.0),
                (world[:, 1], 0.0, -1.0),
                (self.height - world[:, 1], 0.0, 1.0),
            )
        ):
            # A return on the fence lies at distance e inside the field from that side: the
            # residual of the point against the wall is -e along the outward normal (gx, gy).
            better = (np.abs(e) <= cfg.gate_m) & (np.abs(e) < np.abs(res))
            res[better] = -e[better]
            nx[better], ny[better] = gx, gy
            lm[better] = big + k
        used = np.isfinite(res)
        m = int(np.count_nonzero(used))
        landmarks = len(np.unique(lm[used])) if m else 0
        if m < cfg.min_points or landmarks < cfg.min_landmarks:
            return None
        e, ax, ay = res[used], nx[used], ny[used]
        # d(residual)/d(dx, dy, dyaw): the normal, and the normal . perp(point - robot).
        ath = ax * -rel[used, 1] + ay * rel[used, 0]
        J = np.column_stack([ax, ay, ath])
        a = np.abs(e)
        w = np.where(a <= cfg.huber_m, 1.0, cfg.huber_m / np.maximum(a, 1e-12))
        H = (J * w[:, None]).T @ J
        g = (J * w[:, None]).T @ e
        if not np.linalg.eigvalsh(H[:2, :2])[0] >= cfg.min_info:
            return None
        try:
            delta = -np.linalg.solve(H + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(delta).all():
            return None
        rms = float(np.sqrt(np.mean(e * e)))
        return MatchStep(float(delta[0]), float(delta[1]), float(delta[2]), m, landmarks, rms)


def apply_step(
    map_from_odom: Pose2D, odom_pose: Pose2D, step: MatchStep, config: LocaliseConfig
) -> Pose2D:
    """The new ``map -> odom`` after moving the robot's field pose by ``step`` (times ``gain``,
    clipped): the robot's odometry pose ``odom_pose`` then maps to the corrected field pose."""
    k = config.gain
    dx, dy, dth = k * step.dx, k * step.dy, k * step.dyaw
    norm = math.hypot(dx, dy)
    if norm > config.max_step_m:
        dx, dy = dx * config.max_step_m / norm, dy * config.max_step_m / norm
    dth = max(-config.max_step_rad, min(config.max_step_rad, dth))
    m = map_from_odom
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    # Robot in the field frame now, then corrected: position shifted, heading turned about it.
    bx = m.x + c * odom_pose.x - s * odom_pose.y + dx
    by = m.y + s * odom_pose.x + c * odom_pose.y + dy
    yaw = m.yaw + dth
    # map_from_odom' such that map_from_odom' * odom_pose = (bx, by).
    c2, s2 = math.cos(yaw), math.sin(yaw)
    x0 = bx - (c2 * odom_pose.x - s2 * odom_pose.y)
    y0 = by - (s2 * odom_pose.x + c2 * odom_pose.y)
    return Pose2D(x0, y0, math.atan2(math.sin(yaw), math.cos(yaw)))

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
from ugv_stack.jit import kernel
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
    stride: int = 2  # every stride-th return is matched (180 of an LDS-01's 360 are plenty)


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
    """The field's plants, stones and fence, indexed for :meth:`step`.

    The index is a raster (``CELL_M``) holding each cell's two nearest plant or stone centres,
    so pairing a return costs a lookup and two distances instead of a k-d tree query."""

    CELL_M = 0.05

    def __init__(self, field: FieldMap, config: LocaliseConfig | None = None) -> None:
        self.config = config or LocaliseConfig()
        self.width, self.height = float(field.width), float(field.height)
        c, r = field.static_circles()
        self._centers = np.asarray(c, dtype=np.float64).reshape(-1, 2)
        self._radii = np.asarray(r, dtype=np.float64).reshape(-1)
        n = len(self._centers)
        self._n = n
        self._nx = max(int(math.ceil(self.width / self.CELL_M)), 1)
        self._ny = max(int(math.ceil(self.height / self.CELL_M)), 1)
        # Sentinel centre n: far away, radius 0 (never within the gate).
        self._cx = np.append(self._centers[:, 0], 1e9)
        self._cy = np.append(self._centers[:, 1], 1e9)
        self._cr = np.append(self._radii, 0.0)
        self._near = np.zeros((1, 1, 2), dtype=np.intp)  # no circles: the kernel skips them
        if n:
            xs = (np.arange(self._nx) + 0.5) * self.CELL_M
            ys = (np.arange(self._ny) + 0.5) * self.CELL_M
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            k = min(2, n)
            _, idx = cKDTree(self._centers).query(np.column_stack([gx.ravel(), gy.ravel()]), k=k)
            idx = np.asarray(idx).reshape(self._nx, self._ny, k)
            near = idx if k == 2 else np.concatenate([idx, np.full_like(idx, n)], axis=2)
            self._near = np.ascontiguousarray(near, dtype=np.intp)
        # Compile (or load) the kernel now, not on the control loop's first scan: for writable
        # returns and for read-only ones (a scan's cached points), two numba specialisations.
        warm = np.zeros((self.config.min_points, 2))
        self.step(warm, Pose2D(0.0, 0.0, 0.0))
        warm.flags.writeable = False
        self.step(warm, Pose2D(0.0, 0.0, 0.0))

    def step(self, pts: np.ndarray, pose: Pose2D) -> MatchStep | None:
        """One step from ``pose`` (field frame) for returns ``pts`` (n, 2) [m] in the robot frame,
        or None when the match is not trustworthy (see the module docstring)."""
        cfg = self.config
        if len(pts) < cfg.min_points:
            return None
        sums, n, m, landmarks = _match_sums(
            np.ascontiguousarray(pts, dtype=np.float64),
            cfg.stride,
            pose.x,
            pose.y,
            pose.yaw,
            cfg.max_range_m**2,
            self.width,
            self.height,
            self._near,
            self._cx,
            self._cy,
            self._cr,
            self._n,
            self.CELL_M,
            cfg.gate_m,
            cfg.huber_m,
        )
        if n < cfg.min_points or m < cfg.min_points or landmarks < cfg.min_landmarks:
            return None
        h00, h01, h02, h11, h12, h22, g0, g1, g2, ee = (float(v) for v in sums)
        # Smallest eigenvalue of the (x, y) block, closed form.
        half_tr, half_diff = 0.5 * (h00 + h11), 0.5 * (h00 - h11)
        if not half_tr - math.sqrt(half_diff * half_diff + h01 * h01) >= cfg.min_info:
            return None
        H = np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22 + 1e-9]])
        try:
            delta = -np.linalg.solve(H, np.array([g0, g1, g2]))
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(delta).all():
            return None
        rms = math.sqrt(ee / m)
        return MatchStep(float(delta[0]), float(delta[1]), float(delta[2]), m, landmarks, rms)


@kernel
def _match_sums(pts, stride, px, py, yaw, max_r2, width, height, near, cx, cy, cr, ncirc, cell,
                gate, huber):  # fmt: skip
    """The pairing and the Gauss-Newton sums of :meth:`MapMatcher.step`, in one loop.

    Every ``stride``-th return of ``pts`` (robot frame [m]) within ``sqrt(max_r2)`` is moved to
    the field frame with the pose (``px``, ``py``, ``yaw``) and paired with the nearest surface:
    the nearest fence side (residual along its outward normal), or the nearer of the raster cell's
    two plant / stone circles (``near`` (nx, ny, 2) indices into ``cx``, ``cy``, ``cr``; index
    ``ncirc`` is a far sentinel) when its surface is nearer. Ties go to the first (the fence
    sides in the order x = 0, x = width, y = 0, y = height; then the cell's first circle).
    Pairs within ``gate`` [m] enter the Huber-weighted normal equations.

    Returns (sums, n, m, landmarks): sums = (H00, H01, H02, H11, H12, H22, g0, g1, g2, sum of
    squared residuals) over the paired returns, ``n`` returns in range, ``m`` paired, and the
    number of distinct landmarks among the pairs (each circle, each fence side).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    nxc, nyc = near.shape[0], near.shape[1]
    out = np.zeros(10)
    seen = np.zeros(ncirc + 4, np.bool_)
    n = 0
    m = 0
    landmarks = 0
    for q in range(0, pts.shape[0], stride):
        rx = c * pts[q, 0] - s * pts[q, 1]
        ry = s * pts[q, 0] + c * pts[q, 1]
        if not rx * rx + ry * ry <= max_r2:
            continue
        n += 1
        wx, wy = rx + px, ry + py
        res, side = -wx, 0
        for k, r in ((1, wx - width), (2, -wy), (3, wy - height)):
            if abs(r) < abs(res):
                res, side = r, k
        ax = -1.0 if side == 0 else (1.0 if side == 1 else 0.0)
        ay = -1.0 if side == 2 else (1.0 if side == 3 else 0.0)
        lm = ncirc + side
        if ncirc > 0:
            i = min(max(int(wx * (1.0 / cell)), 0), nxc - 1)
            j = min(max(int(wy * (1.0 / cell)), 0), nyc - 1)
            best, eb, db, dxb, dyb = -1, 0.0, 0.0, 0.0, 0.0
            for k in range(near.shape[2]):
                ci = near[i, j, k]
                dx, dy = wx - cx[ci], wy - cy[ci]
                d = math.sqrt(dx * dx + dy * dy)
                e = d - cr[ci]
                if best < 0 or abs(e) < abs(eb):
                    best, eb, db, dxb, dyb = ci, e, d, dx, dy
            if abs(eb) < abs(res) and db > 1e-9:
                res, ax, ay, lm = eb, dxb / db, dyb / db, best
        if not abs(res) <= gate:
            continue
        m += 1
        if not seen[lm]:
            seen[lm] = True
            landmarks += 1
        # d(residual)/d(dx, dy, dyaw): the normal, and the normal . perp(point - robot).
        ath = ay * rx - ax * ry
        a = abs(res)
        w = 1.0 if a <= huber else huber / max(a, 1e-12)
        out[0] += w * ax * ax
        out[1] += w * ax * ay
        out[2] += w * ax * ath
        out[3] += w * ay * ay
        out[4] += w * ay * ath
        out[5] += w * ath * ath
        out[6] += w * ax * res
        out[7] += w * ay * res
        out[8] += w * ath * res
        out[9] += res * res
    return out, n, m, landmarks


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


def compose(map_from_odom: Pose2D, odom_pose: Pose2D) -> Pose2D:
    """``odom_pose`` (odom frame) in the field frame through ``map_from_odom``."""
    m = map_from_odom
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    yaw = math.atan2(math.sin(odom_pose.yaw + m.yaw), math.cos(odom_pose.yaw + m.yaw))
    return Pose2D(
        m.x + c * odom_pose.x - s * odom_pose.y, m.y + s * odom_pose.x + c * odom_pose.y, yaw
    )


def anchor(map_pose: Pose2D, odom_pose: Pose2D) -> Pose2D:
    """The ``map -> odom`` transform M with M * ``odom_pose`` = ``map_pose``: where the robot is
    in the field when its odometry says ``odom_pose`` (a start pose, or continuity across an
    odometry restart)."""
    yaw = map_pose.yaw - odom_pose.yaw
    c, s = math.cos(yaw), math.sin(yaw)
    return Pose2D(
        map_pose.x - (c * odom_pose.x - s * odom_pose.y),
        map_pose.y - (s * odom_pose.x + c * odom_pose.y),
        math.atan2(math.sin(yaw), math.cos(yaw)),
    )

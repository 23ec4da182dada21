"""People (and other moving obstacles) from a 2-D LiDAR: cluster, filter the map, track.

Per scan (:meth:`PeopleTracker.update`):

1. valid returns of the cleaned scan (robot frame) are moved into the odom/field frame with the
   robot pose;
2. returns within STATIC_TOL_M of a known plant, stone or the fence (from the field map) are
   dropped, so what is left is moving or unknown;
3. consecutive beams closer than CLUSTER_GAP_M join one cluster (the ends of a 360 deg scan
   wrap); clusters with fewer than MIN_POINTS points or wider than MAX_EXTENT_M (walls) are
   dropped; a cluster's detection is its centroid;
4. every track's constant-velocity Kalman filter (filterpy ``KalmanFilter``, state
   [x, y, vx, vy], H built here) is predicted to the scan stamp;
5. detections are assigned to tracks by the Hungarian method
   (``scipy.optimize.linear_sum_assignment``) on the squared Mahalanobis distance, gated at
   GATE_CHI2 and MAX_ASSOC_M;
6. unassigned detections start tentative tracks (nearest first, at most MAX_TRACKS live),
   confirmed after CONFIRM_HITS hits; a track dies when unseen for MAX_MISSED_S or when its
   position std exceeds MAX_POS_STD_M (leg_tracker's 0.9 m).

Stamps are float seconds; a scan older than the last one is ignored (counted), a clock jump
backwards by more than JUMP_S clears the tracks.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ugv_stack.field import FieldMap
from ugv_stack.messages import Pose2D
from ugv_stack.perception.scan import CleanScan

CLUSTER_GAP_M = 0.25  # neighbouring returns closer than this belong to one object [m]
MIN_POINTS = 3  # a cluster needs this many returns
MAX_EXTENT_M = 1.0  # clusters wider than this are walls or rows, not people [m]
MAX_RANGE_M = 8.0  # returns beyond this range are not clustered [m]
STATIC_TOL_M = 0.18  # returns this close to a mapped obstacle's surface are that obstacle [m]
STATIC_TOL_PER_M = 0.05  # ... plus this much per metre of range: a heading error of a few
# degrees in the odometry pose shifts far returns off their mapped plant [m/m]
MEAS_STD_M = 0.08  # centroid measurement noise (cluster centroid vs body centre) [m]
ACCEL_STD = 1.5  # walking acceleration std: white-acceleration process noise [m/s^2]
INIT_VEL_STD = 1.0  # velocity std of a new track [m/s]
GATE_CHI2 = 9.21  # squared-Mahalanobis gate (chi-square 2 dof, 99 %)
MAX_ASSOC_M = 1.0  # never associate farther than this [m]
CONFIRM_HITS = 3  # hits before a track is confirmed
MAX_MISSED_S = 1.0  # a track unseen for this long dies [s]
MAX_POS_STD_M = 0.9  # a track whose position std exceeds this dies [m]
JUMP_S = 1.0  # a scan this far in the past is a clock jump: reset [s]
MAX_DT_S = 1.0  # predictions integrate at most this far [s]
MAX_TRACKS = 48  # bound on live tracks (clutter without a map); births nearest the robot first


@dataclass(frozen=True)
class Track:
    """A tracked object in the odom/field frame.

    ``position`` (2,) [m], ``velocity`` (2,) [m/s], ``cov`` (4x4) over (x, y, vx, vy),
    ``age`` [s] since birth, ``last_seen`` stamp [s], ``hits`` associated detections,
    ``stamp`` [s] the time the estimate refers to.
    """

    id: int
    position: np.ndarray
    velocity: np.ndarray
    cov: np.ndarray
    confirmed: bool
    age: float
    last_seen: float
    hits: int = 0
    stamp: float = math.nan

    @property
    def position_std(self) -> float:
        """Largest position standard deviation [m]."""
        return _max_std(self.cov)


def _max_std(P: np.ndarray) -> float:
    """Largest position std [m]: sqrt of the top eigenvalue of P[:2, :2] (closed form)."""
    a, b, c = float(P[0, 0]), float(P[0, 1]), float(P[1, 1])
    lam = 0.5 * (a + c) + math.sqrt(max(0.25 * (a - c) ** 2 + b * b, 0.0))
    return math.sqrt(max(lam, 0.0)) if math.isfinite(lam) else math.inf


def _F(dt: float) -> np.ndarray:
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    return F


def _Q(dt: float, accel_std: float) -> np.ndarray:
    """Discrete white-acceleration noise for one axis pair, [x, y, vx, vy] ordering."""
    q = accel_std**2
    a, b, c = dt**4 / 4.0, dt**3 / 2.0, dt**2
    Q = np.zeros((4, 4))
    for p, v in ((0, 2), (1, 3)):
        Q[p, p], Q[p, v], Q[v, p], Q[v, v] = a * q, b * q, b * q, c * q
    return Q


H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # position measurement


class _TrackState:
    def __init__(self, tid: int, z: np.ndarray, stamp: float, meas_std: float) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([[z[0]], [z[1]], [0.0], [0.0]])
        kf.P = np.diag([meas_std**2, meas_std**2, INIT_VEL_STD**2, INIT_VEL_STD**2])
        kf.H = H_POS.copy()
        kf.R = np.eye(2) * meas_std**2
        self.kf = kf
        self.id = tid
        self.born = stamp
        self.t = stamp
        self.last_seen = stamp
        self.hits = 1

    def predict(self, stamp: float, accel_std: float) -> None:
        dt = min(stamp - self.t, MAX_DT_S)
        if dt > 0:
            self.kf.predict(F=_F(dt), Q=_Q(dt, accel_std))
        self.t = stamp


def cluster_points(points: np.ndarray, gap: float = CLUSTER_GAP_M, wrap: bool = True) -> list:
    """Split ordered points (n, 2) into index arrays where neighbours are > ``gap`` [m] apart."""
    n = len(points)
    if n == 0:
        return []
    d = np.hypot(*np.diff(points, axis=0).T) if n > 1 else np.zeros(0)
    cuts = np.flatnonzero(d > gap) + 1
    groups = np.split(np.arange(n), cuts)
    if wrap and len(groups) > 1 and np.hypot(*(points[0] - points[-1])) <= gap:
        groups[0] = np.concatenate([groups[-1], groups[0]])
        groups.pop()
    return groups


class PeopleTracker:
    """Multi-object tracker for people-sized clusters; see the module docstring.

    ``field`` (optional) gives the static obstacles to ignore (plants, stones, fence).
    """

    def __init__(
        self,
        field: FieldMap | None = None,
        *,
        static_tol: float = STATIC_TOL_M,
        cluster_gap: float = CLUSTER_GAP_M,
        min_points: int = MIN_POINTS,
        max_extent: float = MAX_EXTENT_M,
        confirm_hits: int = CONFIRM_HITS,
        max_missed_s: float = MAX_MISSED_S,
        max_pos_std: float = MAX_POS_STD_M,
        meas_std: float = MEAS_STD_M,
        accel_std: float = ACCEL_STD,
    ) -> None:
        for name, v in (
            ("static_tol", static_tol),
            ("cluster_gap", cluster_gap),
            ("max_extent", max_extent),
            ("max_missed_s", max_missed_s),
            ("max_pos_std", max_pos_std),
            ("meas_std", meas_std),
            ("accel_std", accel_std),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PeopleTracker: {name} must be a finite number > 0, got {v!r}")
        if min_points < 1 or confirm_hits < 1:
            raise ValueError("PeopleTracker: min_points and confirm_hits must be >= 1")
        self.field = field
        self.static_tol = static_tol
        self.cluster_gap = cluster_gap
        self.min_points = min_points
        self.max_extent = max_extent
        self.confirm_hits = confirm_hits
        self.max_missed_s = max_missed_s
        self.max_pos_std = max_pos_std
        self.meas_std = meas_std
        self.accel_std = accel_std
        self._tracks: list[_TrackState] = []
        self._ids = itertools.count(1)
        self._t = -math.inf
        self.ignored_scans = 0
        self.resets = 0
        self._tree = None
        if field is not None:
            centers, radii = field.static_circles()
            if len(centers):
                self._tree = cKDTree(centers)
                self._radii = radii
                self._rmax = float(radii.max())

    # -- detection -------------------------------------------------------------------
    def _world_points(self, clean: CleanScan, pose: Pose2D) -> np.ndarray:
        m = clean.valid & ~clean.free
        r, a = clean.ranges[m], clean.angles[m]
        keep = np.isfinite(r) & (r <= MAX_RANGE_M)
        r, a = r[keep], a[keep]
        ang = a + pose.yaw
        return np.column_stack([pose.x + r * np.cos(ang), pose.y + r * np.sin(ang)])

    def _static_mask(
        self, pts: np.ndarray, origin: tuple[float, float] | None = None
    ) -> np.ndarray:
        """True for points on a mapped plant, stone or the fence: within ``static_tol`` plus
        STATIC_TOL_PER_M per metre of range from ``origin`` (the sensor), if given."""
        mask = np.zeros(len(pts), dtype=bool)
        if self.field is None or len(pts) == 0:
            return mask
        tol = np.full(len(pts), self.static_tol)
        if origin is not None:
            tol = tol + STATIC_TOL_PER_M * np.hypot(pts[:, 0] - origin[0], pts[:, 1] - origin[1])
        w, h = self.field.width, self.field.height
        x, y = pts[:, 0], pts[:, 1]
        mask |= (x < tol) | (y < tol) | (x > w - tol) | (y > h - tol)
        if self._tree is not None:
            d, i = self._tree.query(pts, k=1, distance_upper_bound=self._rmax + float(tol.max()))
            hit = np.isfinite(d)
            mask[hit] |= d[hit] <= self._radii[i[hit]] + tol[hit]
        return mask

    def detect(self, clean: CleanScan, pose: Pose2D) -> np.ndarray:
        """Cluster centroids (m, 2) [m] in the odom/field frame (mapped obstacles removed)."""
        pts = self._world_points(clean, pose)
        pts = pts[~self._static_mask(pts, (pose.x, pose.y))]
        out = []
        full = len(clean.angles) and (np.ptp(clean.angles) > 2 * math.pi - 0.2)
        for g in cluster_points(pts, self.cluster_gap, wrap=bool(full)):
            if len(g) < self.min_points:
                continue
            c = pts[g]
            if np.hypot(*(c.max(axis=0) - c.min(axis=0))) > self.max_extent:
                continue
            out.append(c.mean(axis=0))
        return np.array(out).reshape(-1, 2)

    # -- tracking --------------------------------------------------------------------
    def update(self, clean: CleanScan, pose: Pose2D, stamp: float) -> list[Track]:
        """Fuse one cleaned scan taken at ``stamp`` [s] from ``pose``; returns confirmed tracks."""
        if not (math.isfinite(stamp) and all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw))):
            self.ignored_scans += 1
            return self.tracks()
        if stamp < self._t - JUMP_S:
            self.reset()
        elif stamp < self._t:
            self.ignored_scans += 1
            return self.tracks()
        self._t = stamp
        for tr in self._tracks:
            tr.predict(stamp, self.accel_std)
        self._drop_dead(stamp)
        dets = self.detect(clean, pose)
        assigned = self._associate(dets)
        used = set()
        for ti, di in assigned:
            tr = self._tracks[ti]
            tr.kf.update(dets[di].reshape(2, 1))
            tr.last_seen = stamp
            tr.hits += 1
            used.add(di)
        free = [di for di in range(len(dets)) if di not in used]
        free.sort(key=lambda di: math.hypot(dets[di][0] - pose.x, dets[di][1] - pose.y))
        for di in free[: max(MAX_TRACKS - len(self._tracks), 0)]:
            self._tracks.append(_TrackState(next(self._ids), dets[di], stamp, self.meas_std))
        self._drop_dead(stamp)
        return self.tracks()

    def _associate(self, dets: np.ndarray) -> list[tuple[int, int]]:
        if not self._tracks or len(dets) == 0:
            return []
        big = 1e6
        x = np.array([tr.kf.x[:2, 0] for tr in self._tracks])  # (T, 2)
        S = np.array([tr.kf.P[:2, :2] + tr.kf.R for tr in self._tracks])  # (T, 2, 2)
        a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        det = a * c - b * b
        diff = dets[None, :, :] - x[:, None, :]  # (T, D, 2)
        dx, dy = diff[..., 0], diff[..., 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            num = c[:, None] * dx * dx - 2 * b[:, None] * dx * dy + a[:, None] * dy * dy
            d2 = num / det[:, None]
        ok = np.isfinite(d2) & (d2 <= GATE_CHI2) & (dx * dx + dy * dy <= MAX_ASSOC_M**2)
        cost = np.where(ok, d2, big)
        rows, cols = linear_sum_assignment(cost)
        return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < big]

    def _drop_dead(self, stamp: float) -> None:
        self._tracks = [
            tr
            for tr in self._tracks
            if stamp - tr.last_seen <= self.max_missed_s and _max_std(tr.kf.P) <= self.max_pos_std
        ]

    def predict(self, stamp: float) -> list[Track]:
        """Confirmed tracks extrapolated to ``stamp`` [s]; the filters are not changed."""
        return self.tracks(stamp=stamp)

    def tracks(self, *, confirmed_only: bool = True, stamp: float | None = None) -> list[Track]:
        """Snapshots of the live tracks (extrapolated to ``stamp`` [s] if given)."""
        live = [
            tr
            for tr in self._tracks
            if not (confirmed_only and tr.hits < self.confirm_hits)
            and not (
                stamp is not None
                and math.isfinite(stamp)
                and stamp - tr.last_seen > self.max_missed_s
            )
        ]
        if not live:
            return []
        x = np.array([tr.kf.x[:, 0] for tr in live])  # (T, 4)
        P = np.array([tr.kf.P for tr in live])  # (T, 4, 4)
        t = np.array([tr.t for tr in live])
        if stamp is not None and math.isfinite(stamp):
            # Batched constant-velocity prediction: x' = F x, P' = F P F' + Q per track.
            dt = np.clip(stamp - t, 0.0, MAX_DT_S)
            x = x.copy()
            x[:, :2] += dt[:, None] * x[:, 2:]
            F = np.broadcast_to(np.eye(4), (len(live), 4, 4)).copy()
            F[:, 0, 2] = F[:, 1, 3] = dt
            q = self.accel_std**2
            Q = np.zeros_like(P)
            for p, v in ((0, 2), (1, 3)):
                Q[:, p, p] = dt**4 / 4 * q
                Q[:, p, v] = Q[:, v, p] = dt**3 / 2 * q
                Q[:, v, v] = dt**2 * q
            P = F @ P @ F.transpose(0, 2, 1) + Q
            t = np.where(stamp > t, stamp, t)
        return [
            Track(
                tr.id,
                x[i, :2].copy(),
                x[i, 2:].copy(),
                P[i].copy(),
                tr.hits >= self.confirm_hits,
                float(t[i] - tr.born),
                tr.last_seen,
                tr.hits,
                float(t[i]),
            )
            for i, tr in enumerate(live)
        ]

    def reset(self) -> None:
        """Forget every track (e.g. after a clock jump)."""
        self._tracks.clear()
        self._t = -math.inf
        self.resets += 1

"""People (and other moving obstacles) from a 2-D LiDAR: cluster, filter the map, track.

Per scan (:meth:`PeopleTracker.update`):

1. valid returns of the cleaned scan (robot frame) are moved into the odom/field frame with the
   robot pose;
2. returns within STATIC_TOL_M of a known plant, stone or the fence (from the field map) are
   dropped, so what is left is moving or unknown;
3. consecutive beams closer than CLUSTER_GAP_M join one cluster (the ends of a 360 deg scan
   wrap); clusters with fewer than MIN_POINTS points or wider than MAX_EXTENT_M (walls) are
   dropped; a cluster's detection is the centre of a body of ``body_radius`` (the person
   radius, 0.25 m) behind its nearest return, not its centroid, which a LiDAR puts about
   0.2 m in front of a person's centre (:func:`cluster_bodies`);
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

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ugv_stack.field import PERSON_RADIUS_M, FieldMap
from ugv_stack.jit import kernel
from ugv_stack.messages import Pose2D
from ugv_stack.perception.ekf import small_inv
from ugv_stack.perception.scan import CleanScan, per_angle_table
from ugv_stack.perception.scan import warm_up as scan_warm_up

CLUSTER_GAP_M = 0.25  # neighbouring returns closer than this belong to one object [m]
MIN_POINTS = 3  # a cluster needs this many returns
MAX_EXTENT_M = 1.0  # clusters wider than this are walls or rows, not people [m]
MAX_RANGE_M = 8.0  # returns beyond this range are not clustered [m]
STATIC_TOL_M = 0.18  # returns this close to a mapped obstacle's surface are that obstacle [m]
STATIC_TOL_PER_M = 0.05  # ... plus this much per metre of range: a heading error of a few
# degrees in the odometry pose shifts far returns off their mapped plant [m/m]
MEAS_STD_M = 0.08  # detection noise (estimated vs true body centre) [m]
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


@functools.lru_cache(maxsize=64)
def _FQ(dt: float, accel_std: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) for a step ``dt`` [s], shared and read-only (filterpy keeps no reference)."""
    F, Q = _F(dt), _Q(dt, accel_std)
    F.flags.writeable = Q.flags.writeable = False
    return F, Q


H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # position measurement


class _TrackState:
    def __init__(self, tid: int, z: np.ndarray, stamp: float, meas_std: float) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([[z[0]], [z[1]], [0.0], [0.0]])
        kf.P = np.diag([meas_std**2, meas_std**2, INIT_VEL_STD**2, INIT_VEL_STD**2])
        kf.H = H_POS.copy()
        kf.R = np.eye(2) * meas_std**2
        kf.inv = small_inv  # closed-form 2x2 innovation inverse (filterpy's hook)
        self.kf = kf
        self.id = tid
        self.born = stamp
        self.t = stamp
        self.last_seen = stamp
        self.hits = 1

    def predict(self, stamp: float, accel_std: float) -> None:
        dt = min(stamp - self.t, MAX_DT_S)
        if dt > 0:
            F, Q = _FQ(dt, accel_std)
            self.kf.predict(F=F, Q=Q)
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


def cluster_stats(
    points: np.ndarray, gap: float = CLUSTER_GAP_M, wrap: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clusters of :func:`cluster_points`, in the same order, in one compiled pass:
    (point count (m,), centroid (m, 2), bounding-box diagonal (m,)) per cluster."""
    return cluster_bodies(points, (0.0, 0.0), 0.0, gap, wrap)


def cluster_bodies(
    points: np.ndarray,
    origin: tuple[float, float],
    body_radius: float,
    gap: float = CLUSTER_GAP_M,
    wrap: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`cluster_stats`, with each cluster's centroid replaced by the centre of a
    round body of ``body_radius`` [m] whose near surface is the cluster's nearest return, as
    seen from the sensor at ``origin`` (same frame as ``points``).

    A LiDAR sees only the near face of a body, and its beams, even in bearing, crowd onto the
    part facing it: the returns' centroid of a 0.25 m cylinder lies 0.20-0.24 m in front of
    its centre at 0.4-4 m (0.8-0.95 of the radius). The centre is put ``body_radius`` behind
    the nearest return along the sensor's line of sight to the centroid, so the nearest surface
    of the supervisor's body model (a disk of that radius round the track) is where the
    LiDAR saw it. With ``body_radius`` 0 this is the centroid.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    return _cluster_kernel(
        pts, float(origin[0]), float(origin[1]), float(body_radius), float(gap), bool(wrap)
    )


@kernel
def _cluster_kernel(pts, ox, oy, body_radius, gap, wrap):
    """:func:`cluster_bodies` in two loops: split the ordered points where neighbours are more
    than ``gap`` apart (with ``wrap``, a last cluster that reaches the first point continues
    into it and comes first, as in :func:`cluster_points`), then per cluster its count,
    bounding-box diagonal and centroid, moved ``body_radius`` behind its nearest return."""
    n = pts.shape[0]
    start = np.zeros(n, np.bool_)  # a cluster starts at this (original) index
    ncut = 0
    for q in range(1, n):
        if math.hypot(pts[q, 0] - pts[q - 1, 0], pts[q, 1] - pts[q - 1, 1]) > gap:
            start[q] = True
            ncut += 1
    shift = 0
    if n:
        start[0] = True
        if (
            wrap
            and ncut
            and math.hypot(pts[0, 0] - pts[n - 1, 0], pts[0, 1] - pts[n - 1, 1]) <= gap
        ):
            for q in range(n - 1, 0, -1):  # the last cluster's first point leads
                if start[q]:
                    shift = q
                    break
            start[0] = False
    m = ncut + 1 - (shift > 0) if n else 0
    counts = np.zeros(m, np.int64)
    centres = np.zeros((m, 2))
    extent = np.zeros(m)
    first = np.zeros(m, np.int64)  # position in the rotated order
    g = -1
    x0 = x1 = y0 = y1 = sx = sy = 0.0
    for t in range(n + 1):
        q = (t + shift) % n if t < n else 0
        if t == n or start[q]:
            if g >= 0:  # close cluster g
                centres[g, 0], centres[g, 1] = sx / counts[g], sy / counts[g]
                extent[g] = math.hypot(x1 - x0, y1 - y0)
            if t == n:
                break
            g += 1
            first[g] = t
            x0 = x1 = sx = pts[q, 0]
            y0 = y1 = sy = pts[q, 1]
            counts[g] = 1
            continue
        x, y = pts[q, 0], pts[q, 1]
        counts[g] += 1
        sx += x
        sy += y
        x0, x1 = min(x0, x), max(x1, x)
        y0, y1 = min(y0, y), max(y1, y)
    if body_radius > 0.0:
        for g in range(m):
            ux, uy = centres[g, 0] - ox, centres[g, 1] - oy
            norm = max(math.hypot(ux, uy), 1e-9)
            ux, uy = ux / norm, uy / norm
            front = math.inf
            for t in range(first[g], first[g] + counts[g]):
                q = (t + shift) % n
                front = min(front, (pts[q, 0] - ox) * ux + (pts[q, 1] - oy) * uy)
            front += body_radius
            centres[g, 0], centres[g, 1] = ox + front * ux, oy + front * uy
    return counts, centres, extent


def _full_circle(angles: np.ndarray) -> bool:
    return bool(len(angles) and (np.ptp(angles) > 2 * math.pi - 0.2))


def _spans_full_circle(angles: np.ndarray) -> bool:
    """Whether the beams cover (nearly) 360 deg, so that clusters wrap (remembered per scan
    geometry)."""
    return per_angle_table(angles, "full_circle", _full_circle)


class _NearestCentre:
    """Nearest mapped centre within a bound, as ``cKDTree.query(pts, k=1,
    distance_upper_bound=bound)`` gives it (``(inf, n)`` where none is within the bound), but
    vectorised over a bucket grid: each CELL_M cell lists the centres within ``self.bound`` of
    the cell (``max_bound`` rounded up to BOUND_STEP_M), so for any query bound up to it the
    nearest centre within that bound is among them. The table is built up front (no first-use
    spike inside the control loop); past ``self.bound`` the caller asks the k-d tree."""

    CELL_M = 0.25
    BOUND_STEP_M = 0.1

    def __init__(self, centers: np.ndarray, max_bound: float) -> None:
        self.centers = np.asarray(centers, dtype=np.float64)
        self._n = len(self.centers)
        # Padding slots point at a sentinel centre at infinity.
        self._cz = np.append(self.centers[:, 0] + 1j * self.centers[:, 1], complex(np.inf, 0))
        self.bound = max(int(math.ceil(max_bound / self.BOUND_STEP_M)), 1) * self.BOUND_STEP_M
        self.table = self._build(self.bound)

    def _build(self, b: float) -> tuple:
        h = self.CELL_M
        lo = self.centers.min(axis=0) - b
        hi = self.centers.max(axis=0) + b
        nx, ny = (np.floor((hi - lo) / h).astype(int) + 1).tolist()
        x0 = lo[0] + h * np.arange(nx)
        y0 = lo[1] + h * np.arange(ny)
        # Distance from each centre to each cell rectangle, per axis.
        cx, cy = self.centers[:, 0], self.centers[:, 1]
        ddx = np.maximum(np.maximum(x0[None, :] - cx[:, None], cx[:, None] - (x0 + h)[None, :]), 0)
        ddy = np.maximum(np.maximum(y0[None, :] - cy[:, None], cy[:, None] - (y0 + h)[None, :]), 0)
        near = ddx[:, :, None] ** 2 + ddy[:, None, :] ** 2 <= b * b  # (n, nx, ny)
        ix, iy, c = np.nonzero(near.transpose(1, 2, 0))  # by cell, then by centre index
        cell = ix * ny + iy
        cnt = np.bincount(cell, minlength=nx * ny)
        k = max(int(cnt.max()) if len(cnt) else 1, 1)
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        slot = np.arange(len(cell)) - first[cell]
        table = np.full((nx, ny, k), self._n, dtype=np.intp)
        table[ix, iy, slot] = c
        return (lo, nx, ny, table)

    def covers(self, bound: float) -> bool:
        return math.isfinite(bound) and bound <= self.bound

    def hits(self, pts: np.ndarray, bound: float, radii: np.ndarray, tol: np.ndarray):
        """``d <= radii[i] + tol`` for the nearest centre ``i`` within ``bound`` of each point
        (False where there is none), ``(d, i)`` as :meth:`query` gives them."""
        d, i = self.query(pts, bound)
        return (d <= bound) & (d <= radii[np.minimum(i, len(radii) - 1)] + tol)

    def query(self, pts: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.covers(bound):
            raise ValueError(f"_NearestCentre.query: bound {bound} beyond the table's {self.bound}")
        lo, nx, ny, table = self.table
        d = np.full(len(pts), np.inf)
        idx = np.full(len(pts), self._n, dtype=np.intp)
        with np.errstate(invalid="ignore"):
            f = np.floor((pts - lo) * (1.0 / self.CELL_M))
            inb = (f[:, 0] >= 0) & (f[:, 0] < nx) & (f[:, 1] >= 0) & (f[:, 1] < ny)
        sel = np.flatnonzero(inb)
        if len(sel) == 0:
            return d, idx
        fi = f[sel].astype(np.intp)
        cand = table[fi[:, 0], fi[:, 1]]  # (m, k)
        p = pts[sel]
        dist = np.abs(self._cz[cand] - (p[:, 0] + 1j * p[:, 1])[:, None])  # hypot, (m, k)
        j = np.argmin(dist, axis=1)
        rows = np.arange(len(sel))
        dist = dist[rows, j]
        ok = dist <= bound
        d[sel[ok]] = dist[ok]
        idx[sel[ok]] = cand[rows, j][ok]
        return d, idx


@kernel
def _mask_kernel(pts, has_origin, ox, oy, static_tol, tol_per_m, width, height, lo_x, lo_y,
                 cell, table, cx, cy, radii, max_tol):  # fmt: skip
    """The static mask of :meth:`PeopleTracker._static_mask` in one loop over the points.

    Per point (field frame [m]): its tolerance ``static_tol + tol_per_m * |p - origin|``; on
    the fence when within it of a side; else on a plant or stone when its nearest centre among
    the bucket cell's candidates (``table`` (nx, ny, k) indices into ``cx``, ``cy``, ``radii``;
    ``len(cx)`` pads, from cells of size ``cell`` starting at ``lo``) is within
    ``radii[i] + tol``. The table lists every centre within ``rmax + max_tol`` of a cell, so
    that is the k-d tree's answer for any tolerance up to ``max_tol``; a point with a larger one
    is returned in ``ask`` (mask False) for the caller to decide.
    """
    n = pts.shape[0]
    nc = cx.shape[0]
    nx, ny, kk = table.shape
    inv = 1.0 / cell
    mask = np.zeros(n, np.bool_)
    ask = np.zeros(n, np.bool_)
    for q in range(n):
        x, y = pts[q, 0], pts[q, 1]
        tol = static_tol
        if has_origin:
            tol = static_tol + tol_per_m * math.hypot(x - ox, y - oy)
        if x < tol or y < tol or x > width - tol or y > height - tol:
            mask[q] = True
            continue
        if not tol <= max_tol:
            ask[q] = not math.isnan(tol)
            continue
        fi = np.floor((x - lo_x) * inv)
        fj = np.floor((y - lo_y) * inv)
        if not (fi >= 0.0 and fi < nx and fj >= 0.0 and fj < ny):
            continue  # no centre within the table's bound (or NaN)
        i, j = int(fi), int(fj)
        best, bi = math.inf, -1  # nearest by squared distance, then its distance exactly
        for k in range(kk):
            c = table[i, j, k]
            if c >= nc:
                break  # padding: a cell's centres come first
            dx, dy = x - cx[c], y - cy[c]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, bi = d2, c
        if bi >= 0 and math.hypot(x - cx[bi], y - cy[bi]) <= radii[bi] + tol:
            mask[q] = True
    return mask, ask


@kernel
def _world_kernel(points, ranges, valid, free, px, py, c, s, max_range):
    """The returns ``points`` (robot frame; one per beam that is valid and not free, in beam
    order) whose beam range is finite and at most ``max_range``, rotated by (``c``, ``s``) and
    moved by (``px``, ``py``) into the pose's frame."""
    out = np.empty((points.shape[0], 2))
    k = 0
    m = 0
    for b in range(ranges.shape[0]):
        if not valid[b] or free[b]:
            continue
        r = ranges[b]
        if math.isfinite(r) and r <= max_range:
            x, y = points[k, 0], points[k, 1]
            out[m, 0] = px + c * x - s * y
            out[m, 1] = py + s * x + c * y
            m += 1
        k += 1
    return out[:m]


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
        body_radius: float = PERSON_RADIUS_M,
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
        if not (math.isfinite(body_radius) and 0.0 <= body_radius <= max_extent):
            raise ValueError(
                f"PeopleTracker: body_radius must be in [0, max_extent], got {body_radius!r}"
            )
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
        self.body_radius = body_radius
        self._tracks: list[_TrackState] = []
        self._ids = itertools.count(1)
        self._t = -math.inf
        self.ignored_scans = 0
        self.resets = 0
        self._tree = None
        self._grid: _NearestCentre | None = None
        if field is not None:
            centers, radii = field.static_circles()
            if len(centers):
                self._tree = cKDTree(centers)
                self._radii = radii
                self._rmax = float(radii.max())
                # Bounds the mask can ask for: radius + tolerance at up to MAX_RANGE_M.
                base = self._rmax + static_tol
                self._grid = _NearestCentre(centers, base + STATIC_TOL_PER_M * MAX_RANGE_M + 1e-6)
                self._cx = np.ascontiguousarray(self._grid.centers[:, 0])
                self._cy = np.ascontiguousarray(self._grid.centers[:, 1])
                self._radii64 = np.ascontiguousarray(radii, dtype=np.float64)

        # Compile (or load) the kernels now, not on the control loop's first scan.
        self.detect(scan_warm_up(), Pose2D(1.0, 1.0, 0.0))
        cluster_stats(np.zeros((0, 2)))

    # -- detection -------------------------------------------------------------------
    def _world_points(
        self, clean: CleanScan, pose: Pose2D
    ) -> tuple[np.ndarray, tuple[float, float]]:
        """The scan's returns within MAX_RANGE_M and the sensor's position, in the pose's frame."""
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        ox, oy = clean.origin
        pts = _world_kernel(
            clean.points(), clean.ranges, clean.valid, clean.free, pose.x, pose.y, c, s, MAX_RANGE_M
        )
        return pts, (pose.x + c * ox - s * oy, pose.y + s * ox + c * oy)

    def _static_mask(
        self, pts: np.ndarray, origin: tuple[float, float] | None = None
    ) -> np.ndarray:
        """True for points on a mapped plant, stone or the fence: within ``static_tol`` plus
        STATIC_TOL_PER_M per metre of range from ``origin`` (the sensor), if given.

        For a plant or stone the rule is the k-d tree's: the point's nearest mapped centre
        ``i`` (within ``rmax + tol``) has ``d <= radii[i] + tol``. With a map it runs in one
        compiled loop (:func:`_mask_kernel`) over the bucket grid's widest table; points whose
        tolerance that table does not cover (none within MAX_RANGE_M) take the k-d tree."""
        if self.field is None or len(pts) == 0:
            return np.zeros(len(pts), dtype=bool)
        w, h = float(self.field.width), float(self.field.height)
        if self._grid is not None:
            lo, nx, ny, table = self._grid.table
            mask, ask = _mask_kernel(
                np.ascontiguousarray(pts, dtype=np.float64),
                origin is not None,
                *(origin if origin is not None else (0.0, 0.0)),
                self.static_tol,
                STATIC_TOL_PER_M,
                w,
                h,
                float(lo[0]),
                float(lo[1]),
                self._grid.CELL_M,
                table,
                self._cx,
                self._cy,
                self._radii64,
                self._grid.bound - self._rmax,
            )
            idx = np.flatnonzero(ask)
            if len(idx):
                tol = self.static_tol + STATIC_TOL_PER_M * np.hypot(
                    pts[idx, 0] - origin[0], pts[idx, 1] - origin[1]
                )
                mask[idx] = self._exact_hits(pts[idx], tol)
            return mask
        tol = np.full(len(pts), self.static_tol)
        if origin is not None:
            tol = tol + STATIC_TOL_PER_M * np.hypot(pts[:, 0] - origin[0], pts[:, 1] - origin[1])
        x, y = pts[:, 0], pts[:, 1]
        mask = (x < tol) | (y < tol) | (x > w - tol) | (y > h - tol)
        if self._tree is not None:
            idx = np.flatnonzero(~mask)
            if len(idx):
                mask[idx] |= self._exact_hits(pts[idx], tol[idx])
        return mask

    def _exact_hits(self, pts: np.ndarray, tol: np.ndarray) -> np.ndarray:
        """Nearest mapped centre within ``radius + tol`` of each point (the static-mask rule),
        by the k-d tree."""
        bound = self._rmax + float(tol.max())
        d, i = self._tree.query(pts, k=1, distance_upper_bound=bound)
        hit = np.isfinite(d)
        out = np.zeros(len(pts), dtype=bool)
        out[hit] = d[hit] <= self._radii[i[hit]] + tol[hit]
        return out

    def detect(self, clean: CleanScan, pose: Pose2D) -> np.ndarray:
        """Body centres (m, 2) [m] of the scan's clusters in the odom/field frame, mapped
        obstacles removed (see :func:`cluster_bodies`; centroids when ``body_radius`` is 0)."""
        pts, sensor = self._world_points(clean, pose)
        pts = pts[~self._static_mask(pts, (pose.x, pose.y))]
        full = _spans_full_circle(clean.angles)
        counts, centres, extent = cluster_bodies(
            pts, sensor, self.body_radius, self.cluster_gap, wrap=bool(full)
        )
        keep = (counts >= self.min_points) & ~(extent > self.max_extent)
        return centres[keep].reshape(-1, 2)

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
            tr.kf.update(dets[di].reshape(2, 1), R=tr.kf.R, H=H_POS)  # no generic reshape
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
        x = np.concatenate([tr.kf.x for tr in self._tracks], axis=1)[:2].T  # (T, 2)
        P = np.array([tr.kf.P for tr in self._tracks])  # (T, 4, 4)
        S = P[:, :2, :2] + np.array([tr.kf.R for tr in self._tracks])  # (T, 2, 2)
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
        x = np.concatenate([tr.kf.x for tr in live], axis=1).T  # (T, 4), a new array
        P = np.array([tr.kf.P for tr in live])  # (T, 4, 4)
        t = [tr.t for tr in live]
        if stamp is not None and math.isfinite(stamp):
            # Batched constant-velocity prediction: x' = F x, P' = F P F' + Q per track.
            dts = [min(max(stamp - ti, 0.0), MAX_DT_S) for ti in t]
            if all(d == dts[0] for d in dts):  # the usual case: one step for all tracks
                F, Q = _FQ(dts[0], self.accel_std)
                x[:, :2] += dts[0] * x[:, 2:]
                P = F @ P @ F.T + Q
            else:
                dt = np.array(dts)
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
            t = [stamp if stamp > ti else ti for ti in t]
        # x and P are new arrays: the snapshots hold views of them, never of a filter's state.
        return [
            Track(
                tr.id,
                x[i, :2],
                x[i, 2:],
                P[i],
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

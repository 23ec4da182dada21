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

import bisect
import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ugv_stack.field import PERSON_RADIUS_M, FieldMap
from ugv_stack.messages import Pose2D
from ugv_stack.perception.ekf import small_inv
from ugv_stack.perception.scan import CleanScan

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


def _cluster_starts(
    points: np.ndarray, gap: float, wrap: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``points`` rotated so that a cluster wrapping past the scan's end comes first, each
    cluster's first index in them, and each cluster's point count (the order of
    :func:`cluster_points`)."""
    n = len(points)
    dx = points[1:, 0] - points[:-1, 0]
    dy = points[1:, 1] - points[:-1, 1]
    cuts = np.flatnonzero(np.hypot(dx, dy) > gap) + 1
    if wrap and len(cuts) and np.hypot(*(points[0] - points[-1])) <= gap:
        # The last group continues into the first: rotate it to the front (same order as
        # cluster_points: last group's points, then the first group's).
        shift = int(cuts[-1])
        points = np.concatenate([points[shift:], points[:shift]])
        cuts = cuts[:-1] + (n - shift)
    starts = np.concatenate([[0], cuts])
    return points, starts, np.diff(np.append(starts, n))


def cluster_stats(
    points: np.ndarray, gap: float = CLUSTER_GAP_M, wrap: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clusters of :func:`cluster_points`, in the same order, without a Python loop:
    (point count (m,), centroid (m, 2), bounding-box diagonal (m,)) per cluster."""
    if len(points) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0)
    points, starts, counts = _cluster_starts(points, gap, wrap)
    return (counts, *_centroids_extents(points, starts, counts))


def _centroids_extents(
    points: np.ndarray, starts: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (m, 2) and bounding-box diagonal (m,) of the clusters of :func:`_cluster_starts`."""
    ext = np.maximum.reduceat(points, starts, axis=0) - np.minimum.reduceat(points, starts, axis=0)
    return np.add.reduceat(points, starts, axis=0) / counts[:, None], np.hypot(ext[:, 0], ext[:, 1])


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
    if body_radius <= 0.0 or len(points) == 0:
        return cluster_stats(points, gap, wrap)
    pts, starts, counts = _cluster_starts(points, gap, wrap)
    centroids, ext = _centroids_extents(pts, starts, counts)
    ox, oy = float(origin[0]), float(origin[1])
    ux, uy = centroids[:, 0] - ox, centroids[:, 1] - oy
    norm = np.hypot(ux, uy)
    norm[norm < 1e-9] = 1e-9
    ux, uy = ux / norm, uy / norm
    owner = np.repeat(np.arange(len(counts)), counts)
    depth = (pts[:, 0] - ox) * ux[owner] + (pts[:, 1] - oy) * uy[owner]
    front = np.minimum.reduceat(depth, starts) + body_radius
    centres = np.column_stack([ox + front * ux, oy + front * uy])
    return counts, centres, ext


_full_circle_cache: dict[int, tuple[np.ndarray, bool]] = {}


def _spans_full_circle(angles: np.ndarray) -> bool:
    """Whether the beams cover (nearly) 360 deg, so that clusters wrap; remembered for the
    shared read-only angle tables of :func:`~ugv_stack.perception.scan.beam_angles`."""
    hit = _full_circle_cache.get(id(angles))
    if hit is not None and hit[0] is angles:
        return hit[1]
    full = bool(len(angles) and (np.ptp(angles) > 2 * math.pi - 0.2))
    if not angles.flags.writeable:
        if len(_full_circle_cache) >= 8:
            _full_circle_cache.clear()
        _full_circle_cache[id(angles)] = (angles, full)
    return full


class _NearestCentre:
    """Nearest mapped centre within a bound, as ``cKDTree.query(pts, k=1,
    distance_upper_bound=bound)`` gives it (``(inf, n)`` where none is within the bound), but
    vectorised over a bucket grid: each CELL_M cell lists the centres within a bound ``b`` of
    the cell, so for any query bound <= ``b`` the nearest centre within it is among them.

    Tables for bounds from ``min_bound`` to ``max_bound`` in BOUND_STEP_M steps are built up
    front (no first-use spike inside the control loop); a query picks the smallest table that
    covers its bound (None past ``max_bound``: the caller then asks the k-d tree)."""

    CELL_M = 0.25
    BOUND_STEP_M = 0.1

    def __init__(self, centers: np.ndarray, min_bound: float, max_bound: float) -> None:
        self.centers = np.asarray(centers, dtype=np.float64)
        self._n = len(self.centers)
        # Padding slots point at a sentinel centre at infinity.
        self._cz = np.append(self.centers[:, 0] + 1j * self.centers[:, 1], complex(np.inf, 0))
        step = self.BOUND_STEP_M
        k0 = max(int(math.floor(min_bound / step)), 1)
        k1 = max(int(math.ceil(max_bound / step)), k0)
        self._bounds = [k * step for k in range(k0, k1 + 1)]
        self._tables = [self._build(b) for b in self._bounds]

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

    def _table(self, bound: float) -> tuple | None:
        i = bisect.bisect_left(self._bounds, bound)
        return self._tables[i] if i < len(self._tables) else None

    def covers(self, bound: float) -> bool:
        return math.isfinite(bound) and self._table(bound) is not None

    def hits(self, pts: np.ndarray, bound: float, radii: np.ndarray, tol: np.ndarray):
        """``d <= radii[i] + tol`` for the nearest centre ``i`` within ``bound`` of each point
        (False where there is none), ``(d, i)`` as :meth:`query` gives them."""
        d, i = self.query(pts, bound)
        return (d <= bound) & (d <= radii[np.minimum(i, len(radii) - 1)] + tol)

    def query(self, pts: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        lo, nx, ny, table = self._table(bound)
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


class _StaticRaster:
    """The field's plants and stones on a CELL_M raster, for deciding most returns of the static
    mask with three lookups and no search.

    Per cell, at its centre q: ``V`` the surface distance [m] of the nearest centre, ``E`` a lower
    bound on every circle's surface distance, and ``S`` whether the nearest centre is the same
    at every point of the cell (the second nearest is more than 2 ``slack`` farther; ``slack``,
    half the cell diagonal, bounds |p - q|). For a point p in the cell and tolerance ``tol``:
    ``S and V + slack <= tol`` means the nearest centre's rule holds at p, and ``E - slack > tol``
    that it cannot; only points in neither case need the exact query, so the mask is unchanged.
    Built once per field content (cached)."""

    CELL_M = 0.025
    K = 5  # nearest centres per cell for E; the rest are bounded by the K-th distance - rmax
    _cache: dict = {}

    def __init__(self, centers: np.ndarray, radii: np.ndarray, width: float, height: float):
        h = self.CELL_M
        self.nx, self.ny = max(int(math.ceil(width / h)), 1), max(int(math.ceil(height / h)), 1)
        self.slack = h * math.sqrt(0.5)
        xs = (np.arange(self.nx) + 0.5) * h
        ys = (np.arange(self.ny) + 0.5) * h
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        k = min(self.K, len(centers))
        d, i = cKDTree(centers).query(np.column_stack([gx.ravel(), gy.ravel()]), k=k)
        d, i = d.reshape(-1, k), i.reshape(-1, k)
        surf = d - radii[i]
        self.V = surf[:, 0].reshape(self.nx, self.ny).astype(np.float32)
        e = surf.min(axis=1)
        if len(centers) > k:  # circles beyond the K nearest are at least d_K - rmax away
            e = np.minimum(e, d[:, -1] - float(radii.max()))
        self.E = e.reshape(self.nx, self.ny).astype(np.float32)
        stable = d[:, 1] - d[:, 0] > 2 * self.slack if k >= 2 else np.ones(len(d), bool)
        self.S = stable.reshape(self.nx, self.ny)

    @classmethod
    def for_field(cls, centers: np.ndarray, radii: np.ndarray, width: float, height: float):
        key = (float(width), float(height), centers.tobytes(), radii.tobytes())
        r = cls._cache.get(key)
        if r is None:
            if len(cls._cache) >= 8:
                cls._cache.pop(next(iter(cls._cache)))
            r = cls._cache[key] = cls(centers, radii, width, height)
        return r

    def classify(self, pts: np.ndarray, tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(surely on a mapped circle, undecided) for each point (n, 2) [m] of the field."""
        inv = 1.0 / self.CELL_M
        with np.errstate(invalid="ignore"):
            fi, fj = pts[:, 0] * inv, pts[:, 1] * inv
            inside = (fi >= 0) & (fi < self.nx) & (fj >= 0) & (fj < self.ny)
        i = np.where(inside, fi, 0).astype(np.intp)
        j = np.where(inside, fj, 0).astype(np.intp)
        V, E, S = self.V[i, j], self.E[i, j], self.S[i, j]
        sure = inside & S & (V + self.slack <= tol)
        never = inside & (E - self.slack > tol)
        return sure, ~(sure | never)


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
        self._raster: _StaticRaster | None = None
        if field is not None:
            centers, radii = field.static_circles()
            if len(centers):
                self._tree = cKDTree(centers)
                self._radii = radii
                self._rmax = float(radii.max())
                # Bounds the mask can ask for: radius + tolerance at up to MAX_RANGE_M.
                base = self._rmax + static_tol
                self._grid = _NearestCentre(
                    centers, base, base + STATIC_TOL_PER_M * MAX_RANGE_M + 1e-6
                )
                self._raster = _StaticRaster.for_field(
                    np.asarray(centers, dtype=np.float64),
                    np.asarray(radii, dtype=np.float64),
                    field.width,
                    field.height,
                )

    # -- detection -------------------------------------------------------------------
    def _world_points(
        self, clean: CleanScan, pose: Pose2D
    ) -> tuple[np.ndarray, tuple[float, float]]:
        """The scan's returns within MAX_RANGE_M and the sensor's position, in the pose's frame."""
        r = clean.ranges[clean.valid & ~clean.free]  # the beams of clean.points(), in order
        p = clean.points()[np.isfinite(r) & (r <= MAX_RANGE_M)]  # robot frame
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        ox, oy = clean.origin
        pts = np.column_stack(
            [pose.x + c * p[:, 0] - s * p[:, 1], pose.y + s * p[:, 0] + c * p[:, 1]]
        )
        return pts, (pose.x + c * ox - s * oy, pose.y + s * ox + c * oy)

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
            ask = ~mask
            if self._raster is not None:
                sure, undecided = self._raster.classify(pts, tol)
                mask |= sure
                ask &= undecided
            idx = np.flatnonzero(ask)
            if len(idx):
                mask[idx] |= self._exact_hits(pts[idx], tol[idx])
        return mask

    def _exact_hits(self, pts: np.ndarray, tol: np.ndarray) -> np.ndarray:
        """Nearest mapped centre within ``radius + tol`` of each point (the static-mask rule)."""
        bound = self._rmax + float(tol.max())
        if self._grid is not None and self._grid.covers(bound):
            return self._grid.hits(pts, bound, self._radii, tol)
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

"""Footprint geometry, unicycle arc simulation and the protective-field stopping distance.

Frames: poses are (x [m], y [m], yaw [rad]) in whatever planar frame the caller uses (robot
frame for scan checks, field frame for plant checks); yaw counter-clockwise from +x (REP-103).
All functions are pure; the arc, distance and gap loops are compiled kernels (numba).

Unicycle motion under a constant twist (v [m/s], w [rad/s]) from (x0, y0, th0), exact::

    th(t) = th0 + w t
    x(t)  = x0 + v/w (sin th(t) - sin th0)        (v t cos th0 when |w| < W_EPS)
    y(t)  = y0 - v/w (cos th(t) - cos th0)        (v t sin th0 when |w| < W_EPS)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ugv_stack.jit import kernel

BURGER_RADIUS_M = 0.105  # TurtleBot3 Burger circle footprint (Nav2 uses 0.10) [m]
BURGER_LENGTH_M = 0.140  # footprint box length along x [m]
BURGER_WIDTH_M = 0.178  # footprint box width along y (wheels included) [m]
BURGER_BOX_X_M = -0.032  # box centre behind base_footprint (URDF base_link collision) [m]
W_EPS = 1e-6  # below this yaw rate the arc is a straight line [rad/s]


@dataclass(frozen=True)
class Footprint:
    """The robot's outline in its own frame: a circle of ``radius`` [m] or a box.

    ``kind`` is ``"circle"`` or ``"box"``; the box is ``length`` x ``width`` [m] centred at
    (``x_offset``, 0) in base_footprint.
    """

    kind: str = "circle"
    radius: float = BURGER_RADIUS_M
    length: float = BURGER_LENGTH_M
    width: float = BURGER_WIDTH_M
    x_offset: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "box"):
            raise ValueError(f"footprint kind: expected 'circle' or 'box', got {self.kind!r}")
        for name in ("radius", "length", "width"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 2.0):
                raise ValueError(f"footprint {name}: must be in (0, 2] m, got {v!r}")

    @classmethod
    def burger_box(cls) -> Footprint:
        """The URDF outline 0.140 x 0.178 m centred 0.032 m behind the wheel axle."""
        return cls("box", length=BURGER_LENGTH_M, width=BURGER_WIDTH_M, x_offset=BURGER_BOX_X_M)

    @property
    def bounding_radius(self) -> float:
        """Radius [m] of the smallest origin-centred circle that holds the footprint."""
        if self.kind == "circle":
            return self.radius
        return math.hypot(abs(self.x_offset) + self.length / 2, self.width / 2)

    def distance(self, poses: np.ndarray, centers: np.ndarray, radii=0.0) -> np.ndarray:
        """Signed gap [m] between the footprint at each pose and each circle (point if radius 0).

        ``poses`` (K, 3), ``centers`` (M, 2), ``radii`` scalar or (M,); returns (K, M).
        Negative means overlap. For the box the gap is exact outside the box and a lower bound
        inside it.
        """
        poses = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
        centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 2)
        radii = np.asarray(radii, dtype=np.float64)
        if radii.ndim == 0:
            radii = np.full(len(centers), float(radii))
        return _distance_kernel(
            poses, centers, np.ascontiguousarray(radii).reshape(len(centers)), *self.params
        )

    @property
    def params(self) -> tuple[bool, float, float, float, float]:
        """The outline as the compiled kernels take it: (is a box, radius, half length, half
        width, box centre x offset) [m]."""
        return (self.kind == "box", self.radius, self.length / 2, self.width / 2, self.x_offset)


@kernel
def _gap(px, py, c, s, x, y, box, radius, half_length, half_width, x_offset):
    """Signed gap [m] between the footprint at (px, py) heading (cos, sin) = (c, s) and the
    point (x, y)."""
    dx, dy = x - px, y - py
    if not box:
        return math.hypot(dx, dy) - radius
    lx = c * dx + s * dy - x_offset
    ly = -s * dx + c * dy
    qx = abs(lx) - half_length
    qy = abs(ly) - half_width
    return math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)


@kernel
def _distance_kernel(poses, centers, radii, box, radius, half_length, half_width, x_offset):
    """:meth:`Footprint.distance` as a loop: (K, M) signed gaps [m] between the footprint at
    each pose (x, y, yaw) and each circle."""
    out = np.empty((poses.shape[0], centers.shape[0]))
    for k in range(poses.shape[0]):
        px, py = poses[k, 0], poses[k, 1]
        c, s = math.cos(poses[k, 2]), math.sin(poses[k, 2])
        for m in range(centers.shape[0]):
            g = _gap(px, py, c, s, centers[m, 0], centers[m, 1], box, radius, half_length,
                     half_width, x_offset)  # fmt: skip
            out[k, m] = g - radii[m]
    return out


def sweep_contacts(
    fp: Footprint,
    poses: np.ndarray,
    points: np.ndarray,
    margin: float,
    arc_s: np.ndarray,
    times: np.ndarray,
    k: int,
) -> tuple[np.ndarray, int, float, float]:
    """Which of ``points`` (N, 2) the footprint (grown by ``margin`` [m]) sweeps into along
    ``poses`` (K, 3), the first of which is the current pose: a point is hit at step ``k >= 1``
    when its gap is below 0 and below its gap at step 0 (what the robot already overlaps does
    not stop it moving away). Returns (hit (N,), number hit, and the ``k``-th smallest (from 0)
    over the hit points of the arc length ``arc_s`` [m] and the time ``times`` [s] of their
    first hit; inf when fewer than ``k + 1`` are hit). ``arc_s`` and ``times`` (K,) are
    non-decreasing, as :func:`sample_times` gives them; ValueError for mismatched shapes."""
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    arc_s = np.ascontiguousarray(arc_s, dtype=np.float64)
    times = np.ascontiguousarray(times, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or not len(poses):
        raise ValueError(f"sweep_contacts: poses must be (K >= 1, 3), got {poses.shape}")
    if arc_s.shape != (len(poses),) or times.shape != (len(poses),):
        raise ValueError(
            f"sweep_contacts: arc_s {arc_s.shape} and times {times.shape} must be ({len(poses)},)"
        )
    return _sweep_kernel(
        poses,
        np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2),
        float(margin),
        arc_s,
        times,
        int(k),
        *fp.params,
    )


@kernel
def _sweep_kernel(poses, pts, margin, arc_s, times, kth, box, radius, half_length, half_width,
                  x_offset):  # fmt: skip
    n = pts.shape[0]
    hit = np.zeros(n, np.bool_)
    first_s = np.full(n, np.inf)
    first_t = np.full(n, np.inf)
    c0, s0 = math.cos(poses[0, 2]), math.sin(poses[0, 2])
    d0 = np.empty(n)
    for i in range(n):
        d0[i] = _gap(poses[0, 0], poses[0, 1], c0, s0, pts[i, 0], pts[i, 1], box, radius,
                     half_length, half_width, x_offset) - margin  # fmt: skip
    for k in range(1, poses.shape[0]):
        c, s = math.cos(poses[k, 2]), math.sin(poses[k, 2])
        for i in range(n):
            if hit[i]:
                continue  # its first hit is known (steps run forward)
            d = _gap(poses[k, 0], poses[k, 1], c, s, pts[i, 0], pts[i, 1], box, radius,
                     half_length, half_width, x_offset) - margin  # fmt: skip
            if d < 0.0 and d < d0[i] - 1e-9:
                hit[i] = True
                first_s[i] = arc_s[k]
                first_t[i] = times[k]
    nhit = int(hit.sum())
    if nhit <= kth:
        return hit, nhit, math.inf, math.inf
    return hit, nhit, np.sort(first_s)[kth], np.sort(first_t)[kth]


def ladder_clearance(
    fp: Footprint,
    poses: np.ndarray,
    levels: int,
    steps: int,
    centers: np.ndarray,
    radii: np.ndarray,
    clearance: float,
    reach: float = math.inf,
) -> tuple[int, int]:
    """The crop rule's sweep: ``poses`` (1 + levels * steps, 3) are the start pose and then,
    per speed level (the full command first), ``steps`` poses along the commanded arc. A level
    is bad when at one of its poses the footprint comes within ``clearance`` [m] of a circle
    (``centers`` (M, 2), ``radii`` (M,)) and closer than it starts; circles whose centre is
    farther than ``reach`` [m] from the start are not looked at. Returns (-2, -1) when the full
    command is not bad (the other levels are not looked at); else the first good level (-1 if
    none) and the first circle (index into ``centers``) that makes the full command bad.
    ValueError for mismatched shapes."""
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 2)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    levels, steps = int(levels), int(steps)
    if levels < 1 or steps < 1 or poses.shape != (1 + levels * steps, 3):
        raise ValueError(
            f"ladder_clearance: poses must be (1 + {levels} * {steps}, 3), got {poses.shape}"
        )
    if radii.shape != (len(centers),):
        raise ValueError(f"ladder_clearance: radii {radii.shape} must be ({len(centers)},)")
    return _ladder_kernel(
        poses,
        levels,
        steps,
        centers,
        radii,
        float(clearance),
        float(reach),
        *fp.params,
    )


@kernel
def _ladder_kernel(poses, levels, steps, centers, radii, clearance, reach, box, radius,
                   half_length, half_width, x_offset):  # fmt: skip
    m = centers.shape[0]
    near = np.zeros(m, np.bool_)
    d0 = np.empty(m)
    c0, s0 = math.cos(poses[0, 2]), math.sin(poses[0, 2])
    for j in range(m):
        near[j] = math.hypot(centers[j, 0] - poses[0, 0], centers[j, 1] - poses[0, 1]) <= reach
        d0[j] = _gap(poses[0, 0], poses[0, 1], c0, s0, centers[j, 0], centers[j, 1], box,
                     radius, half_length, half_width, x_offset) - radii[j]  # fmt: skip
    first_bad = -1
    for lv in range(levels):
        bad = False
        for k in range(1 + lv * steps, 1 + (lv + 1) * steps):
            c, s = math.cos(poses[k, 2]), math.sin(poses[k, 2])
            for j in range(m):
                if not near[j] or (lv == 0 and first_bad >= 0 and j >= first_bad):
                    continue  # far, or past the full command's first bad circle
                d = _gap(poses[k, 0], poses[k, 1], c, s, centers[j, 0], centers[j, 1], box,
                         radius, half_length, half_width, x_offset) - radii[j]  # fmt: skip
                if d < clearance and d < d0[j] - 1e-9:
                    bad = True
                    if lv > 0:
                        break
                    first_bad = j
            if bad and lv > 0:
                break
        if lv == 0 and not bad:
            return -2, -1
        if lv > 0 and not bad:
            return lv, first_bad
    return -1, first_bad


def arc_poses(
    pose: tuple[float, float, float], v: float, w: float, times: np.ndarray
) -> np.ndarray:
    """Poses (K, 3) reached at ``times`` [s] (K,) under the constant twist (v, w), exactly."""
    x0, y0, th0 = (float(p) for p in pose)
    t = np.ascontiguousarray(times, dtype=np.float64).reshape(-1)
    return _arc_poses_kernel(x0, y0, th0, float(v), float(w), t)


@kernel
def _arc_at(x0, y0, th0, c0, s0, v, w, t):
    """(x, y, heading) reached from (x0, y0, th0) after ``t`` [s] of the constant twist (v, w);
    ``c0, s0`` are cos and sin of ``th0``. The one arc formula of :func:`arc_poses`,
    :func:`arc_points` and :func:`arc_gaps`."""
    th = t * w + th0
    if abs(w) < W_EPS:
        return x0 + v * c0 * t, y0 + v * s0 * t, th
    r = v / w
    return x0 + r * (math.sin(th) - s0), y0 - r * (math.cos(th) - c0), th


@kernel
def _arc_poses_kernel(x0, y0, th0, v, w, t):
    out = np.empty((t.shape[0], 3))
    c0, s0 = math.cos(th0), math.sin(th0)
    for k in range(t.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = _arc_at(x0, y0, th0, c0, s0, v, w, t[k])
    return out


def arc_points(pose: tuple[float, float, float], cmds: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Positions (M, K, 2) [m] reached at ``times`` (K,) [s] under each constant twist of
    ``cmds`` (M, 2) = (v [m/s], w [rad/s]): :func:`arc_poses` for many commands at once (the
    same formula, so the same numbers), without the headings."""
    x0, y0, th0 = (float(p) for p in pose)
    return _arc_points_kernel(
        x0,
        y0,
        th0,
        np.ascontiguousarray(cmds, dtype=np.float64).reshape(-1, 2),
        np.ascontiguousarray(times, dtype=np.float64).reshape(-1),
    )


@kernel
def _arc_points_kernel(x0, y0, th0, cmds, t):
    out = np.empty((cmds.shape[0], t.shape[0], 2))
    c0, s0 = math.cos(th0), math.sin(th0)
    for m in range(cmds.shape[0]):
        for k in range(t.shape[0]):
            x, y, _ = _arc_at(x0, y0, th0, c0, s0, cmds[m, 0], cmds[m, 1], t[k])
            out[m, k, 0], out[m, k, 1] = x, y
    return out


def arc_gaps(
    pose: tuple[float, float, float],
    cmds: np.ndarray,
    times: np.ndarray,
    centres: np.ndarray,
    reach: np.ndarray,
) -> np.ndarray:
    """(M, T) smallest gap [m] between the points that each constant twist of ``cmds`` (M, 2)
    reaches from ``pose`` at ``times`` (K,) [s] (as :func:`arc_points`) and T moving circles:
    ``centres`` (T, >= K, 2) [m] and radii ``reach`` (T, >= K) [m] at the same times (the first
    K columns are used). A NaN gap counts as -inf (a malformed prediction fails closed);
    ValueError for no times or mismatched shapes."""
    x0, y0, th0 = (float(p) for p in pose)
    times = np.ascontiguousarray(times, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    reach = np.ascontiguousarray(reach, dtype=np.float64)
    k = len(times)
    if times.ndim != 1 or not k:
        raise ValueError(f"arc_gaps: times must be (K >= 1,), got {times.shape}")
    if (
        centres.ndim != 3
        or centres.shape[2] != 2
        or reach.shape != centres.shape[:2]
        or centres.shape[1] < k
    ):
        raise ValueError(
            f"arc_gaps: centres {centres.shape} and reach {reach.shape} must be "
            f"(T, >= {k}, 2) and (T, >= {k})"
        )
    return _gaps_kernel(
        x0,
        y0,
        th0,
        np.ascontiguousarray(cmds, dtype=np.float64).reshape(-1, 2),
        times,
        centres,
        reach,
    )


@kernel
def _gaps_kernel(x0, y0, th0, cmds, times, centres, reach):
    c0, s0 = math.cos(th0), math.sin(th0)
    out = np.full((cmds.shape[0], centres.shape[0]), np.inf)
    for m in range(cmds.shape[0]):
        for k in range(times.shape[0]):
            x, y, _ = _arc_at(x0, y0, th0, c0, s0, cmds[m, 0], cmds[m, 1], times[k])
            for j in range(centres.shape[0]):
                g = math.hypot(x - centres[j, k, 0], y - centres[j, k, 1]) - reach[j, k]
                if math.isnan(g):
                    g = -math.inf
                if g < out[m, j]:
                    out[m, j] = g
    return out


def stopping_distance(v: float, t_response: float, a_brake: float, margin: float) -> float:
    """Protective-field length S [m] = |v| t_response + v^2 / (2 a_brake) + margin.

    ``v`` [m/s], ``t_response`` [s] (scanner + controller), ``a_brake`` [m/s^2], ``margin`` [m].
    """
    v = abs(v)
    return v * t_response + v * v / (2.0 * a_brake) + margin


def sample_times(v: float, w: float, horizon: float, ds: float, dth: float) -> np.ndarray:
    """Times [s] in [0, ``horizon``] spaced so each step moves <= ``ds`` [m] and <= ``dth`` [rad]."""
    rate = max(abs(v) / ds, abs(w) / dth, 1e-9)
    n = int(min(max(math.ceil(horizon * rate), 1), 400))
    return np.arange(n + 1) * (horizon / n)

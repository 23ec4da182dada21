"""Planar odometry EKF: wheel odometry (pose and/or twist) fused with the IMU yaw rate.

State ``x = [x, y, yaw, v, w]``: position [m] and heading [rad] of base_footprint in the odom
frame (REP-103/105), forward speed v [m/s] and yaw rate w [rad/s]. Constant-velocity unicycle
motion over a step ``dt`` [s]::

    x'   = x + v cos(yaw) dt          F = | 1 0 -v sin(yaw) dt  cos(yaw) dt  0  |
    y'   = y + v sin(yaw) dt              | 0 1  v cos(yaw) dt  sin(yaw) dt  0  |
    yaw' = yaw + w dt                     | 0 0  1              0            dt |
    v'   = v,  w' = w                     | 0 0  0              1            0  |
                                          | 0 0  0              0            1  |

Process noise: white acceleration (ACCEL_STD, ALPHA_STD) through G = d(x')/d(a, alpha) plus a
small pose diffusion for wheel slip. Measurements are linear (H selects state entries); the yaw
residual is wrapped to (-pi, pi].

Built on filterpy's ``KalmanFilter`` (the nonlinear mean enters as the control term, the
Jacobian F propagates P): its ``ExtendedKalmanFilter.update`` calls ``scipy.linalg.inv``, which
costs about 0.7 ms per 5x5 inverse with SciPy 1.17 here; ``KalmanFilter`` takes its inverse from
its ``inv`` attribute, set to :func:`small_inv` (closed form for 1x1 and 2x2 innovations,
LAPACK's LU inverse called directly above: about 4 us for the odometry's 5x5 against 12-19 us
for ``numpy.linalg.inv``). Per odometry message there is one filterpy ``predict`` and one
``update``, with F, H and the control buffer preallocated; the gate reuses the innovation ``y``
and ``S^-1`` that the update computes (a gated update is discarded), so S is inverted once. A
one-entry measurement (the IMU's yaw rate) takes the scalar closed form of the same update
(:meth:`OdomEKF._apply_scalar`, about half the cost), after a filterpy ``predict`` that is
skipped when the step is zero (the IMU sample stamped with the odometry message just fused:
F = I, Q = 0).

Robustness, all counted in :class:`EkfCounters`:

* Mahalanobis gate per message (chi-square 99.9 % for its dimension); an odometry stream that
  keeps failing the gate ODOM_RESET_AFTER times in a row is taken as an odometry reset and the
  filter re-initialises on it.
* A history of accepted measurements over HISTORY_S: a message older than the newest is inserted
  in stamp order and the newer ones are re-applied; older than the history -> ``late``; the same
  kind and stamp twice -> ``duplicate``.
* A clock jump (backwards by more than JUMP_S, or a gap above MAX_GAP_S) re-initialises on the
  next odometry message.
* Non-finite input is refused; an update that would produce NaN/inf is rolled back.

:meth:`OdomEKF.predict_to` is non-destructive: it extrapolates the posterior to ``t`` without
changing it, so a measurement stamped before ``t`` that arrives later still fuses in order.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetri as _getri

from ugv_stack.jit import kernel
from ugv_stack.messages import Imu, Odometry, Pose2D

DIM_X = 5
X, Y, YAW, V, W = range(DIM_X)

# Measurement noise defaults (used when a message carries no usable covariance).
ODOM_POS_STD = 0.02  # odometry position [m]
ODOM_YAW_STD = 0.02  # odometry heading [rad]
ODOM_V_STD = 0.02  # odometry forward speed [m/s]
ODOM_W_STD = 0.05  # odometry yaw rate [rad/s]
IMU_WZ_STD_MIN = 0.005  # floor on the IMU yaw-rate std [rad/s]
MIN_VAR = 1e-8  # floor on any measurement variance [unit^2]
# Process noise.
ACCEL_STD = 1.0  # forward acceleration std [m/s^2] (TurtleBot3 max accel 1.0 m/s^2)
ALPHA_STD = 3.0  # yaw acceleration std [rad/s^2]
POSE_DIFFUSION = 1e-4  # wheel-slip random walk on x, y [m^2/s] and yaw [rad^2/s]
# Time handling.
HISTORY_S = 0.5  # out-of-order window: measurements kept for re-application [s]
JUMP_S = 2.0  # a stamp this far behind the history is a clock jump, not a late message [s]
MAX_GAP_S = 1.0  # a longer silence re-initialises on the next odometry message [s]
MAX_PREDICT_S = 1.0  # predictions extrapolate at most this far [s]
ODOM_RESET_AFTER = 5  # consecutive gated odometry messages that mean an odometry reset
# Gates: chi-square 99.9 % quantiles by measurement dimension.
CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52}
_QA, _QW = ACCEL_STD**2, ALPHA_STD**2


@dataclass(frozen=True)
class EstimatedState:
    """Estimate at ``stamp`` [s]: pose (odom frame), v [m/s], w [rad/s], cov (5x5) over x."""

    pose: Pose2D
    v: float
    w: float
    cov: np.ndarray
    stamp: float


def small_inv(S: np.ndarray) -> np.ndarray:
    """Inverse of an innovation covariance ``S``: closed form for 1x1 and 2x2 (a few times
    faster than ``numpy.linalg.inv`` at this size), LAPACK's LU inverse above; LinAlgError when
    singular or not finite."""
    n = S.shape[0]
    if n == 1:
        a = float(S[0, 0])
        if a == 0.0 or not math.isfinite(a):
            raise np.linalg.LinAlgError("singular 1x1 innovation covariance")
        return np.array([[1.0 / a]])
    if n == 2:
        a, b, c, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 0]), float(S[1, 1])
        det = a * d - b * c
        if det == 0.0 or not math.isfinite(det):
            raise np.linalg.LinAlgError("singular 2x2 innovation covariance")
        return np.array([[d / det, -b / det], [-c / det, a / det]])
    # LAPACK's LU inverse called directly: the same routines as numpy.linalg.inv, without its
    # per-call machinery (about 4 us against 12-19 us for a 5x5 here).
    lu, piv, info = _getrf(S)
    if info == 0:
        inv, info = _getri(lu, piv)
    if info != 0 or not np.isfinite(inv).all():
        raise np.linalg.LinAlgError(f"singular {n}x{n} innovation covariance")
    return inv


def _wrap(a: float) -> float:
    """``a`` [rad] wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_wrap_kernel = kernel(_wrap)  # the same, callable from the kernels below


@kernel
def _symmetrised(A):
    """``(A + A') / 2`` of a square matrix, a new array."""
    n = A.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (A[i, j] + A[j, i])
    return out


@kernel
def _motion(x, dt, F, qa, qw, diffusion):
    """The prediction's linearisation at ``x`` over ``dt`` [s]: writes the Jacobian's entries
    into ``F`` (identity elsewhere) and returns the process noise Q (5, 5) and the control term
    u (5, 1) that makes filterpy's ``F x + u`` the exact unicycle mean f(x).

    Q = G diag(qa, qw) G' + pose diffusion, G = d(x')/d(a, alpha):
    G[:, 0] = (dt^2/2 cos, dt^2/2 sin, 0, dt, 0), G[:, 1] = (0, 0, dt^2/2, 0, dt).
    """
    yaw, v, w = x[YAW], x[V], x[W]
    c, s = math.cos(yaw), math.sin(yaw)
    F[X, YAW], F[X, V] = -v * s * dt, c * dt
    F[Y, YAW], F[Y, V] = v * c * dt, s * dt
    F[YAW, W] = dt
    h = 0.5 * dt * dt
    gx, gy = h * c, h * s
    diff = diffusion * dt
    Q = np.zeros((DIM_X, DIM_X))
    Q[X, X], Q[Y, Y] = gx * qa * gx + diff, gy * qa * gy + diff
    Q[X, Y] = Q[Y, X] = gx * qa * gy
    Q[X, V] = Q[V, X] = gx * qa * dt
    Q[Y, V] = Q[V, Y] = gy * qa * dt
    Q[YAW, YAW] = h * qw * h + diff
    Q[YAW, W] = Q[W, YAW] = h * qw * dt
    Q[V, V], Q[W, W] = dt * qa * dt, dt * qw * dt
    f = np.array([x[X] + v * c * dt, x[Y] + v * s * dt, yaw + w * dt, v, w])
    u = np.empty((DIM_X, 1))
    for i in range(DIM_X):  # u = f(x) - F x
        fx = 0.0
        for j in range(DIM_X):
            fx += F[i, j] * x[j]
        u[i, 0] = f[i] - fx
    return Q, u


@kernel
def _scalar_update(x, P, j, z, r, gate):
    """:meth:`OdomEKF._apply_scalar`'s arithmetic: with ``s = P[j, j] + r`` and the residual
    ``y = z - x[j]`` (wrapped for yaw), (False, x, P) when ``s`` is not positive and finite or
    ``y^2 / s`` exceeds ``gate``; else (True, x + P[:, j] y / s, P - P[:, j] P[j, :] / s made
    symmetric), new arrays."""
    pj = P[:, j].copy()
    s = pj[j] + r
    y = z - x[j]
    if j == YAW:
        y = _wrap_kernel(y)
    if not (s > 0.0 and math.isfinite(s)) or not (y * y / s <= gate):
        return False, x, P
    n = x.shape[0]
    k = y / s
    inv = 1.0 / s
    xn = np.empty(n)
    for i in range(n):
        xn[i] = x[i] + pj[i] * k
    A = np.empty((n, n))
    for i in range(n):
        for c in range(n):
            A[i, c] = P[i, c] - pj[i] * pj[c] * inv
    return True, xn, _symmetrised(A)


@kernel
def _unwrapped(x, sel, z, yaw_row):
    """The measurement ``z`` of the state entries ``sel`` as a column, its yaw entry (row
    ``yaw_row``, -1: none) moved by whole turns to within pi of the prior ``x``: filterpy's
    ``z - H x`` is then the wrapped residual."""
    m = sel.shape[0]
    out = np.empty((m, 1))
    for i in range(m):
        h = x[sel[i]]
        r = z[i] - h
        if i == yaw_row:
            r = _wrap_kernel(r)
        out[i, 0] = h + r
    return out


@kernel
def _gate_and_symmetrise(y, SI, P):
    """The squared Mahalanobis distance ``y' S^-1 y`` of filterpy's innovation ``y`` (m, 1),
    and the posterior ``P`` made symmetric, ``(P + P') / 2`` (a new array)."""
    m = y.shape[0]
    d2 = 0.0
    for i in range(m):
        acc = 0.0
        for j in range(m):
            acc += SI[i, j] * y[j, 0]
        d2 += y[i, 0] * acc
    return d2, _symmetrised(P)


@dataclass
class EkfCounters:
    """What happened to incoming messages (all counts)."""

    accepted: int = 0
    rejected: int = 0  # failed the Mahalanobis gate
    late: int = 0  # older than the history window
    duplicate: int = 0
    reordered: int = 0  # out of order but inside the window: inserted and re-applied
    invalid: int = 0  # non-finite values, or an update that would give NaN
    uninitialised: int = 0  # IMU before the first odometry
    resets: int = 0  # re-initialisations (first message, odometry reset, clock jump)
    re_rejected: int = 0  # accepted once, dropped on re-application after an insertion


class _Entry:
    """One accepted (or candidate) measurement and the posterior after it."""

    __slots__ = ("stamp", "kind", "z", "R", "idx", "x", "P", "yaw_row", "sel", "H", "gate")

    def __init__(
        self, stamp: float, kind: str, z: np.ndarray, R: np.ndarray, idx: tuple[int, ...]
    ) -> None:
        self.stamp, self.kind, self.z, self.R, self.idx = stamp, kind, z, R, idx
        self.x: np.ndarray | None = None  # posterior after this entry
        self.P: np.ndarray | None = None
        lay = _LAYOUTS.get(idx)
        if lay is None:
            lay = _LAYOUTS[idx] = _layout(idx)
        self.sel, self.H, self.yaw_row, self.gate = lay  # index array, H, row of YAW (-1), gate

    def __repr__(self) -> str:
        return f"_Entry(stamp={self.stamp!r}, kind={self.kind!r}, z={self.z!r}, idx={self.idx!r})"


def _layout(idx: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, int, float]:
    """For a measurement of the state entries ``idx``: their index array, the H that selects
    them (read-only), the row of YAW in them (-1 if none) and the chi-square gate."""
    H = np.zeros((len(idx), DIM_X))
    H[np.arange(len(idx)), list(idx)] = 1.0
    H.flags.writeable = False
    return (
        np.array(idx, dtype=np.intp),
        H,
        idx.index(YAW) if YAW in idx else -1,
        CHI2_999[len(idx)],
    )


# The measurement layouts in use (odometry pose and/or twist, IMU yaw rate); others are added on
# first use.
_LAYOUTS: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, int, float]] = {
    k: _layout(k) for k in ((X, Y, YAW, V, W), (X, Y, YAW), (V, W), (W,))
}


def _var(cov: np.ndarray | None, i: int, default_std: float) -> float:
    """Variance from a covariance diagonal entry, or the default when missing/zero/non-finite."""
    return _vars(cov, ((i, default_std),))[0]


def _vars(cov, entries: tuple[tuple[int, float], ...]) -> list[float]:
    """:func:`_var` for several ``(i, default_std)`` entries, converting ``cov`` once."""
    if cov is None:  # the common case: no covariance in the message
        return [default_std**2 for _, default_std in entries]
    try:
        arr = np.asarray(cov, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    out = []
    for i, default_std in entries:
        v = math.nan
        if arr is not None:
            try:
                v = float(arr[i, i])
            except (IndexError, TypeError, ValueError):
                v = math.nan
        out.append(max(v, MIN_VAR) if math.isfinite(v) and v > 0.0 else default_std**2)
    return out


class OdomEKF:
    """EKF over (x, y, yaw, v, w) in the odom frame; see the module docstring.

    ``fuse_pose`` / ``fuse_twist`` choose which parts of each Odometry message are fused.
    """

    def __init__(self, *, fuse_pose: bool = True, fuse_twist: bool = True) -> None:
        if not (fuse_pose or fuse_twist):
            raise ValueError("OdomEKF: fuse_pose and fuse_twist cannot both be False")
        self.fuse_pose = fuse_pose
        self.fuse_twist = fuse_twist
        self._idx = (X, Y, YAW) * fuse_pose + (V, W) * fuse_twist  # state entries fused
        self.counters = EkfCounters()
        self._kf = KalmanFilter(dim_x=DIM_X, dim_z=1)
        self._kf.inv = small_inv  # filterpy's hook for S^-1; see the module docstring
        # Preallocated, filled in place per step (filterpy never keeps references to them).
        self._F = np.eye(DIM_X)
        self._R: dict[tuple[float, ...], np.ndarray] = {}
        self._base_x: np.ndarray | None = None  # state before the first history entry
        self._base_P: np.ndarray | None = None
        self._base_t = -math.inf
        self._entries: list[_Entry] = []
        self._gated_in_row = 0
        self._last_was_gated = False
        self._I = np.eye(DIM_X)
        # Compile (or load) the kernels now, not on the control loop's first message.
        _motion(np.zeros(DIM_X), 0.1, np.eye(DIM_X), _QA, _QW, POSE_DIFFUSION)
        _scalar_update(np.zeros(DIM_X), np.eye(DIM_X), W, 0.0, 1.0, 1.0)
        for idx in {self._idx, (X, Y, YAW, V, W)}:
            sel, _, yaw_row, _ = _LAYOUTS[idx]
            y = _unwrapped(np.zeros(DIM_X), sel, np.zeros(len(idx)), yaw_row)
            _gate_and_symmetrise(y, small_inv(np.eye(len(idx))), np.eye(DIM_X))  # S^-1 as used

    def _diag(self, variances: list[float]) -> np.ndarray:
        """Diagonal R, shared between messages with the same variances (read-only)."""
        key = tuple(variances)
        R = self._R.get(key)
        if R is None:
            R = np.diag(variances)
            R.flags.writeable = False
            if len(self._R) >= 16:
                self._R.clear()
            self._R[key] = R
        return R

    # -- public API -------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._base_x is not None

    def update_odom(self, msg: Odometry) -> bool:
        """Fuse an Odometry message (odom frame, twist in base_footprint); True if accepted."""
        try:
            t = float(msg.header.stamp)
            p = msg.pose
            full = np.array([p.x, p.y, p.yaw, msg.v, msg.w], dtype=np.float64)
        except (AttributeError, TypeError, ValueError):
            self.counters.invalid += 1
            return False
        idx = self._idx
        z = full[_LAYOUTS[idx][0]]
        if not (math.isfinite(t) and math.isfinite(float(z.sum()))):
            self.counters.invalid += 1
            return False
        pv = _vars(msg.pose_covariance, ((0, ODOM_POS_STD), (1, ODOM_POS_STD), (2, ODOM_YAW_STD)))
        tv = _vars(msg.twist_covariance, ((0, ODOM_V_STD), (2, ODOM_W_STD)))
        var = dict(zip((X, Y, YAW, V, W), pv + tv, strict=True))
        R = self._diag([var[i] for i in idx])
        if YAW in idx:
            z[idx.index(YAW)] = _wrap(z[idx.index(YAW)])
        if not self.initialized or self._is_jump(t):
            if not np.all(np.isfinite(full)):  # (re)initialising needs the whole message
                self.counters.invalid += 1
                return False
            self._reinit(t, full, var)
            return True
        ok = self._insert(_Entry(t, "odom", z, R, idx))
        if ok:
            self._gated_in_row = 0
        elif self._last_was_gated:
            self._gated_in_row += 1
            if self._gated_in_row >= ODOM_RESET_AFTER and np.all(np.isfinite(full)):
                self._reinit(t, full, var)
                return True
        return ok

    def update_imu(self, msg: Imu) -> bool:
        """Fuse the IMU yaw rate ``wz`` [rad/s] (ENU); True if accepted."""
        try:
            t = float(msg.header.stamp)
            wz = float(msg.wz)
            var = max(float(msg.wz_variance), IMU_WZ_STD_MIN**2)
        except (AttributeError, TypeError, ValueError):
            self.counters.invalid += 1
            return False
        if not (math.isfinite(t) and math.isfinite(wz) and math.isfinite(var)):
            self.counters.invalid += 1
            return False
        if not self.initialized:
            self.counters.uninitialised += 1
            return False
        return self._insert(_Entry(t, "imu", np.array([wz]), self._diag([var]), (W,)))

    def predict_to(self, t: float) -> EstimatedState | None:
        """The estimate extrapolated to ``t`` [s] (at most MAX_PREDICT_S ahead); None if empty.

        Does not change the filter. A ``t`` before the newest measurement gives the posterior.
        """
        if not self.initialized:
            return None
        x, P, t0 = self._posterior()
        if math.isfinite(t) and t > t0:
            x, P = self._predicted(x, P, min(t - t0, MAX_PREDICT_S))
            t0 = t
        return self._as_state(x, P, t0)

    def state(self, t: float | None = None) -> EstimatedState | None:
        """The posterior (``t`` None) or its prediction to ``t`` [s]; None before any odometry."""
        if not self.initialized:
            return None
        if t is None:
            x, P, t0 = self._posterior()
            return self._as_state(x, P, t0)
        return self.predict_to(t)

    @property
    def stamp(self) -> float:
        """Stamp [s] of the newest fused measurement (-inf before any)."""
        return self._posterior()[2] if self.initialized else -math.inf

    def pose(self) -> Pose2D | None:
        """The posterior pose (odom frame), cheaply (no covariance copy); None before any."""
        if not self.initialized:
            return None
        x = self._posterior()[0]
        return Pose2D(float(x[X]), float(x[Y]), float(x[YAW]))

    # -- internals --------------------------------------------------------------------
    def _posterior(self) -> tuple[np.ndarray, np.ndarray, float]:
        if self._entries:
            e = self._entries[-1]
            return e.x, e.P, e.stamp
        return self._base_x, self._base_P, self._base_t

    def _is_jump(self, t: float) -> bool:
        newest = self._posterior()[2]
        return t < self._base_t - JUMP_S or t > newest + MAX_GAP_S

    def _reinit(self, t: float, full: np.ndarray, var: dict[int, float]) -> None:
        x = full.copy()
        x[YAW] = _wrap(x[YAW])
        if not self.fuse_pose and self.initialized:
            x[:3] = self._posterior()[0][:3]
        P = np.diag([var[i] for i in range(DIM_X)])
        self._base_x, self._base_P, self._base_t = x, P, t
        self._entries.clear()
        self._gated_in_row = 0
        self.counters.resets += 1

    def _predicted(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Prior after ``dt`` [s]: filterpy's KalmanFilter predict, F and Q linearised at ``x``.

        ``dt <= 0`` is the identity (F = I, Q = 0): ``(x, P)`` are returned as they are (callers
        never modify them in place).
        """
        if not dt > 0.0:
            return x, P
        F = self._F  # identity except the entries the kernel writes
        Q, u = _motion(x, float(dt), F, _QA, _QW, POSE_DIFFUSION)
        xc = x.reshape(DIM_X, 1)
        kf = self._kf
        kf.x, kf.P = xc, P
        kf.predict(u=u, B=self._I, F=F, Q=Q)
        xn = kf.x.reshape(DIM_X)  # a new array (filterpy does not modify x in place)
        xn[YAW] = _wrap(float(xn[YAW]))
        return xn, kf.P

    def _apply(self, e: _Entry, x: np.ndarray, P: np.ndarray, t0: float) -> bool:
        """Predict (x, P) from ``t0`` to ``e.stamp``, gate and update; stores the posterior.

        One filterpy update; the Mahalanobis gate uses the innovation and ``S^-1`` it computed,
        and a gated update is discarded (the filter object is scratch: state lives in entries).
        """
        self._last_was_gated = False
        xp, Pp = self._predicted(x, P, min(max(e.stamp - t0, 0.0), MAX_GAP_S))
        if len(e.idx) == 1:
            return self._apply_scalar(e, xp, Pp)
        # The residual is linear except for yaw: present z with its yaw unwrapped around the
        # prior so that filterpy's z - H x is the wrapped residual.
        kf = self._kf
        kf.x, kf.P = xp.reshape(DIM_X, 1), Pp
        try:
            kf.update(_unwrapped(xp, e.sel, e.z, e.yaw_row), R=e.R, H=e.H)
            d2, Pn = _gate_and_symmetrise(kf.y, kf.SI, kf.P)
        except np.linalg.LinAlgError:
            d2 = math.inf
        if not (d2 <= e.gate):
            self._last_was_gated = True
            return False
        return self._store(e, kf.x.reshape(DIM_X), Pn)  # new arrays

    def _apply_scalar(self, e: _Entry, xp: np.ndarray, Pp: np.ndarray) -> bool:
        """The update for a one-entry measurement (the IMU's yaw rate) in closed form.

        With ``H`` selecting state ``j`` and variance ``r``: ``s = P[j, j] + r``,
        ``K = P[:, j] / s``, ``x' = x + K y``, ``P' = P - P[:, j] P[j, :] / s``; filterpy's
        Joseph form reduces to exactly this for a scalar measurement, and its
        ``update_sequential`` takes the same ``PHT / S`` gain. About half the cost of the
        generic update at this size (numpy call overhead).
        """
        ok, xn, Pn = _scalar_update(xp, Pp, e.idx[0], float(e.z[0]), float(e.R[0, 0]), e.gate)
        if not ok:  # gated, or a singular innovation (like the generic path's gate)
            self._last_was_gated = True
            return False
        return self._store(e, xn, Pn)  # new arrays, owned by this entry

    def _store(self, e: _Entry, xn: np.ndarray, Pn: np.ndarray) -> bool:
        """Keep the posterior ``(xn, Pn)`` (arrays owned by ``e`` from now on) unless it holds
        NaN or inf (counted invalid)."""
        # One check for NaN or inf anywhere (a sum of finite entries this size cannot overflow).
        if not math.isfinite(float(xn.sum()) + float(Pn.sum())):
            self.counters.invalid += 1
            return False
        xn[YAW] = _wrap(float(xn[YAW]))
        e.x, e.P = xn, Pn
        return True

    def _insert(self, e: _Entry) -> bool:
        self._last_was_gated = False
        i = self._slot(e)
        if i is None:
            return False
        ents = self._entries
        if i > 0:
            prev = ents[i - 1]
            x, P, t0 = prev.x, prev.P, prev.stamp
        else:
            x, P, t0 = self._base_x, self._base_P, self._base_t
        if not self._apply(e, x, P, t0):
            if self._last_was_gated:
                self.counters.rejected += 1
            return False
        self.counters.accepted += 1
        if i == len(ents):
            ents.append(e)
        else:  # out of order: the newer entries are re-applied after it
            self.counters.reordered += 1
            kept = ents[:i] + [e]
            for old in ents[i:]:
                last = kept[-1]
                if self._apply(old, last.x, last.P, last.stamp):
                    kept.append(old)
                else:
                    self.counters.re_rejected += 1
            self._entries = kept
        self._last_was_gated = False
        self._prune()
        return True

    def _slot(self, e: _Entry) -> int | None:
        """The history index ``e`` goes to; None (counted) for a duplicate or a late message."""
        ents = self._entries
        if ents and e.stamp >= ents[-1].stamp:  # in order (the usual case): no search
            j = len(ents) - 1
            while j >= 0 and ents[j].stamp >= e.stamp - 1e-9:
                if ents[j].kind == e.kind:
                    self.counters.duplicate += 1
                    return None
                j -= 1
            return len(ents)
        stamps = [x.stamp for x in ents]
        lo = bisect.bisect_left(stamps, e.stamp - 1e-9)
        hi = bisect.bisect_right(stamps, e.stamp + 1e-9)
        same = any(ents[j].kind == e.kind for j in range(lo, hi))
        if same or (not ents and e.kind == "odom" and abs(e.stamp - self._base_t) < 1e-9):
            self.counters.duplicate += 1
            return None
        if e.stamp < self._base_t:
            self.counters.late += 1
            return None
        return bisect.bisect_right(stamps, e.stamp)

    def _prune(self) -> None:
        newest = self._entries[-1].stamp
        while len(self._entries) > 1 and self._entries[0].stamp < newest - HISTORY_S:
            e = self._entries.pop(0)
            self._base_x, self._base_P, self._base_t = e.x, e.P, e.stamp

    @staticmethod
    def _as_state(x: np.ndarray, P: np.ndarray, t: float) -> EstimatedState:
        return EstimatedState(
            Pose2D(float(x[X]), float(x[Y]), float(_wrap(x[YAW]))),
            float(x[V]),
            float(x[W]),
            np.array(P, dtype=np.float64, copy=True),
            float(t),
        )

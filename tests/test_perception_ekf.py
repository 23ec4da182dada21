"""Odometry EKF: convergence, out-of-order / duplicate / late stamps, outlier gating, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ugv_stack.messages import Header, Imu, Odometry, Pose2D
from ugv_stack.perception import ekf as ekf_mod
from ugv_stack.perception.ekf import OdomEKF

ODOM_DT, IMU_DT = 0.05, 0.02  # 20 Hz odometry, 50 Hz IMU [s]


def truth(t: float, v: float, w: float) -> tuple[float, float, float]:
    if abs(w) < 1e-12:
        return v * t, 0.0, 0.0
    return v / w * math.sin(w * t), v / w * (1 - math.cos(w * t)), w * t


def measurements(v: float, w: float, duration: float, seed: int = 0):
    """Noisy odometry (pose + twist) and IMU messages along the true unicycle path."""
    rng = np.random.default_rng(seed)
    out = []
    for t in np.arange(0.0, duration, ODOM_DT):
        x, y, th = truth(t, v, w)
        pose = Pose2D(x + rng.normal(0, 0.02), y + rng.normal(0, 0.02), th + rng.normal(0, 0.02))
        vm, wm = v + rng.normal(0, 0.02), w + rng.normal(0, 0.05)
        out.append(Odometry(Header(float(t), "odom"), pose, vm, wm))
    for t in np.arange(0.01, duration, IMU_DT):
        out.append(Imu(Header(float(t), "imu_link"), w + rng.normal(0, 0.01), 1e-4))
    out.sort(key=lambda m: m.header.stamp)
    return out


def feed(ekf: OdomEKF, msgs) -> list[bool]:
    return [ekf.update_odom(m) if isinstance(m, Odometry) else ekf.update_imu(m) for m in msgs]


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("v,w", [(0.2, 0.0), (0.2, 0.5)], ids=["straight", "circle"])
def test_converges_on_straight_line_and_circle(v, w):
    ekf = OdomEKF()
    msgs = measurements(v, w, 10.0)
    errs = []
    for m in msgs:
        ekf.update_odom(m) if isinstance(m, Odometry) else ekf.update_imu(m)
        if isinstance(m, Odometry) and m.header.stamp > 2.0:
            s = ekf.state()
            x, y, th = truth(s.stamp, v, w)
            errs.append((math.hypot(s.pose.x - x, s.pose.y - y), _wrap(s.pose.yaw - th)))
    s = ekf.state()
    assert abs(s.v - v) < 0.02 and abs(s.w - w) < 0.02
    e = np.array(errs)
    assert np.sqrt(np.mean(e[:, 0] ** 2)) < 0.02  # raw odometry noise: 0.028 m RMS
    assert np.sqrt(np.mean(e[:, 1] ** 2)) < 0.02  # raw: 0.02 rad
    assert ekf.counters.rejected == 0 and ekf.counters.accepted == len(msgs) - 1
    assert np.all(np.isfinite(s.cov)) and np.allclose(s.cov, s.cov.T)


def test_out_of_order_stamps_are_reapplied():
    msgs = measurements(0.2, 0.5, 4.0, seed=1)
    ref = OdomEKF()
    feed(ref, msgs)
    rng = np.random.default_rng(2)
    jittered = sorted(msgs, key=lambda m: m.header.stamp + rng.uniform(0, 0.2))  # <= 0.2 s late
    assert jittered != msgs
    ekf = OdomEKF()
    assert all(feed(ekf, jittered))
    assert ekf.counters.reordered > 0 and ekf.counters.late == 0
    a, b = ekf.state(), ref.state()
    assert (a.pose.x, a.pose.y, a.pose.yaw, a.v, a.w) == pytest.approx(
        (b.pose.x, b.pose.y, b.pose.yaw, b.v, b.w), abs=1e-9
    )


def test_duplicates_and_late_messages_are_refused():
    msgs = measurements(0.2, 0.0, 3.0, seed=3)
    ref = OdomEKF()
    feed(ref, msgs)
    ekf = OdomEKF()
    for m in msgs:
        feed(ekf, [m, m])
    assert ekf.counters.duplicate == len(msgs)
    assert ekf.state().pose == ref.state().pose
    before = ekf.state()
    old = msgs[0]  # 3 s old: beyond the history window, not a clock jump
    late = Odometry(Header(before.stamp - 1.0, "odom"), old.pose, old.v, old.w)
    assert ekf.update_odom(late) is False
    assert ekf.counters.late == 1 and ekf.state().pose == before.pose


def test_same_stamp_odometry_and_imu_both_fuse_and_repeats_are_duplicates():
    """Odometry and IMU stamped alike (the simulator's habit) are two measurements; the same
    kind at the same stamp again is a duplicate, also when the other kind came in between."""
    ekf = OdomEKF()
    assert ekf.update_odom(Odometry(Header(0.0, "odom"), Pose2D(0.0, 0.0, 0.0), 0.2, 0.1))
    for k in range(1, 4):
        t = 0.05 * k
        odom = Odometry(Header(t, "odom"), Pose2D(0.2 * t, 0.0, 0.1 * t), 0.2, 0.1)
        imu = Imu(Header(t, "imu"), 0.1)
        assert ekf.update_odom(odom) and ekf.update_imu(imu)
        assert not ekf.update_imu(imu) and not ekf.update_odom(odom)
    assert ekf.counters.accepted == 6 and ekf.counters.duplicate == 6
    assert ekf.counters.reordered == 0
    assert ekf.state().stamp == pytest.approx(0.15)


def test_outlier_odometry_jump_is_gated():
    ekf = OdomEKF()
    msgs = [m for m in measurements(0.2, 0.0, 3.0, seed=4) if isinstance(m, Odometry)]
    feed(ekf, msgs)
    s = ekf.state()
    t = s.stamp + ODOM_DT
    x, _, _ = truth(t, 0.2, 0.0)
    jump = Odometry(Header(t, "odom"), Pose2D(x + 1.0, 0.5, 0.0), 0.2, 0.0)
    assert ekf.update_odom(jump) is False
    assert ekf.counters.rejected == 1
    assert abs(ekf.state().pose.x - s.pose.x) < 1e-12  # unchanged
    ok = Odometry(Header(t + ODOM_DT, "odom"), Pose2D(x + 0.01, 0.0, 0.0), 0.2, 0.0)
    assert ekf.update_odom(ok) is True
    assert abs(ekf.state().pose.x - (x + 0.01)) < 0.03


def test_persistent_jump_is_an_odometry_reset():
    ekf = OdomEKF()
    feed(ekf, [m for m in measurements(0.0, 0.0, 1.0) if isinstance(m, Odometry)])
    t0 = ekf.stamp
    results = []
    for k in range(1, ekf_mod.ODOM_RESET_AFTER + 1):
        results.append(ekf.update_odom(Odometry(Header(t0 + k * ODOM_DT), Pose2D(5, 5, 1), 0, 0)))
    assert results[:-1] == [False] * (ekf_mod.ODOM_RESET_AFTER - 1) and results[-1] is True
    assert ekf.state().pose == Pose2D(5.0, 5.0, 1.0)


def test_never_nan_and_clock_jumps():
    ekf = OdomEKF()
    assert ekf.state() is None and ekf.update_imu(Imu(Header(0.0), 0.1)) is False
    feed(ekf, measurements(0.2, 0.3, 1.0))
    bad = [
        Odometry(Header(math.nan), Pose2D(0, 0, 0), 0, 0),
        Odometry(Header(1.0), Pose2D(math.nan, 0, 0), 0, 0),
        Odometry(Header(1.0), Pose2D(0, 0, 0), math.inf, 0),
        Imu(Header(1.0), math.nan),
        Imu(Header(1.0), 0.0, math.nan),
    ]
    assert not any(feed(ekf, bad)) and ekf.counters.invalid == len(bad)
    # Clock jumps: backwards (10 s) and forwards (1000 s) re-initialise on odometry.
    resets = ekf.counters.resets
    for t in (-9.0, 1000.0):
        assert ekf.update_odom(Odometry(Header(t), Pose2D(1.0, 2.0, 0.5), 0.1, 0.0))
        s = ekf.state()
        assert s.stamp == t and s.pose == Pose2D(1.0, 2.0, 0.5)
    assert ekf.counters.resets == resets + 2
    s = ekf.predict_to(1e9)  # far future: bounded extrapolation, finite
    assert all(math.isfinite(v) for v in (s.pose.x, s.pose.y, s.pose.yaw, s.v, s.w))
    assert np.all(np.isfinite(s.cov))


def test_twist_only_mode_never_initialises_on_nan():
    ekf = OdomEKF(fuse_pose=False)
    assert ekf.update_odom(Odometry(Header(0.0), Pose2D(math.nan, 0, 0), 0.1, 0.0)) is False
    assert ekf.state() is None and ekf.counters.invalid == 1
    assert ekf.update_odom(Odometry(Header(0.05), Pose2D(0, 0, 0), 0.1, 0.0))
    assert ekf.update_odom(Odometry(Header(0.1), Pose2D(math.nan, 0, 0), 0.1, 0.0))  # pose unused
    assert ekf.state().pose.x == pytest.approx(0.005, abs=1e-3)


def test_predict_to_is_non_destructive():
    ekf = OdomEKF()
    feed(ekf, measurements(0.2, 0.0, 2.0, seed=5))
    post = ekf.state()
    ahead = ekf.predict_to(post.stamp + 0.5)
    assert ahead.stamp == post.stamp + 0.5
    assert ahead.pose.x == pytest.approx(post.pose.x + post.v * 0.5 * math.cos(post.pose.yaw))
    assert ahead.cov[0, 0] > post.cov[0, 0]
    assert ekf.state().pose == post.pose  # unchanged
    # A message stamped before the prediction time still fuses in order.
    msg = Odometry(Header(post.stamp + 0.05), Pose2D(post.pose.x + 0.01, 0.0, 0.0), 0.2, 0.0)
    assert ekf.update_odom(msg) and ekf.counters.reordered == 0


class _GenericEKF(OdomEKF):
    """The earlier formulation, kept as a reference: F, G, Q built per step with numpy, filterpy
    predict/update on fresh copies, the gate by ``numpy.linalg.solve`` before the update."""

    def _predicted(self, x, P, dt):
        kf = self._kf
        c, s = math.cos(x[ekf_mod.YAW]), math.sin(x[ekf_mod.YAW])
        X, Y, YAW, V, W = range(5)
        F = np.eye(5)
        F[X, YAW], F[X, V] = -x[V] * s * dt, c * dt
        F[Y, YAW], F[Y, V] = x[V] * c * dt, s * dt
        F[YAW, W] = dt
        G = np.zeros((5, 2))
        G[X, 0], G[Y, 0], G[V, 0] = 0.5 * dt * dt * c, 0.5 * dt * dt * s, dt
        G[YAW, 1], G[W, 1] = 0.5 * dt * dt, dt
        Q = G @ np.diag([ekf_mod.ACCEL_STD**2, ekf_mod.ALPHA_STD**2]) @ G.T
        for i in (X, Y, YAW):
            Q[i, i] += ekf_mod.POSE_DIFFUSION * dt
        fx = x.copy()
        fx[X] += x[V] * c * dt
        fx[Y] += x[V] * s * dt
        fx[YAW] += x[W] * dt
        kf.x, kf.P = x.reshape(5, 1).copy(), P.copy()
        kf.predict(u=(fx - F @ x).reshape(5, 1), B=np.eye(5), F=F, Q=Q)
        xn = np.asarray(kf.x, dtype=np.float64).reshape(5).copy()
        xn[YAW] = _wrap(xn[YAW])
        return xn, np.asarray(kf.P, dtype=np.float64)

    def _apply(self, e, x, P, t0):
        self._last_was_gated = False
        xp, Pp = self._predicted(x, P, min(max(e.stamp - t0, 0.0), ekf_mod.MAX_GAP_S))
        H = np.zeros((len(e.idx), 5))
        H[np.arange(len(e.idx)), list(e.idx)] = 1.0
        hx = xp[list(e.idx)]
        yres = e.z - hx
        if ekf_mod.YAW in e.idx:
            k = e.idx.index(ekf_mod.YAW)
            yres[k] = _wrap(yres[k])
        S = H @ Pp @ H.T + e.R
        d2 = float(yres @ np.linalg.solve(S, yres))
        if not (d2 <= ekf_mod.CHI2_999[len(e.idx)]):
            self._last_was_gated = True
            return False
        kf = self._kf
        kf.x, kf.P = xp.reshape(5, 1), Pp
        kf.update((hx + yres).reshape(-1, 1), R=e.R, H=H)
        xn = np.asarray(kf.x, dtype=np.float64).reshape(5).copy()
        Pn = 0.5 * (kf.P + kf.P.T)
        if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(Pn))):
            self.counters.invalid += 1
            return False
        xn[ekf_mod.YAW] = _wrap(xn[ekf_mod.YAW])
        e.x, e.P = xn, Pn
        return True


def _messy(msgs, seed):
    """Reordered, duplicated, late, outlier and clock-jump messages mixed into ``msgs``."""
    rng = np.random.default_rng(seed)
    out = list(msgs)
    for i in rng.choice(len(out) - 2, len(out) // 10, replace=False):
        out[i], out[i + 1] = out[i + 1], out[i]
    for i in sorted(rng.choice(len(out), len(out) // 20, replace=False), reverse=True):
        out.insert(i, out[i])
    for i in sorted(rng.choice(len(out), len(out) // 30, replace=False), reverse=True):
        m = out[i]
        if isinstance(m, Odometry):
            out[i] = Odometry(m.header, Pose2D(m.pose.x + 1.0, m.pose.y, m.pose.yaw), m.v, m.w)
        else:
            out[i] = Imu(m.header, m.wz + 3.0, m.wz_variance)
    for i in sorted(rng.choice(len(out) - 40, len(out) // 30, replace=False), reverse=True):
        out.insert(i + int(rng.integers(5, 40)), out[i])  # late, inside or beyond the history
    return out


@pytest.mark.parametrize("fuse", [(True, True), (False, True)], ids=["pose+twist", "twist"])
def test_same_estimates_as_the_generic_formulation(fuse):
    msgs = measurements(0.2, 0.5, 12.0, seed=7) + [
        Odometry(Header(20.0, "odom"), Pose2D(5.0, 1.0, 3.1), 0.1, 0.2)  # a gap: re-init
    ]
    msgs = _messy(msgs, seed=8)
    a = OdomEKF(fuse_pose=fuse[0], fuse_twist=fuse[1])
    b = _GenericEKF(fuse_pose=fuse[0], fuse_twist=fuse[1])
    for k, m in enumerate(msgs):
        assert feed(a, [m]) == feed(b, [m])
        if k % 5 == 0:
            for t in (None, m.header.stamp + 0.07):
                sa, sb = a.state(t), b.state(t)
                assert (sa is None) == (sb is None)
                if sa is None:
                    continue
                assert (sa.pose.x, sa.pose.y, sa.v, sa.w, sa.stamp) == pytest.approx(
                    (sb.pose.x, sb.pose.y, sb.v, sb.w, sb.stamp), abs=1e-12
                )
                assert abs(_wrap(sa.pose.yaw - sb.pose.yaw)) < 1e-12
                assert np.allclose(sa.cov, sb.cov, rtol=1e-9, atol=1e-15)
    assert a.counters == b.counters
    c = a.counters
    assert c.reordered and c.duplicate and c.late and c.rejected and c.resets >= 2


def test_zero_step_predict_is_identity_and_does_not_alias():
    ekf = OdomEKF()
    feed(ekf, [m for m in measurements(0.2, 0.3, 1.0, seed=9) if isinstance(m, Odometry)])
    x, P, _ = ekf._posterior()
    x0, P0 = x.copy(), P.copy()
    xp, Pp = ekf._predicted(x, P, 0.0)
    assert np.array_equal(xp, x0) and np.array_equal(Pp, P0)
    assert ekf.update_imu(Imu(Header(ekf.stamp, "imu_link"), 0.31, 1e-4))  # same stamp: dt 0
    assert np.array_equal(x, x0) and np.array_equal(P, P0)  # the earlier posterior is intact


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6])
def test_small_inv_matches_numpy_and_refuses_singular(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    S = A @ A.T + 0.1 * np.eye(n)
    assert np.allclose(ekf_mod.small_inv(S), np.linalg.inv(S), rtol=1e-10, atol=1e-12)
    for bad in (np.zeros((n, n)), np.full((n, n), np.nan)):
        with pytest.raises(np.linalg.LinAlgError):
            ekf_mod.small_inv(bad)


@pytest.mark.parametrize("j,z", [(ekf_mod.W, 0.4), (ekf_mod.YAW, -3.1), (ekf_mod.X, 9.0)])
def test_scalar_update_is_the_generic_update(j, z):
    """The closed-form one-entry update (the IMU's path) against filterpy's generic one, for a
    yaw measurement across the +-pi seam and for one the gate refuses (x 9 m off)."""
    a, b = OdomEKF(), _GenericEKF()
    msgs = [m for m in measurements(0.2, 0.5, 1.0, seed=3) if isinstance(m, Odometry)]
    feed(a, msgs)
    feed(b, msgs)
    x, P, t0 = a._posterior()
    x = x.copy()
    x[ekf_mod.YAW] = 3.1  # near the seam: a measurement of -3.1 is 0.08 rad away
    for dt in (0.0, 0.03):
        ea = ekf_mod._Entry(t0 + dt, "test", np.array([z]), np.array([[1e-3]]), (j,))
        eb = ekf_mod._Entry(t0 + dt, "test", np.array([z]), np.array([[1e-3]]), (j,))
        ok_a, ok_b = a._apply(ea, x, P, t0), b._apply(eb, x, P, t0)
        assert ok_a == ok_b == (j != ekf_mod.X)
        assert a._last_was_gated == b._last_was_gated == (j == ekf_mod.X)
        if ok_a:
            assert np.allclose(ea.x, eb.x, rtol=0, atol=1e-12)
            assert np.allclose(ea.P, eb.P, rtol=1e-9, atol=1e-15)
            assert np.array_equal(ea.P, ea.P.T)  # symmetric bit for bit


def test_motion_kernel_is_the_unicycle_linearisation():
    """The compiled prediction terms against the numpy expressions: F's Jacobian entries,
    Q = G diag(qa, qw) G' + diffusion, and F x + u equal to the exact unicycle mean."""
    from ugv_stack.perception.ekf import _QA, _QW, POSE_DIFFUSION, _motion

    rng = np.random.default_rng(8)
    for _ in range(50):
        x = rng.uniform([-5, -5, -3.2, -0.3, -2.0], [5, 5, 3.2, 0.3, 2.0])
        dt = float(rng.uniform(0.001, 1.0))
        F = np.eye(5)
        Q, u = _motion(x, dt, F, _QA, _QW, POSE_DIFFUSION)
        yaw, v, w = x[2], x[3], x[4]
        c, s = math.cos(yaw), math.sin(yaw)
        J = np.eye(5)
        J[0, 2], J[0, 3], J[1, 2], J[1, 3], J[2, 4] = -v * s * dt, c * dt, v * c * dt, s * dt, dt
        G = np.array(
            [[dt * dt / 2 * c, 0], [dt * dt / 2 * s, 0], [0, dt * dt / 2], [dt, 0], [0, dt]]
        )
        want_Q = G @ np.diag([_QA, _QW]) @ G.T + np.diag([1, 1, 1, 0, 0]) * POSE_DIFFUSION * dt
        mean = [x[0] + v * c * dt, x[1] + v * s * dt, yaw + w * dt, v, w]
        np.testing.assert_array_equal(F, J)
        np.testing.assert_allclose(Q, want_Q, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose((F @ x.reshape(5, 1) + u).ravel(), mean, rtol=0, atol=1e-12)


def test_measurement_and_gate_kernels_equal_their_numpy_forms():
    """The generic update's helpers: z with its yaw moved to within pi of the prior (across the
    seam too), the Mahalanobis distance y' S^-1 y and the symmetrised posterior."""
    from ugv_stack.perception.ekf import _LAYOUTS, _gate_and_symmetrise, _unwrapped, small_inv

    rng = np.random.default_rng(11)
    for idx in _LAYOUTS:
        sel, _, yaw_row, _ = _LAYOUTS[idx]
        for _ in range(20):
            x = rng.uniform(-4, 4, 5)
            x[ekf_mod.YAW] = rng.choice([3.1, -3.1, 0.3])
            z = x[sel] + rng.normal(0, 0.05, len(sel))
            if yaw_row >= 0:
                z[yaw_row] = -z[yaw_row] if abs(z[yaw_row]) > 3 else z[yaw_row]
            res = z - x[sel]
            if yaw_row >= 0:
                res[yaw_row] = (res[yaw_row] + math.pi) % (2 * math.pi) - math.pi
            got = _unwrapped(x, sel, z, yaw_row)
            np.testing.assert_allclose(got.ravel(), x[sel] + res, rtol=0, atol=1e-12)
            if yaw_row >= 0:
                assert abs(got[yaw_row, 0] - x[ekf_mod.YAW]) <= math.pi + 1e-12
            A = rng.normal(size=(len(sel), len(sel)))
            SI = small_inv(A @ A.T + 0.1 * np.eye(len(sel)))
            P = rng.normal(size=(5, 5))
            d2, Ps = _gate_and_symmetrise(got - x[sel].reshape(-1, 1), SI, P)
            y = got - x[sel].reshape(-1, 1)
            assert d2 == pytest.approx(float((y.T @ SI @ y)[0, 0]), rel=1e-12, abs=1e-15)
            np.testing.assert_array_equal(Ps, 0.5 * (P + P.T))

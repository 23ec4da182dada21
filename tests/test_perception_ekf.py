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

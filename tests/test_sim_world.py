"""FarmWorld: deterministic physics, driven wheels with slip, sensors, separate clients."""

import math

import numpy as np
from sim_fixtures import ARENA

from sim.randomization import DomainRandomization
from sim.world import FarmWorld
from ugv_stack.messages import Pose2D

PATTERN = [(0.22, 0.0)] * 15 + [(0.15, 2.0)] * 10 + [(0.22, -1.5)] * 15
START = Pose2D(2.5, 1.2, 0.3)


def _drive(world, pattern=PATTERN, start=START):
    world.reset(start)
    poses, odom = [], []
    for v, w in pattern:
        world.step(v, w, 0.1)
        p, o = world.true_pose(), world.odometry(world.time).pose
        poses.append((p.x, p.y, p.yaw))
        odom.append((o.x, o.y, o.yaw))
    return np.array(poses), np.array(odom)


def test_same_seed_same_commands_bit_identical():
    with (
        FarmWorld(ARENA, seed=3, mode="dynamic") as a,
        FarmWorld(ARENA, seed=3, mode="dynamic") as b,
    ):
        pa, oa = _drive(a)
        pb_, ob = _drive(b)
        np.testing.assert_array_equal(pa, pb_)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(a.scan(1.0).ranges, b.scan(1.0).ranges)
        again, _ = _drive(a)  # after history: a rebuilt engine, same result
        np.testing.assert_array_equal(pa, again)


def test_worlds_are_independent_clients():
    with FarmWorld(ARENA, seed=0) as a, FarmWorld(ARENA, seed=0) as b:
        a.reset(Pose2D(2.5, 1.2, 0.0))
        b.reset(Pose2D(2.5, 1.2, 0.0))
        for _ in range(10):
            a.step(0.22, 0.0)
        assert a.true_pose().x > 2.6 and abs(b.true_pose().x - 2.5) < 1e-6


def test_speed_limits_and_tracking():
    with FarmWorld(ARENA, seed=0) as w:
        w.reset(Pose2D(1.5, 2.0, 0.0))
        for _ in range(15):
            w.step(5.0, 0.0)  # clamped to 0.22 m/s
        v, yaw_rate = w.true_twist()
        assert 0.215 < v < 0.225 and abs(yaw_rate) < 0.01
        w.reset(Pose2D(2.5, 2.0, 0.0))
        for _ in range(10):
            w.step(0.0, 10.0)  # clamped to 2.84 rad/s
        assert abs(w.true_twist()[1] - 2.84) < 0.05


def test_slip_shows_as_odometry_drift():
    def drift(friction):
        dr = DomainRandomization(None, None, None, (friction, friction), None, None)
        with FarmWorld(ARENA, seed=0, odom_noise=0.0, randomize=dr) as w:
            pattern = [(0.22, 2.84), (0.22, -2.84)] * 10 + [(0.22, 0.0)] * 10
            p, o = _drive(w, pattern, Pose2D(3.0, 2.0, 0.0))
        return float(np.hypot(*(p[-1, :2] - o[-1, :2]))) + abs(
            math.remainder(p[-1, 2] - o[-1, 2], 2 * math.pi)
        )

    grippy, slippery = drift(1.0), drift(0.05)
    assert slippery > 3 * grippy and slippery > 0.05


def test_imu_noise_and_odometry_covariance():
    with FarmWorld(ARENA, seed=0, imu_noise=0.01) as w:
        w.reset(Pose2D(2.5, 2.0, 0.0))
        rates = [w.imu(0.0).wz for _ in range(400)]
        assert 0.007 < np.std(rates) < 0.013 and abs(np.mean(rates)) < 0.003
        o = w.odometry(0.0)
        assert o.pose_covariance.shape == (3, 3) and np.all(np.diag(o.pose_covariance) > 0)


def test_uneven_ground_drives():
    with FarmWorld(ARENA, seed=2, uneven_ground=True) as w:
        w.reset(Pose2D(1.5, 2.0, 0.0))
        for _ in range(30):
            w.step(0.22, 0.0)
        p = w.true_pose()
        assert 0.4 < p.x - 1.5 < 0.7 and abs(p.y - 2.0) < 0.1 and w.contacts == []

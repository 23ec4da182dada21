"""The SIL bridge speaks messages at the robot's rates with increasing ROS stamps."""

import math

import numpy as np
import pytest
from sim_fixtures import ARENA

from ugv_stack.bridge.sim import PurePursuit, SimRobot
from ugv_stack.messages import Imu, Odometry, Pose2D, Scan, Twist

T0 = 1.7e9


@pytest.fixture
def robot():
    r = SimRobot(ARENA, seed=0, mode="dynamic", t0=T0)
    r.reset(Pose2D(2.5, 1.0, 0.0))
    yield r
    r.close()


def test_rates_and_monotonic_stamps(robot):
    msgs = robot.advance(2.0)
    scans = [m for m in msgs if isinstance(m, Scan)]
    odom = [m for m in msgs if isinstance(m, Odometry)]
    imu = [m for m in msgs if isinstance(m, Imu)]
    assert (len(scans), len(odom), len(imu)) == (10, 40, 40)  # 5 Hz, 20 Hz, 20 Hz over 2 s
    stamps = [m.header.stamp for m in msgs]
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    for group, period in ((scans, 0.2), (odom, 0.05), (imu, 0.05)):
        s = np.array([m.header.stamp for m in group]) - T0
        assert np.all(np.diff(s) > 0)
        np.testing.assert_allclose(np.diff(s), period, atol=1e-6)
    assert abs(scans[0].header.stamp - (T0 + 0.2)) < 1e-6
    assert odom[0].header.frame_id == "odom" and odom[0].child_frame_id == "base_footprint"
    more = robot.advance(0.5)
    assert min(m.header.stamp for m in more) > stamps[-1]
    assert abs(robot.now - (T0 + 2.5)) < 1e-6


def test_command_is_held_and_odometry_follows_truth(robot):
    robot.send(Twist(0.2, 0.0))
    msgs = robot.advance(3.0)
    truth = robot.truth()
    assert set(truth) >= {"pose", "twist", "people", "contacts", "time"}
    moved = truth["pose"].x - 2.5
    assert 0.5 < moved < 0.62  # about 0.2 m/s for 3 s, less the acceleration
    odom = [m for m in msgs if isinstance(m, Odometry)][-1]
    assert math.hypot(odom.pose.x - truth["pose"].x, odom.pose.y - truth["pose"].y) < 0.03
    assert abs(odom.v - 0.2) < 0.01
    robot.send(Twist(float("nan"), 1.0))  # a malformed command stops the base
    robot.advance(1.0)
    assert abs(robot.truth()["twist"][0]) < 0.01


def test_advance_needs_whole_bridge_steps(robot):
    with pytest.raises(ValueError, match="multiple of 0.05"):
        robot.advance(0.03)
    assert robot.advance(0.0) == []


def test_pure_pursuit_on_odometry_reaches_a_goal():
    path = np.array([[1.8, 1.0], [2.5, 1.0], [3.0, 1.6], [3.0, 2.4]])
    with SimRobot(ARENA, seed=1, mode="static") as r:
        r.reset(Pose2D(1.8, 1.0, 0.0))
        pp, pose, scan = PurePursuit(path), Pose2D(1.8, 1.0, 0.0), None
        for _ in range(300):
            r.send(pp.command(pose, scan))
            for m in r.advance(0.1):
                if isinstance(m, Odometry):
                    pose = m.pose
                elif isinstance(m, Scan):
                    scan = m
            if pp.done:
                break
        p = r.truth()["pose"]
        assert pp.done and math.hypot(p.x - 3.0, p.y - 2.4) < 0.15
        assert r.truth()["contacts"] == []

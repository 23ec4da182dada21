"""The onboard runtime driving a ROS 2 robot over the rmw_zenoh wire format, end to end.

The robot is the pybullet TurtleBot3 behind rmw_zenoh topics (``sim.ros_robot``), in real time on
loopback; its odometry starts at (0, 0, 0) where it stands, as a booted robot's does. The
onboard side is :class:`RosSession` with :class:`RmwZenohBridge` in its own zenoh session.
"""

from __future__ import annotations

import math
import time

import pytest

from ugv_stack.bridge.link_process import free_port
from ugv_stack.bridge.rmw_zenoh import RmwZenohBridge
from ugv_stack.bridge.ros_robot import RosSession, map_from_odom
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.policy.onnx_runner import OnnxPolicy

START = Pose2D(1.1, 2.0, 0.0)  # the demo's start, in the lane between rows 1 and 3


def test_map_from_odom_puts_the_odometry_pose_at_the_start():
    odom = Pose2D(0.7, -0.3, 1.2)
    m = map_from_odom(START, odom)
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    assert m.x + c * odom.x - s * odom.y == pytest.approx(START.x)
    assert m.y + s * odom.x + c * odom.y == pytest.approx(START.y)
    assert math.remainder(m.yaw + odom.yaw - START.yaw, 2 * math.pi) == pytest.approx(0.0)


def test_a_goal_is_sprayed_on_a_ros_robot_reached_only_through_rmw_zenoh():
    from sim.ros_robot import SimRosRobot

    fm = load_field(DEMO_FIELD)
    port = free_port()
    robot_session = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    onboard_session = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    robot = SimRosRobot(robot_session, fm, start=START, mode="static").start()
    bridge = RmwZenohBridge(onboard_session)
    try:
        session = RosSession(fm, OnnxPolicy(), bridge, start=START)
        goal = Goal("g-ros-1", 2.1, 2.0, crop_id="R1-P3")
        deadline = time.monotonic() + 10.0
        while not session.anchored and time.monotonic() < deadline:  # discovery, first odom
            session.step()
            time.sleep(0.1)
        assert session.anchored, "no odometry arrived over rmw_zenoh"
        statuses = session.set_goal(goal)
        assert [s.state for s in statuses] == ["active"]
        outcome = None
        deadline = time.monotonic() + 30.0
        while outcome is None and time.monotonic() < deadline:
            t = time.monotonic()
            _, _, outcome = session.step()
            time.sleep(max(0.0, 0.1 - (time.monotonic() - t)))
        assert robot.error is None
        assert outcome == "sprayed"
        truth = robot.truth()["pose"]
        assert math.hypot(truth.x - goal.x, truth.y - goal.y) < 0.2  # where it really is
        assert truth.x > START.x + 0.8  # it drove there on the commands it was sent
        res = session.result()
        assert res.goals[0].outcome == "sprayed" and res.goals[0].path_m > 0.8
        c = bridge.counters
        assert c.received.get("/scan", 0) > 5 and c.received.get("/odom", 0) > 20
        assert c.received.get("/imu", 0) > 20 and not c.malformed and not c.lost
        assert robot.commands >= session.ticks - 5 and robot.bad_commands == 0
    finally:
        bridge.close()
        robot.stop()
        onboard_session.close()
        robot_session.close()

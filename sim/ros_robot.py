"""The simulated TurtleBot3 as a ROS 2 robot on rmw_zenoh: a stand-in for turtlebot3_node.

:class:`SimRosRobot` runs :class:`~ugv_stack.bridge.sim.SimRobot` in real time on a thread and
speaks what a Jazzy TurtleBot3 with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` speaks: /scan (5 Hz),
/odom and /imu (20 Hz) as CDR on rmw_zenoh's keys with 33-byte attachments, stamped with wall
time, and it drives with the last /cmd_vel (TwistStamped, or Twist). Its odometry starts at
(0, 0, 0) where the robot stands, as a real robot's does at boot, so the onboard side has to
anchor ``map -> odom`` itself. Ground truth stays available through :meth:`SimRosRobot.truth`.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from dataclasses import replace

from ugv_stack.bridge.rmw_zenoh import (
    CMD_TOPIC,
    GID_LEN,
    ROBOT_TOPICS,
    RosCodec,
    TopicSpec,
    attachment,
    declare_graph,
    topic_key,
)
from ugv_stack.bridge.sim import BRIDGE_DT, SimRobot
from ugv_stack.field import FieldMap
from ugv_stack.messages import Header, Odometry, Pose2D, Twist


def _in_boot_frame(m: Odometry, boot: Pose2D) -> Odometry:
    """``m`` (field frame) re-expressed in the odometry frame of a robot that booted at ``boot``."""
    c, s = math.cos(boot.yaw), math.sin(boot.yaw)
    dx, dy = m.pose.x - boot.x, m.pose.y - boot.y
    yaw = m.pose.yaw - boot.yaw
    pose = Pose2D(c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(yaw), math.cos(yaw)))
    return Odometry(
        m.header, pose, m.v, m.w, m.child_frame_id, m.pose_covariance, m.twist_covariance
    )


class SimRosRobot:
    """The pybullet robot behind rmw_zenoh topics on ``session``; ``start()`` / ``stop()``."""

    def __init__(
        self,
        session,
        fm: FieldMap,
        *,
        start: Pose2D,
        seed: int = 0,
        mode: str = "static",
        domain: int = 0,
        cmd_type: str = CMD_TOPIC.msgtype,
        clock=time.time,
    ) -> None:
        self.session, self.clock, self.boot = session, clock, start
        self.robot = SimRobot(fm, seed=seed, mode=mode, t0=0.0)
        self.robot.reset(start)
        self.codec = RosCodec()
        self._pubs = {
            spec.msgtype: (
                session.declare_publisher(topic_key(domain, spec.name, spec.msgtype)),
                itertools.count(1),
                os.urandom(GID_LEN),
            )
            for spec in ROBOT_TOPICS
        }
        self.cmd_type = cmd_type
        self.commands = 0  # /cmd_vel samples that decoded
        self.last_command: tuple[float, float] | None = None  # (v, w) the robot drives with
        self.bad_commands = 0
        self._sub = session.declare_subscriber(
            topic_key(domain, CMD_TOPIC.name, cmd_type), self._on_cmd
        )
        # In the ROS graph as a TurtleBot3 is: turtlebot3_node publishes /odom and /imu and
        # subscribes to /cmd_vel, the LDS driver publishes /scan (ros2 node list, topic info).
        scan, odom, imu = ROBOT_TOPICS
        cmd = TopicSpec("/cmd_vel", cmd_type)
        self._tokens = [
            *declare_graph(
                session, domain, "", "turtlebot3_node", (("MP", odom), ("MP", imu), ("MS", cmd))
            ),
            *declare_graph(session, domain, "", "ld08_driver", (("MP", scan),), node_id=4),
        ]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.error: BaseException | None = None

    def _on_cmd(self, sample) -> None:
        try:
            cmd = self.codec.decode(self.cmd_type, sample.payload.to_bytes(), self.clock())
        except Exception:  # noqa: BLE001 - a robot ignores a command it cannot read
            self.bad_commands += 1
            return
        with self._lock:
            self.commands += 1
            self.last_command = (cmd.v, cmd.w)
            self.robot.send(Twist(cmd.v, cmd.w, cmd.stamp))

    def _publish(self, m, offset: float) -> None:
        if isinstance(m, Odometry):
            m = _in_boot_frame(m, self.boot)
        m = replace(m, header=Header(m.header.stamp + offset, m.header.frame_id))
        msgtype, raw = self.codec.encode(m)
        pub, seq, gid = self._pubs[msgtype]
        pub.put(raw, attachment=attachment(next(seq), int(self.clock() * 1e9), gid))

    def _run(self) -> None:
        t0 = self.clock()
        try:
            while not self._stop.is_set():
                with self._lock:
                    msgs = self.robot.advance(BRIDGE_DT)
                    sim_t = self.robot.world.time
                delay = t0 + sim_t - self.clock()  # published when their time has come,
                if delay > 0:  # as a sensor's are: stamps never lie in the future
                    self._stop.wait(delay)
                for m in msgs:
                    self._publish(m, t0)
        except BaseException as e:  # noqa: BLE001 - kept for the owner thread to see
            self.error = e

    def start(self) -> SimRosRobot:
        self._thread = threading.Thread(target=self._run, name="sim-ros-robot", daemon=True)
        self._thread.start()
        return self

    def truth(self) -> dict:
        with self._lock:
            return self.robot.truth()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():  # pybullet is still stepping: do not pull it away
                raise RuntimeError("the simulated robot's thread did not stop within 5 s")
        self._sub.undeclare()
        for x in (*(pub for pub, _, _ in self._pubs.values()), *self._tokens):
            x.undeclare()
        self.robot.close()

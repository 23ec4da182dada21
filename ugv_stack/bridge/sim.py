"""Software-in-the-loop: the pybullet farm as the robot, speaking only ugv-stack messages.

:class:`SimRobot` takes :class:`Twist` commands and returns LaserScan / Odometry / Imu messages
with ROS stamps (``t0`` + sim time [s]): scans at the LiDAR rate (5 Hz for the LDS-01), odometry
and IMU at 20 Hz, like turtlebot3_node. The last command is held until the next one, like a
real base. Ground truth for scoring is kept apart in :meth:`SimRobot.truth`.

:class:`PurePursuit` is a scripted path follower for ``ugv-stack sim episode --policy scripted``
and the interim demo. This module imports the simulator lazily (the ``sim`` extra).
"""

from __future__ import annotations

import math

import numpy as np

from ugv_stack.field import FieldMap
from ugv_stack.messages import Imu, Odometry, Pose2D, Scan, Twist
from ugv_stack.perception.scan import clean_scan
from ugv_stack.planning import lookahead_point

BRIDGE_DT = 0.05  # physics advance granularity [s]
ODOM_RATE_HZ = 20.0  # odometry and IMU rate [Hz]


class SimRobot:
    """The simulated TurtleBot3 Burger behind a message interface (field frame = odom at reset)."""

    def __init__(
        self,
        field: FieldMap,
        *,
        seed: int,
        mode: str = "dynamic",
        lidar=None,
        randomize=None,
        t0: float = 1.7e9,
        uneven_ground: bool = False,
        gui: bool = False,
    ) -> None:
        try:
            from sim.lidar import LDS01
            from sim.world import FarmWorld
        except ModuleNotFoundError as e:  # pragma: no cover - depends on the install
            raise ModuleNotFoundError(
                "SimRobot needs the simulator: pip install 'ugv-stack[sim]'", name=e.name
            ) from e
        self.world = FarmWorld(
            field,
            seed=seed,
            mode=mode,
            lidar=LDS01 if lidar is None else lidar,
            randomize=randomize,
            uneven_ground=uneven_ground,
            gui=gui,
        )
        self.field = field
        self.t0 = float(t0)
        self._cmd = Twist(0.0, 0.0)
        self._ticks = 0
        self._scan_period = 1.0 / self.world.lidar.config.rate_hz
        self._next_scan = self._scan_period
        self._odom_every = max(1, int(round(1.0 / (ODOM_RATE_HZ * BRIDGE_DT))))

    @property
    def now(self) -> float:
        """Current ROS time [s] (``t0`` + sim time)."""
        return self.t0 + self.world.time

    def reset(self, pose: Pose2D) -> None:
        """Put the robot at rest at ``pose``; sim time restarts at 0, the command is cleared."""
        self.world.reset(pose)
        self._cmd = Twist(0.0, 0.0)
        self._ticks = 0
        self._next_scan = self._scan_period

    def send(self, cmd: Twist) -> None:
        """Set the held velocity command; a non-finite command is treated as a stop."""
        self._cmd = cmd if cmd.is_finite() else Twist(0.0, 0.0, cmd.stamp)

    def advance(self, dt: float) -> list[Scan | Odometry | Imu]:
        """Run ``dt`` [s] (a multiple of 0.05 s); returns the messages produced, in time order."""
        n = int(round(dt / BRIDGE_DT))
        if n < 0 or abs(n * BRIDGE_DT - dt) > 1e-9:
            raise ValueError(f"advance: dt {dt} s is not a multiple of {BRIDGE_DT} s")
        out: list[Scan | Odometry | Imu] = []
        w = self.world
        for _ in range(n):
            w.step(self._cmd.v, self._cmd.w, BRIDGE_DT)
            self._ticks += 1
            stamp = self.now
            if w.time >= self._next_scan - 1e-9:
                out.append(w.scan(stamp))
                self._next_scan += self._scan_period
            if self._ticks % self._odom_every == 0:
                out.append(w.odometry(stamp))
                out.append(w.imu(stamp))
        return out

    def truth(self) -> dict:
        """Ground truth: pose, twist (v, w), people positions / velocities, contacts, time."""
        w = self.world
        return {
            "pose": w.true_pose(),
            "twist": w.true_twist(),
            "people": w.people_positions(),
            "people_velocities": w.people_velocities(),
            "contacts": list(w.contacts),
            "time": w.time,
            "stamp": self.now,
        }

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> SimRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PurePursuit:
    """Scripted path follower: a carrot ``lookahead_m`` ahead on ``path`` (n, 2) [m].

    Turns in place when the carrot is more than ``turn_in_place_rad`` off the heading, slows
    down near the end and stops (waits) while a return within ``stop_range_m`` lies in the
    front +/- 25 deg of the scan. ``done`` once within ``goal_tolerance_m`` of the path's end.
    """

    def __init__(
        self,
        path: np.ndarray,
        *,
        lookahead_m: float = 0.4,
        v_max: float = 0.22,
        w_max: float = 2.0,
        goal_tolerance_m: float = 0.08,
        turn_in_place_rad: float = 0.9,
        stop_range_m: float = 0.22,
    ) -> None:
        self.path = np.asarray(path, dtype=np.float64)
        self.lookahead_m = lookahead_m
        self.v_max, self.w_max = v_max, w_max
        self.goal_tolerance_m = goal_tolerance_m
        self.turn_in_place_rad = turn_in_place_rad
        self.stop_range_m = stop_range_m
        self._progress = 0
        self.done = False

    def command(self, pose: Pose2D, scan: Scan | None = None, stamp: float = 0.0) -> Twist:
        """The velocity command for ``pose`` (and the latest ``scan``, if any)."""
        end = self.path[-1]
        dist = math.hypot(end[0] - pose.x, end[1] - pose.y)
        if dist <= self.goal_tolerance_m:
            self.done = True
            return Twist(0.0, 0.0, stamp)
        if dist <= self.lookahead_m:
            carrot = end
        else:
            carrot, self._progress = lookahead_point(
                self.path, (pose.x, pose.y), self.lookahead_m, self._progress
            )
        alpha = math.atan2(carrot[1] - pose.y, carrot[0] - pose.x) - pose.yaw
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        if abs(alpha) > self.turn_in_place_rad:
            return Twist(0.0, math.copysign(0.6 * self.w_max, alpha), stamp)
        v = self.v_max * (1.0 - 0.6 * abs(alpha) / self.turn_in_place_rad)
        v = min(v, max(0.05, 0.8 * dist))
        if scan is not None and self._blocked(scan):
            v = 0.0
        ld = max(math.hypot(carrot[0] - pose.x, carrot[1] - pose.y), 1e-3)
        w = 2.0 * max(v, 0.08) * math.sin(alpha) / ld
        return Twist(v, max(-self.w_max, min(self.w_max, w)), stamp)

    def _blocked(self, scan: Scan) -> bool:
        c = clean_scan(scan)
        front = c.valid & ~c.free & (np.abs(c.angles) < math.radians(25))
        return bool(front.any() and np.nanmin(c.ranges[front]) < self.stop_range_m)

"""Hand-built sensor messages for the runtime tests (not a test module).

:class:`Feeder` plays a TurtleBot3 at the robot's rates without a simulator: odometry and IMU
at 20 Hz and a 360-beam LDS-01-shaped scan at 5 Hz (all +inf = open space unless ``obstacles``
are given), and it integrates the runtime's own commands as an ideal unicycle (acceleration
limited to 1 m/s^2 like the Burger) unless ``frozen``. Ticks run at 10 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ugv_stack.field import field_from_dict
from ugv_stack.messages import Header, Imu, Odometry, Pose2D, Scan
from ugv_stack.runtime import Runtime, TickOutput

T0 = 1.7e9  # ROS time of the first message [s]
DT = 0.05  # message period [s]

# 8 m x 4 m: a crop row north-south at x = 6 m, and a ring of eight stones around (3, 3) that
# encloses a pocket no robot can drive into.
RING = [
    (3.0 + 0.5 * math.cos(a), 3.0 + 0.5 * math.sin(a))
    for a in np.linspace(0.0, 2 * math.pi, 8, endpoint=False)
]
OPEN_FIELD = field_from_dict(
    {
        "name": "runtime-test",
        "size": [8.0, 4.0],
        "crop_rows": [
            {"start": [6.0, 0.8], "end": [6.0, 3.2], "plant_spacing": 0.3, "plant_radius": 0.08}
        ],
        "stones": [{"center": list(c), "radius": 0.15} for c in RING],
    }
)
START = Pose2D(1.0, 1.5, 0.0)


class FakeClock:
    """A deterministic stand-in for ``time.perf_counter``: +1 us per call."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t


def scan(stamp: float, ranges: np.ndarray | None = None, n: int = 360) -> Scan:
    """An LDS-01-shaped LaserScan (angle_min 0, +1 deg); all +inf unless ``ranges`` given."""
    inc = 2 * math.pi / n
    r = np.full(n, np.inf) if ranges is None else ranges
    return Scan(Header(stamp, "base_scan"), 0.0, inc * (n - 1), inc, 0.12, 3.5, r)


def odom(stamp: float, pose: Pose2D, v: float = 0.0, w: float = 0.0) -> Odometry:
    return Odometry(Header(stamp, "odom"), pose, v, w)


def imu(stamp: float, wz: float = 0.0) -> Imu:
    return Imu(Header(stamp, "imu_link"), wz)


@dataclass
class Feeder:
    """Drives a :class:`Runtime` with messages; ``pose`` is the odometry pose (odom = field)."""

    rt: Runtime
    pose: Pose2D = START
    frozen: bool = False  # wheels spin, robot stays (odometry keeps reporting ``pose``)
    odometry: bool = True
    scans: bool = True
    scan_ranges: np.ndarray | None = None
    t: float = T0
    v: float = 0.0
    w: float = 0.0
    steps: int = 0
    outputs: list[TickOutput] = field(default_factory=list)

    def messages(self, cmd_v: float, cmd_w: float) -> list:
        """Advance one message period under the command; returns the messages produced."""
        out = []
        if not self.frozen:
            dv = min(max(cmd_v - self.v, -DT), DT)  # 1 m/s^2
            self.v += dv
            self.w = cmd_w
            yaw = self.pose.yaw + self.w * DT
            self.pose = Pose2D(
                self.pose.x + self.v * math.cos(yaw) * DT,
                self.pose.y + self.v * math.sin(yaw) * DT,
                math.atan2(math.sin(yaw), math.cos(yaw)),
            )
        self.steps += 1
        self.t += DT  # accumulated, as a simulator clock is: stamps carry rounding
        v, w = (0.0, 0.0) if self.frozen else (self.v, self.w)
        if self.odometry:
            out += [odom(self.t, self.pose, v, w), imu(self.t, w)]
        if self.scans and self.steps % 4 == 0:
            out.append(scan(self.t, self.scan_ranges))
        return out

    def warmup(self, seconds: float = 0.5) -> None:
        for _ in range(int(round(seconds / DT))):
            for m in self.messages(0.0, 0.0):
                self.rt.handle(m)

    def tick(self) -> TickOutput:
        """One 10 Hz control period: two message periods under the last command, then a tick."""
        last = self.outputs[-1].cmd if self.outputs else None
        cv, cw = (last.v, last.w) if last is not None else (0.0, 0.0)
        for _ in range(2):
            for m in self.messages(cv, cw):
                self.rt.handle(m)
        out = self.rt.tick(self.t)
        self.outputs.append(out)
        return out

    def run(self, seconds: float, until=None) -> list[TickOutput]:
        """Tick for up to ``seconds``; stops early when ``until(out)`` is true."""
        res = []
        for _ in range(int(round(seconds * 10))):
            out = self.tick()
            res.append(out)
            if until is not None and until(out):
                break
        return res

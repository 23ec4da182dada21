"""Plain message dataclasses, in ROS units and frames (REP-103 / REP-105).

Everything inside ugv-stack speaks these; only ``ugv_stack.bridge`` knows wire formats.
Units: metres, seconds, radians, m/s, rad/s. Frames: ``odom`` (world-fixed, x east / y north in
the field frame for the simulator), ``base_footprint`` (x forward, y left, z up), ``base_scan``.
Stamps are float seconds (``sec + nanosec * 1e-9`` on the wire).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Header:
    """ROS std_msgs/Header: ``stamp`` [s], ``frame_id``."""

    stamp: float
    frame_id: str = ""


@dataclass(frozen=True)
class Scan:
    """sensor_msgs/LaserScan.

    ``ranges`` [m] follow REP-117: +inf no return within range, -inf too close, NaN invalid.
    Beam ``i`` points at ``angle_min + i * angle_increment`` [rad] in ``header.frame_id``
    (counter-clockwise positive; the increment may be negative).
    """

    header: Header
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    time_increment: float = 0.0
    scan_time: float = 0.0
    intensities: np.ndarray | None = None

    @property
    def angles(self) -> np.ndarray:
        """Beam angles [rad] in the scan frame."""
        n = len(self.ranges)
        return self.angle_min + self.angle_increment * np.arange(n, dtype=np.float64)


@dataclass(frozen=True)
class Pose2D:
    """Planar pose: ``x``, ``y`` [m], ``yaw`` [rad] counter-clockwise from +x."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Odometry:
    """nav_msgs/Odometry reduced to the plane.

    Pose of ``child_frame_id`` (base_footprint) in ``header.frame_id`` (odom); twist in the child
    frame: ``v`` forward [m/s], ``w`` yaw rate [rad/s]. Covariances are 3x3 over (x, y, yaw)
    and (v, -, w) where given.
    """

    header: Header
    pose: Pose2D
    v: float
    w: float
    child_frame_id: str = "base_footprint"
    pose_covariance: np.ndarray | None = None
    twist_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class Imu:
    """sensor_msgs/Imu reduced to what the planar EKF uses: yaw rate ``wz`` [rad/s] (ENU)."""

    header: Header
    wz: float
    wz_variance: float = 1e-4
    ax: float = 0.0
    ay: float = 0.0


@dataclass(frozen=True)
class Twist:
    """geometry_msgs/TwistStamped in base_footprint: ``v`` [m/s], ``w`` [rad/s]."""

    v: float
    w: float
    stamp: float = 0.0

    def is_finite(self) -> bool:
        return math.isfinite(self.v) and math.isfinite(self.w)


STOP = Twist(0.0, 0.0)


@dataclass(frozen=True)
class Goal:
    """A diseased plant to spray: spray point ``x``, ``y`` [m] in the field frame.

    ``goal_id`` is the idempotency key (a UUID string); ``crop_id`` names the plant.
    """

    goal_id: str
    x: float
    y: float
    crop_id: str = ""
    priority: int = 0
    disease: str = ""
    confidence: float = 1.0
    created_at: float = 0.0
    expires_at: float | None = None
    extra: dict = field(default_factory=dict)


GOAL_STATES = ("queued", "active", "reached", "sprayed", "failed", "cancelled", "expired")


@dataclass(frozen=True)
class GoalStatus:
    """A goal's state change; ``state`` is one of :data:`GOAL_STATES`."""

    goal_id: str
    state: str
    stamp: float
    reason: str = ""

    def __post_init__(self) -> None:
        if self.state not in GOAL_STATES:
            raise ValueError(f"unknown goal state {self.state!r}; expected one of {GOAL_STATES}")

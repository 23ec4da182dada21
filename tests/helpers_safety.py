"""Shared helpers for the safety and perception tests: ray-cast scans and ready-made inputs."""

from __future__ import annotations

import math

import numpy as np

from ugv_stack.messages import Header, Pose2D, Scan
from ugv_stack.perception.ekf import EstimatedState
from ugv_stack.perception.scan import clean_scan, scan_sectors
from ugv_stack.safety.supervisor import SafetyInputs

ORIGIN = Pose2D(0.0, 0.0, 0.0)


def raycast(
    circles,
    pose: Pose2D = ORIGIN,
    *,
    n: int = 360,
    angle_min: float = -math.pi,
    range_min: float = 0.12,
    range_max: float = 3.5,
    stamp: float = 0.0,
) -> Scan:
    """A LaserScan seen from ``pose`` of circles (x, y, r) [m] in the world; +inf where free."""
    inc = 2 * math.pi / n
    ang = angle_min + inc * np.arange(n) + pose.yaw
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    ranges = np.full(n, np.inf)
    for cx, cy, r in circles:
        oc = np.array([cx - pose.x, cy - pose.y])
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        hit = disc >= 0
        t = np.where(hit, b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        t = np.where(t > 0, t, np.inf)
        ranges = np.minimum(ranges, t)
    ranges = np.where(ranges > range_max, np.inf, ranges)
    return Scan(
        Header(stamp, "base_scan"),
        angle_min,
        angle_min + inc * (n - 1),
        inc,
        range_min,
        range_max,
        ranges,
    )


def state(pose: Pose2D = ORIGIN, stamp: float = 0.0, v=0.0, w=0.0):
    return EstimatedState(pose, v, w, np.eye(5) * 1e-4, stamp)


def inputs(
    scan: Scan | None = None,
    *,
    now: float = 10.0,
    pose: Pose2D = ORIGIN,
    people=(),
    goal=None,
    scan_age: float = 0.05,
    odom_age: float = 0.02,
    cmd_age: float = 0.0,
    loop: float = 0.005,
) -> SafetyInputs:
    """Fresh, valid inputs at ``now`` [s]: an empty field of view unless ``scan`` is given."""
    if scan is None:
        scan = raycast([])
    clean = clean_scan(scan)
    return SafetyInputs(
        state=state(pose, now),
        clean=clean,
        sectors=scan_sectors(clean),
        scan_stamp=now - scan_age,
        people=tuple(people),
        odom_stamp=now - odom_age,
        goal=goal,
        loop_duration=loop,
        cmd_new=True,
        cmd_stamp=now - cmd_age,
    )

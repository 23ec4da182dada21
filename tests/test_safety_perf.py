"""Per-call cost of ``SafetySupervisor.decide``: 360-beam scan, ~100 plants nearby, 2 people.

Run with ``-s`` to see the figures. The bound asserted (2 ms median) is loose on purpose: the
target is < 300 us, but this machine is shared; it only catches an order-of-magnitude slip.
"""

from __future__ import annotations

import time

import numpy as np
from helpers_safety import inputs, raycast

from ugv_stack.field import CropRow, FieldMap
from ugv_stack.messages import Pose2D, Twist
from ugv_stack.perception.tracker import Track
from ugv_stack.safety.supervisor import SafetySupervisor


def dense_field() -> FieldMap:
    """Rows 0.5 m apart, a plant every 0.2 m: about 100 plants within 2 m of the robot."""
    rows = [CropRow((1.0, y), (7.0, y), 0.2, 0.05) for y in np.arange(1.0, 7.01, 0.5)]
    return FieldMap("dense", (8.0, 8.0), rows)


def test_decide_cost_dense_field():
    fm = dense_field()
    pose = Pose2D(4.0, 3.75, 0.0)  # in a lane between the rows at 3.5 and 4.0
    near = int((np.hypot(*(fm.plants - (pose.x, pose.y)).T) < 2.0).sum())
    assert 80 <= near <= 140
    scan = raycast([(x, y, r) for (x, y), r in zip(fm.plants, fm.plant_radii, strict=True)], pose)
    assert len(scan.ranges) == 360
    people = [
        Track(1, np.array([6.0, 3.75]), np.array([-0.8, 0.0]), np.eye(4) * 0.01, True, 2, 10, 9),
        Track(2, np.array([2.0, 6.0]), np.array([0.0, -1.0]), np.eye(4) * 0.01, True, 2, 10, 9),
    ]
    inp = inputs(scan, pose=pose, people=people, goal=(5.0, 3.75))
    sv = SafetySupervisor(field=fm)
    figures = {}
    for cmd in (Twist(0.22, 0.0), Twist(0.15, 1.0), Twist(0.0, 2.0)):
        sv.decide(cmd, inp, 10.0)
        n = 300
        t = []
        for _ in range(n):
            t0 = time.perf_counter()
            sv.decide(cmd, inp, 10.0)
            t.append(time.perf_counter() - t0)
        p50, p99 = np.percentile(t, 50) * 1e6, np.percentile(t, 99) * 1e6
        figures[(cmd.v, cmd.w)] = (p50, p99)
        print(f"\ndecide v={cmd.v} w={cmd.w}: p50 {p50:.0f} us, p99 {p99:.0f} us ({near} plants)")
        assert p50 < 2000

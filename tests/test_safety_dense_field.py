"""``SafetySupervisor.decide`` at full load: a 360-beam scan, about 100 plants within 2 m, two
tracked people. Its cost is measured by ``ugv-stack bench runtime`` (the ``shield_us`` stage),
not here; this checks the decisions at that load."""

from __future__ import annotations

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
    # Track 1 walks down the lane at the robot: any motion is a person stop.
    for cmd in (Twist(0.22, 0.0), Twist(0.05, 0.0), Twist(0.0, 2.0)):
        d = sv.decide(cmd, inp, 10.0)
        assert d.rule == "person" and (d.twist.v, d.twist.w) == (0.0, 0.0), d
    # A fresh supervisor without people: full speed along the lane is let through; a turn
    # towards the row 0.25 m away is scaled down, never sped up; repeated calls agree.
    clear = inputs(scan, pose=pose, people=[], goal=(5.0, 3.75))
    for cmd in (Twist(0.22, 0.0), Twist(0.15, 1.0), Twist(0.0, 2.0)):
        first = SafetySupervisor(field=fm).decide(cmd, clear, 10.0)
        sv2 = SafetySupervisor(field=fm)
        again = [sv2.decide(cmd, clear, 10.0) for _ in range(3)]
        assert all(
            (a.twist.v, a.twist.w, a.rule) == (first.twist.v, first.twist.w, first.rule)
            for a in again
        )
        assert 0.0 <= first.twist.v <= cmd.v + 1e-12 and abs(first.twist.w) <= abs(cmd.w) + 1e-12
        if cmd.w == 0.0:
            assert first.rule == "none" and first.twist.v == cmd.v, first
        if cmd.v > 0 and cmd.w != 0.0:
            assert first.scale < 1.0 and first.rule in ("crop", "slowdown", "approach"), first

"""Footprint, arc and stopping-distance geometry against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ugv_stack.safety.geometry import (
    Footprint,
    arc_points,
    arc_poses,
    sample_times,
    stopping_distance,
)


@pytest.mark.parametrize("v,w", [(0.22, 0.0), (0.2, 1.3), (-0.1, -2.8), (0.0, 2.0)])
def test_arc_poses_match_fine_euler_integration(v, w):
    pose = (1.0, -2.0, 0.7)
    t = np.array([0.0, 0.5, 1.5])
    exact = arc_poses(pose, v, w, t)
    dt = 1e-5
    x, y, th = pose
    euler = []
    for k in range(int(round(1.5 / dt)) + 1):
        if any(abs(k * dt - ti) < dt / 2 for ti in t):
            euler.append((x, y, th))
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
    assert exact == pytest.approx(np.array(euler), abs=1e-4)


def test_stopping_distance_formula():
    # S = v t_r + v^2 / (2 a) + margin; symmetric in the sign of v.
    assert stopping_distance(0.22, 0.25, 1.0, 0.05) == pytest.approx(0.055 + 0.0242 + 0.05)
    assert stopping_distance(-0.22, 0.25, 1.0, 0.05) == stopping_distance(0.22, 0.25, 1.0, 0.05)
    assert stopping_distance(0.0, 0.25, 1.0, 0.05) == 0.05


def test_circle_and_box_distances():
    circle = Footprint("circle", radius=0.1)
    d = circle.distance([(0, 0, 0)], [(0.5, 0.0), (0.0, 0.05)], [0.1, 0.0])
    assert d[0] == pytest.approx([0.3, -0.05])
    box = Footprint("box", length=0.2, width=0.1, x_offset=0.0)
    pts = [(0.3, 0.0), (0.0, 0.25), (0.2, 0.15), (0.0, 0.0)]
    d = box.distance([(0, 0, 0)], pts)[0]
    assert d == pytest.approx([0.2, 0.2, math.hypot(0.1, 0.1), -0.05])
    # Rotating the box by 90 deg swaps its axes.
    d90 = box.distance([(0, 0, math.pi / 2)], [(0.3, 0.0)])[0]
    assert d90 == pytest.approx([0.25])
    assert Footprint.burger_box().bounding_radius == pytest.approx(math.hypot(0.102, 0.089))
    with pytest.raises(ValueError, match="radius"):
        Footprint("circle", radius=-1.0)


def test_sample_times_bound_the_step():
    t = sample_times(0.22, 2.84, 1.5, 0.02, 0.15)
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.5)
    step = np.diff(t).max()
    assert 0.22 * step <= 0.02 + 1e-12 and 2.84 * step <= 0.15 + 1e-12


def test_arc_points_are_arc_poses_for_many_commands():
    """The vectorised arcs give the very same numbers as arc_poses, straight lines included."""
    pose = (0.4, -1.2, 2.5)
    times = np.arange(0, 31) * 0.1
    cmds = [(v, w) for v in (0.22, 0.0, -0.15, 0.07) for w in (0.0, 5e-7, -1.0, 2.84, 0.3)]
    pts = arc_points(pose, cmds, times)
    assert pts.shape == (len(cmds), len(times), 2)
    for (v, w), got in zip(cmds, pts, strict=True):
        np.testing.assert_array_equal(got, arc_poses(pose, v, w, times)[:, :2])

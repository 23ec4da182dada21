"""Footprint, arc and stopping-distance geometry against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ugv_stack.safety.geometry import (
    Footprint,
    arc_gaps,
    arc_points,
    arc_poses,
    ladder_clearance,
    sample_times,
    stopping_distance,
    sweep_contacts,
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


def _numpy_distance(fp: Footprint, poses, centers, radii):
    """Footprint.distance written with numpy broadcasting (its form before the kernel)."""
    dx = centers[None, :, 0] - poses[:, None, 0]
    dy = centers[None, :, 1] - poses[:, None, 1]
    if fp.kind == "circle":
        return np.hypot(dx, dy) - fp.radius - radii
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    lx = c * dx + s * dy - fp.x_offset
    ly = -s * dx + c * dy
    qx, qy = np.abs(lx) - fp.length / 2, np.abs(ly) - fp.width / 2
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0) - radii


@pytest.mark.parametrize("fp", [Footprint(), Footprint.burger_box()], ids=["circle", "box"])
def test_compiled_distance_equals_the_numpy_form(fp):
    rng = np.random.default_rng(2)
    for _ in range(30):
        poses = rng.uniform([-2, -2, -4], [2, 2, 4], (int(rng.integers(1, 30)), 3))
        centers = rng.uniform(-2.5, 2.5, (int(rng.integers(0, 40)), 2))
        radii = rng.uniform(0, 0.3, len(centers))
        for r in (radii, 0.0, 0.12):
            np.testing.assert_allclose(
                fp.distance(poses, centers, r),
                _numpy_distance(fp, poses, centers, r),
                rtol=0,
                atol=1e-12,
            )
    assert fp.distance(np.zeros(3), np.zeros((0, 2))).shape == (1, 0)


def test_arc_gaps_are_the_smallest_distance_along_each_arc():
    """Against arc_points and numpy's hypot over (M, T, K); NaN centres count as -inf."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        pose = tuple(rng.uniform([-1, -1, -3], [1, 1, 3]))
        cmds = np.column_stack([rng.uniform(-0.2, 0.3, 12), rng.uniform(-2, 2, 12)])
        cmds[0] = (0.2, 0.0)  # straight
        cmds[1] = (0.0, 0.0)  # standing
        k = int(rng.integers(1, 20))
        times = 0.1 * np.arange(k)
        q = rng.uniform(-3, 3, (int(rng.integers(1, 6)), k + 5, 2))
        reach = rng.uniform(0.2, 1.0, q.shape[:2])
        q[0, k // 2, 0] = np.nan if rng.random() < 0.3 else q[0, k // 2, 0]
        xy = arc_points(pose, cmds, times)  # (M, K, 2)
        d = (
            np.hypot(xy[:, None, :, 0] - q[None, :, :k, 0], xy[:, None, :, 1] - q[None, :, :k, 1])
            - reach[None, :, :k]
        )
        want = np.where(np.isnan(d), -np.inf, d).min(axis=2)
        np.testing.assert_allclose(arc_gaps(pose, cmds, times, q, reach), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("fp", [Footprint(), Footprint.burger_box()], ids=["circle", "box"])
def test_sweep_contacts_equal_the_numpy_form(fp):
    """The scan rule's sweep against its numpy form: contact where the gap is below zero and
    below the start's, first contact per point, and the k-th smallest first arc length/time."""
    rng = np.random.default_rng(4)
    for trial in range(40):
        v, w = rng.uniform(-0.2, 0.3), rng.uniform(-2.0, 2.0) * (trial % 4 != 0)
        times = np.linspace(0.0, 2.0, int(rng.integers(2, 30)))
        poses = arc_poses((0.0, 0.0, 0.0), v, w, times)
        arc_s = abs(v) * times
        pts = rng.uniform(-0.8, 0.8, (int(rng.integers(0, 60)), 2))
        m, k = 0.03, int(rng.integers(0, 4))
        D = fp.distance(poses, pts) - m
        contact = (D < 0.0) & (D < D[:1] - 1e-9)
        contact[0] = False
        want = contact.any(axis=0)
        hit, n, s_hit, t_hit = sweep_contacts(fp, poses, pts, m, arc_s, times, k)
        assert np.array_equal(hit, want) and n == int(want.sum())
        if n > k:
            first = np.where(contact[:, want], arc_s[:, None], np.inf).min(axis=0)
            first_t = np.where(contact[:, want], times[:, None], np.inf).min(axis=0)
            assert s_hit == np.partition(first, k)[k] and t_hit == np.partition(first_t, k)[k]
        else:
            assert s_hit == t_hit == math.inf


@pytest.mark.parametrize("fp", [Footprint(), Footprint.burger_box()], ids=["circle", "box"])
def test_ladder_clearance_equals_the_numpy_form(fp):
    """The crop rule's speed ladder against its numpy form (levels x steps x circles)."""
    rng = np.random.default_rng(5)
    ladder = np.array([1.0, 0.6, 0.3, 0.1])
    steps = 15
    times = 0.1 * np.arange(1, steps + 1)
    t = np.concatenate([[0.0], (ladder[:, None] * times[None, :]).ravel()])
    seen = set()
    for _ in range(300):
        pose = (rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3))
        v, w = rng.uniform(0.0, 0.25), rng.uniform(-1.5, 1.5)
        centers = rng.uniform(-0.9, 0.9, (int(rng.integers(1, 12)), 2))
        radii = rng.uniform(0.03, 0.12, len(centers))
        poses = arc_poses(pose, v, w, t)
        D = fp.distance(poses, centers, radii)
        d0 = D[0]
        bad = ((D[1:] < 0.1) & (D[1:] < d0[None, :] - 1e-9)).reshape(len(ladder), steps, -1)
        got = ladder_clearance(fp, poses, len(ladder), steps, centers, radii, 0.1)
        if not bad[0].any():
            want = (-2, -1)
        else:
            ok = ~bad.any(axis=(1, 2))
            want = (int(np.argmax(ok)) if ok.any() else -1, int(np.argmax(bad[0].any(axis=0))))
        assert got == want
        seen.add(got[0])
        # Only the circles within a reach of the start: as if the others were not there.
        r = float(rng.uniform(0.2, 1.0))
        sub = np.flatnonzero(np.hypot(*(centers - pose[:2]).T) <= r)
        far = ladder_clearance(fp, poses, len(ladder), steps, centers, radii, 0.1, r)
        if len(sub) == 0:
            assert far == (-2, -1)
        else:
            i, j = ladder_clearance(fp, poses, len(ladder), steps, centers[sub], radii[sub], 0.1)
            assert far == (i, -1 if j < 0 else int(sub[j]))
    assert {-2, -1, 1} <= seen  # clear, no level good, and a slower level good all occurred


def test_compiled_sweeps_refuse_mismatched_shapes_instead_of_reading_past_them():
    """The kernels do not bound-check; their wrappers must, or a short pose array reads as
    'clear'."""
    fp = Footprint()
    one = np.zeros((1, 3))
    with pytest.raises(ValueError, match="poses"):
        ladder_clearance(fp, one, 2, 1, np.zeros((1, 2)), np.full(1, 0.05), 0.1)
    with pytest.raises(ValueError, match="radii"):
        ladder_clearance(fp, np.zeros((3, 3)), 2, 1, np.zeros((2, 2)), np.full(1, 0.05), 0.1)
    with pytest.raises(ValueError, match="poses"):
        sweep_contacts(fp, np.zeros((0, 3)), np.zeros((1, 2)), 0.0, np.zeros(0), np.zeros(0), 0)
    with pytest.raises(ValueError, match="arc_s"):
        sweep_contacts(fp, np.zeros((3, 3)), np.zeros((1, 2)), 0.0, np.zeros(2), np.zeros(3), 0)
    cmds = np.array([[0.2, 0.0]])
    with pytest.raises(ValueError, match="times"):
        arc_gaps((0.0, 0.0, 0.0), cmds, np.zeros(0), np.zeros((1, 3, 2)), np.ones((1, 3)))
    with pytest.raises(ValueError, match="centres"):
        arc_gaps((0.0, 0.0, 0.0), cmds, np.zeros(4), np.zeros((1, 3, 2)), np.ones((1, 3)))

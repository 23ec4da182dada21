"""Scan-to-map localisation: the matcher converges on the true pose, refuses weak matches, and
keeps the SIL runtime's field pose on the truth while the odometry drifts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.sil import SilSession
from ugv_stack.commands.demo import DEMO_START, load_demo_goals
from ugv_stack.field import DEMO_FIELD, field_from_dict, load_field
from ugv_stack.fieldgen import generate_field
from ugv_stack.messages import Pose2D
from ugv_stack.perception.localise import LocaliseConfig, MapMatcher, MatchStep, apply_step
from ugv_stack.perception.scan import CleanScan
from ugv_stack.policy.heuristic import HeadingPolicy

FIELD = generate_field(7)


def _ray_scan(fm, pose: Pose2D, n: int = 360, rmax: float = 3.5) -> np.ndarray:
    """Robot-frame returns of an ideal 2-D LiDAR at ``pose``: rays against circles and fence."""
    c, r = fm.static_circles()
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    d = np.column_stack([np.cos(a + pose.yaw), np.sin(a + pose.yaw)])
    o = np.array([pose.x, pose.y])
    best = np.full(n, np.inf)
    for ci, ri in zip(c, r, strict=True):  # |o + t d - c| = r, smallest t > 0
        oc = o - ci
        b = d @ oc
        disc = b * b - (oc @ oc - ri * ri)
        t = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
        best = np.where((disc >= 0) & (t > 0) & (t < best), t, best)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, lim in ((0, 0.0), (0, fm.width), (1, 0.0), (1, fm.height)):
            t = (lim - o[k]) / d[:, k]
            best = np.where((t > 0) & (t < best), t, best)
    keep = best <= rmax
    return np.column_stack([best * np.cos(a), best * np.sin(a)])[keep]


def _true_pose() -> Pose2D:
    """Among the plants: the free spot (>= 0.25 m clearance) with the most plants within 2 m."""
    best, most = None, -1
    for x in np.arange(0.5, FIELD.width - 0.5, 0.1):
        for y in np.arange(0.5, FIELD.height - 0.5, 0.1):
            if FIELD.clearance(x, y) < 0.25:
                continue
            n = int((np.hypot(*(FIELD.plants - (x, y)).T) < 2.0).sum())
            if n > most:
                best, most = (float(x), float(y)), n
    return Pose2D(best[0], best[1], 0.7)


def test_repeated_steps_converge_on_the_true_pose():
    truth = _true_pose()
    pts = _ray_scan(FIELD, truth)
    matcher = MapMatcher(FIELD)
    # The estimate is off by (4, -3) cm and 1.2 degrees; odometry frame = field frame.
    odom = Pose2D(truth.x + 0.04, truth.y - 0.03, truth.yaw + 0.02)
    m_from_o = Pose2D(0.0, 0.0, 0.0)
    for _ in range(40):
        c, s = math.cos(m_from_o.yaw), math.sin(m_from_o.yaw)
        est = Pose2D(
            m_from_o.x + c * odom.x - s * odom.y,
            m_from_o.y + s * odom.x + c * odom.y,
            m_from_o.yaw + odom.yaw,
        )
        step = matcher.step(pts, est)
        assert step is not None and step.landmarks >= 3
        m_from_o = apply_step(m_from_o, odom, step, matcher.config)
    assert math.hypot(est.x - truth.x, est.y - truth.y) < 0.005
    assert abs(est.yaw - truth.yaw) < 0.003


def test_weak_or_empty_matches_are_refused():
    matcher = MapMatcher(FIELD)
    truth = _true_pose()
    assert matcher.step(np.zeros((0, 2)), truth) is None
    pts = _ray_scan(FIELD, truth)
    assert matcher.step(pts[:5], truth) is None  # too few returns
    # Open ground: returns 0.3 m around the robot match nothing on the map.
    open_field = field_from_dict({"name": "open", "size": [8.0, 8.0]})
    a = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    ring = 0.3 * np.column_stack([np.cos(a), np.sin(a)])
    assert MapMatcher(open_field).step(ring, Pose2D(4.0, 4.0, 0.0)) is None


def test_a_step_is_clipped_and_scaled_by_the_gain():
    cfg = LocaliseConfig(gain=0.5, max_step_m=0.05, max_step_rad=0.03)
    odom = Pose2D(2.0, 1.0, 0.3)
    big = MatchStep(1.0, 0.0, 1.0, 100, 5, 0.1)
    m = apply_step(Pose2D(0.0, 0.0, 0.0), odom, big, cfg)
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    bx, by = m.x + c * odom.x - s * odom.y, m.y + s * odom.x + c * odom.y
    assert bx - 2.0 == pytest.approx(0.05) and by - 1.0 == pytest.approx(0.0, abs=1e-12)
    assert m.yaw == pytest.approx(0.03)
    small = MatchStep(0.02, -0.01, 0.0, 100, 5, 0.01)
    m = apply_step(Pose2D(0.0, 0.0, 0.0), odom, small, cfg)
    assert (m.x, m.y) == pytest.approx((0.01, -0.005))


def test_points_are_in_the_robot_frame_with_the_sensor_offset():
    cs = CleanScan(
        np.array([0.0, math.pi / 2]),
        np.array([1.0, 2.0]),
        np.array([True, True]),
        np.array([False, False]),
        3.5,
        0.0,
        (-0.032, 0.0),
    )
    assert cs.points() == pytest.approx(np.array([[0.968, 0.0], [-0.032, 2.0]]))


def test_sil_field_pose_recovers_from_a_misplaced_start_and_stays_on_the_truth():
    """The robot starts believing it is 5 cm and 1 degree off where it really is (placed by hand
    at the dock); driving towards the demo's first goal, its field pose is back within 1 cm of
    the simulator's true pose after 5 s and stays there, corrected scan after scan."""
    fm = load_field(DEMO_FIELD)
    s = SilSession(fm, HeadingPolicy(), start=DEMO_START, seed=1, mode="static")
    try:
        # map -> odom that puts the robot (odometry pose = DEMO_START) at +4 cm, -3 cm, +1.1 deg.
        p, e = DEMO_START, 0.02
        c, sn = math.cos(e), math.sin(e)
        tx = p.x + 0.04 - (c * p.x - sn * p.y)
        ty = p.y - 0.03 - (sn * p.x + c * p.y)
        s.runtime.map_from_odom = Pose2D(tx, ty, e)
        s.set_goal(load_demo_goals(fm)[0])
        errs = []
        for _ in range(300):
            out, _, outcome = s.step()
            truth = s.last_truth["pose"]
            errs.append(math.hypot(out.pose.x - truth.x, out.pose.y - truth.y))
            if outcome is not None:
                break
        assert len(errs) > 100 and s.runtime.map_corrections > 50
        assert errs[0] > 0.02  # the misplacement is there at first (one scan corrects half)
        assert max(errs[50:]) < 0.01, max(errs[50:])
    finally:
        s.close()


def _numpy_step(mm: MapMatcher, pts: np.ndarray, pose: Pose2D) -> MatchStep | None:
    """The matcher written with numpy array operations (its implementation before the compiled
    kernel): the reference the kernel must reproduce."""
    cfg = mm.config
    if len(pts) < cfg.min_points:
        return None
    pts = pts[:: cfg.stride]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    rx = c * pts[:, 0] - s * pts[:, 1]
    ry = s * pts[:, 0] + c * pts[:, 1]
    keep = rx * rx + ry * ry <= cfg.max_range_m**2
    rx, ry = rx[keep], ry[keep]
    wx, wy = rx + pose.x, ry + pose.y
    n = len(wx)
    if n < cfg.min_points:
        return None
    sides = np.stack([-wx, wx - mm.width, -wy, wy - mm.height])
    side = np.argmin(np.abs(sides), axis=0)
    res = sides[side, np.arange(n)]
    nx = np.where(side == 0, -1.0, np.where(side == 1, 1.0, 0.0))
    ny = np.where(side == 2, -1.0, np.where(side == 3, 1.0, 0.0))
    lm = mm._n + side
    if mm._n:
        i = np.minimum(np.maximum((wx * (1.0 / mm.CELL_M)).astype(np.intp), 0), mm._nx - 1)
        j = np.minimum(np.maximum((wy * (1.0 / mm.CELL_M)).astype(np.intp), 0), mm._ny - 1)
        cand = mm._near[i, j]
        dx, dy = wx[:, None] - mm._cx[cand], wy[:, None] - mm._cy[cand]
        d = np.sqrt(dx * dx + dy * dy)
        e = d - mm._cr[cand]
        k = np.argmin(np.abs(e), axis=1)
        rows = np.arange(n)
        e, d, best = e[rows, k], d[rows, k], cand[rows, k]
        circle = (np.abs(e) < np.abs(res)) & (d > 1e-9)
        res = np.where(circle, e, res)
        dd = np.where(circle, d, 1.0)
        nx = np.where(circle, dx[rows, k] / dd, nx)
        ny = np.where(circle, dy[rows, k] / dd, ny)
        lm = np.where(circle, best, lm)
    used = np.abs(res) <= cfg.gate_m
    m = int(np.count_nonzero(used))
    if m < cfg.min_points:
        return None
    landmarks = int(np.count_nonzero(np.bincount(lm[used], minlength=mm._n + 4)))
    if landmarks < cfg.min_landmarks:
        return None
    e, ax, ay = res[used], nx[used], ny[used]
    ath = ay * rx[used] - ax * ry[used]
    a = np.abs(e)
    w = np.where(a <= cfg.huber_m, 1.0, cfg.huber_m / np.maximum(a, 1e-12))
    H = np.array(
        [
            [w @ (ax * ax), w @ (ax * ay), w @ (ax * ath)],
            [w @ (ax * ay), w @ (ay * ay), w @ (ay * ath)],
            [w @ (ax * ath), w @ (ay * ath), w @ (ath * ath) + 1e-9],
        ]
    )
    half_tr, half_diff = 0.5 * (H[0, 0] + H[1, 1]), 0.5 * (H[0, 0] - H[1, 1])
    if not half_tr - math.sqrt(half_diff**2 + H[0, 1] ** 2) >= cfg.min_info:
        return None
    delta = -np.linalg.solve(H, np.array([w @ (ax * e), w @ (ay * e), w @ (ath * e)]))
    return MatchStep(*map(float, delta), m, landmarks, math.sqrt(float(e @ e) / m))


@pytest.mark.parametrize("seed", range(3))
def test_compiled_match_equals_the_numpy_reference(seed):
    """Scans from random free poses of a generated field, matched from an estimate off by up
    to 0.1 m and 0.05 rad (with noise and spurious returns): the kernel's step is the numpy
    reference's to rounding, and both refuse the same matches."""
    rng = np.random.default_rng(seed)
    fm = generate_field(seed + 3)
    mm = MapMatcher(fm)
    agreed = accepted = 0
    while agreed < 40:
        x, y = rng.uniform(0.3, fm.width - 0.3), rng.uniform(0.3, fm.height - 0.3)
        if fm.clearance(x, y) < 0.2:
            continue
        truth = Pose2D(float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        pts = _ray_scan(fm, truth)
        pts = pts + rng.normal(0.0, 0.01, pts.shape)
        extra = rng.uniform(-3.0, 3.0, (int(rng.integers(0, 30)), 2))  # people, clutter
        pts = np.concatenate([pts, extra])[rng.permutation(len(pts) + len(extra))]
        est = Pose2D(
            truth.x + rng.uniform(-0.1, 0.1),
            truth.y + rng.uniform(-0.1, 0.1),
            truth.yaw + rng.uniform(-0.05, 0.05),
        )
        got, ref = mm.step(pts, est), _numpy_step(mm, pts, est)
        assert (got is None) == (ref is None), (truth, est)
        if got is not None:
            accepted += 1
            assert (got.points, got.landmarks) == (ref.points, ref.landmarks)
            np.testing.assert_allclose(
                [got.dx, got.dy, got.dyaw, got.rms_m],
                [ref.dx, ref.dy, ref.dyaw, ref.rms_m],
                rtol=1e-9,
                atol=1e-12,
            )
        agreed += 1
    assert accepted >= 10  # the comparison covered accepted steps, not only refusals


def test_compiled_match_on_a_field_without_plants():
    """Only the fence to match: the kernel's no-circle path against the reference."""
    fm = field_from_dict({"name": "bare", "size": [6.0, 4.0]})
    mm = MapMatcher(fm)
    truth = Pose2D(1.0, 1.0, 0.3)
    pts = _ray_scan(fm, truth)
    est = Pose2D(1.03, 0.98, 0.31)
    got, ref = mm.step(pts, est), _numpy_step(mm, pts, est)
    assert got is not None and ref is not None
    np.testing.assert_allclose([got.dx, got.dy, got.dyaw], [ref.dx, ref.dy, ref.dyaw], rtol=1e-9)

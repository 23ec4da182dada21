"""Scan cleaning and sectors, the observation vector, action scaling, planning."""

import math

import numpy as np
import pytest

from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.messages import Header, Pose2D, Scan
from ugv_stack.perception.scan import SectorMedian, clean_scan, scan_sectors
from ugv_stack.planning import astar, build_grid, lookahead_point, path_length
from ugv_stack.policy.observation import (
    ObservationLayout,
    action_to_twist,
    build_observation,
    goal_in_robot_frame,
    twist_to_action,
)


def _scan(ranges, angle_min=0.0, inc=0.017453292519943295, rmin=0.12, rmax=3.5):
    r = np.asarray(ranges, float)
    return Scan(
        Header(1.0, "base_scan"), angle_min, angle_min + inc * (len(r) - 1), inc, rmin, rmax, r
    )


def test_front_obstacle_lands_in_front_sector():
    r = np.full(360, np.inf)
    r[0] = 1.0  # straight ahead
    s = scan_sectors(clean_scan(_scan(r)))
    assert s.minima[20] == 1.0
    assert np.all(np.delete(s.minima, 20) == 3.5)
    assert not s.unknown.any()


def test_negative_increment_and_other_angle_min_agree():
    # The same world seen by a 720-beam RPLIDAR (-pi..pi) and a reversed LDS-01.
    r1 = np.full(720, np.inf)
    a1 = -math.pi + np.arange(720) * (2 * math.pi / 720)
    r1[np.argmin(np.abs(a1 - math.radians(45)))] = 0.8
    s1 = scan_sectors(clean_scan(_scan(r1, -math.pi, 2 * math.pi / 720, 0.15, 12.0), max_range=3.5))
    r2 = np.full(360, np.inf)
    r2[360 - 45] = 0.8  # reversed order: index i at angle -i deg
    s2 = scan_sectors(clean_scan(_scan(r2, 0.0, -math.radians(1))))
    # +45 deg is sector 25 of 40 (9 deg wide, starting at -180)
    assert s1.minima[25] == pytest.approx(0.8) and s2.minima[25] == pytest.approx(0.8)
    assert np.allclose(s1.minima, s2.minima)


def test_invalid_beams_make_unknown_sectors_and_never_free_space():
    r = np.full(360, np.inf)
    r[0:9] = np.nan  # sector 20 all NaN
    r[90:99] = 0.0  # zeros are invalid
    r[180] = -np.inf  # too close: obstacle at range_min
    c = clean_scan(_scan(r))
    s = scan_sectors(c)
    assert s.unknown[20] and s.invalid_fraction[20] == 1.0
    assert s.unknown[30]
    assert s.minima[0] == pytest.approx(0.12)  # 180 deg is in sector 0
    assert not c.valid[0] and c.valid[180]


def test_self_returns_and_out_of_range_are_invalid():
    r = np.full(360, 2.0)
    r[10] = 0.03  # the robot's own mast
    r[11] = 50.0  # beyond range_max (3.5) and beyond the sensor's max: invalid
    c = clean_scan(_scan(r))
    assert not c.valid[10] and not c.valid[11]


def test_empty_and_malformed_scans_do_not_crash():
    s = scan_sectors(clean_scan(_scan([])))
    assert s.unknown.all()
    bad = Scan(Header(0.0), float("nan"), 0.0, float("nan"), 0.1, 3.5, np.ones(10))
    assert scan_sectors(clean_scan(bad)).unknown.all()


def test_sector_median():
    m = SectorMedian(3)
    m(np.array([1.0, 1.0]))
    m(np.array([5.0, 1.0]))
    assert np.allclose(m(np.array([1.0, 3.0])), [1.0, 1.0])
    with pytest.raises(ValueError):
        SectorMedian(2)


def test_observation_layout_and_bounds():
    lay = ObservationLayout()
    obs = build_observation(lay, np.full(40, 7.0), 10.0, math.pi, (2.0, -2.0))
    assert obs.shape == (lay.size,) == (44,) and obs.dtype == np.float32
    assert obs[:40].max() == 1.0 and obs[40] == 1.0 and obs[41] == pytest.approx(1.0)
    assert list(obs[42:]) == [1.0, -1.0]
    with pytest.raises(ValueError):
        build_observation(lay, np.ones(10), 1.0, 0.0)
    assert ObservationLayout.from_dict(lay.to_dict()) == lay


def test_action_twist_roundtrip():
    assert action_to_twist(np.array([-1.0, 0.0])) == (0.0, 0.0)
    assert action_to_twist(np.array([1.0, 1.0])) == pytest.approx((0.22, 2.0))
    v, w = action_to_twist(np.array([0.3, -0.4]))
    assert np.allclose(twist_to_action(v, w), [0.3, -0.4], atol=1e-6)


def test_goal_in_robot_frame():
    d, a = goal_in_robot_frame(Pose2D(1.0, 1.0, math.pi / 2), (1.0, 3.0))
    assert d == pytest.approx(2.0) and a == pytest.approx(0.0)
    d, a = goal_in_robot_frame(Pose2D(0.0, 0.0, 0.0), (0.0, -1.0))
    assert a == pytest.approx(-math.pi / 2)


def test_astar_stays_clear_of_plants_and_lookahead():
    fm = load_field(DEMO_FIELD)
    grid = build_grid(fm)
    path = astar(grid, (0.8, 0.8), (7.0, 4.4))
    assert path is not None
    dense = np.vstack([np.linspace(a, b, 10) for a, b in zip(path[:-1], path[1:], strict=True)])
    clear = min(fm.clearance(x, y) for x, y in dense[5:-5])
    assert clear >= 0.1
    assert path_length(path) >= math.hypot(7.0 - 0.8, 4.4 - 0.8)
    carrot, k = lookahead_point(path, (0.8, 0.8), 1.0)
    assert np.linalg.norm(carrot - path[0]) == pytest.approx(1.0, abs=0.15)
    end, _ = lookahead_point(path, path[-2], 5.0, progress=len(path) - 5)
    assert np.allclose(end, path[-1])
    assert astar(grid, (0.8, 0.8), (3.0, 1.6), snap_m=0.0) is None  # goal inside a crop row
    snapped = astar(grid, (0.8, 0.8), (3.0, 1.6))
    assert fm.clearance(*snapped[-1]) >= 0.15


def test_far_returns_are_invalid_unless_opted_in():
    r = np.full(720, np.inf)
    r[0] = 18.5  # a corridor return beyond the driver's range_max of 12 m
    scan = _scan(r, -math.pi, 2 * math.pi / 720, 0.15, 12.0)
    assert not clean_scan(scan, max_range=3.5).valid[0]
    c = clean_scan(scan, max_range=3.5, far_is_free=True)
    assert c.valid[0] and c.free[0] and c.ranges[0] == 3.5


def test_cached_geometry_tables_give_the_uncached_result():
    from ugv_stack.perception.scan import CleanScan, beam_angles

    rng = np.random.default_rng(0)
    for n, amin, inc in (
        (360, 0.0, 2 * math.pi / 360),
        (217, -2.0, 0.0171),
        (720, math.pi, -0.0087),
    ):
        r = rng.uniform(0.1, 4.0, n)
        r[rng.choice(n, 30)] = np.nan
        r[rng.choice(n, 20)] = np.inf
        clean = clean_scan(_scan(r, amin, inc), yaw_offset=0.2)
        assert clean.angles is beam_angles(n, amin, inc, 0.2)  # shared table ...
        assert not clean.angles.flags.writeable  # ... that nobody can change
        fresh = CleanScan(
            clean.angles.copy(), clean.ranges, clean.valid, clean.free, clean.range_max, 1.0
        )
        for ns, fov in ((40, 2 * math.pi), (24, math.radians(270)), (7, 1.0)):
            a, b = scan_sectors(clean, ns, fov), scan_sectors(fresh, ns, fov)  # cached, not
            for f in ("minima", "invalid_fraction", "unknown", "centers"):
                assert np.array_equal(getattr(a, f), getattr(b, f))
            ref_k = np.floor((fresh.angles + fov / 2) / (fov / ns)).astype(int)
            if fov >= 2 * math.pi - 1e-9:
                ref_k %= ns
            inside = (ref_k >= 0) & (ref_k < ns)
            ref_min = np.full(ns, np.inf)
            np.minimum.at(
                ref_min, ref_k[inside], np.where(clean.valid, clean.ranges, np.inf)[inside]
            )
            expect = np.where(
                np.isfinite(ref_min), np.minimum(ref_min, clean.range_max), clean.range_max
            )
            assert np.array_equal(a.minima, expect)


def _numpy_clean(r, rmin, rmax, self_radius, far_limit):
    """The scan cleaning written with numpy (the implementation before the compiled kernel)."""
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(r)
        free = np.isposinf(r) | (finite & (r > rmax) & (r <= far_limit))
        too_close = np.isneginf(r)
        in_range = finite & (r > 0) & (r >= max(rmin, self_radius)) & (r <= rmax)
    out = np.where(in_range, r, np.nan)
    out[free] = rmax
    out[too_close] = max(rmin, 0.0)
    return out, in_range | free | too_close, free & ~in_range


@pytest.mark.parametrize("far_is_free", [False, True])
def test_compiled_cleaning_and_sectors_equal_the_numpy_reference(far_is_free):
    """Random scans with every kind of bad beam (NaN, +-inf, 0, negative, below range_min,
    inside the body, beyond range_max and beyond a max_range cap), float32 and read-only
    ranges included: the same ranges, validity and free flags to the bit, and the same sector
    minima and invalid fractions as a numpy reference."""
    rng = np.random.default_rng(1)
    for trial in range(60):
        n = int(rng.integers(1, 800))
        r = rng.uniform(-0.5, 14.0, n)
        for v in (np.nan, np.inf, -np.inf, 0.0, 0.03, 0.1):
            r[rng.random(n) < 0.05] = v
        if trial % 3 == 0:
            r = r.astype(np.float32)
        if trial % 4 == 0:
            r.flags.writeable = False
        rmax, cap = float(rng.choice([3.5, 8.0, 12.0])), [None, 5.0][trial % 2]
        scan = _scan(r, float(rng.uniform(-4, 4)), float(rng.choice([1, -1]) * 2 * math.pi / n))
        scan = Scan(
            scan.header, scan.angle_min, scan.angle_max, scan.angle_increment, 0.12, rmax, r
        )
        clean = clean_scan(scan, max_range=cap, far_is_free=far_is_free)
        r64 = np.asarray(r, dtype=np.float64)
        out, valid, free = _numpy_clean(
            r64, 0.12, min(rmax, cap or rmax), 0.06, np.inf if far_is_free else rmax
        )
        assert np.array_equal(clean.ranges, out, equal_nan=True)
        assert np.array_equal(clean.valid, valid) and np.array_equal(clean.free, free)
        for ns, fov in ((40, 2 * math.pi), (24, math.radians(270)), (5, 0.5)):
            sec = scan_sectors(clean, ns, fov)
            k = np.floor((clean.angles + fov / 2) / (fov / ns)).astype(int)
            if fov >= 2 * math.pi - 1e-9:
                k %= ns
            inside = (k >= 0) & (k < ns)
            counts = np.bincount(k[inside], minlength=ns)
            bad = np.bincount(k[inside], weights=(~clean.valid[inside]).astype(float), minlength=ns)
            frac = np.where(counts > 0, bad / np.maximum(counts, 1), 1.0)
            assert np.array_equal(sec.invalid_fraction, frac)
            assert np.array_equal(sec.unknown, frac > 0.5)


def test_points_equal_the_numpy_form():
    """CleanScan.points (compiled, with cached cos/sin tables) against numpy, with and
    without a sensor offset, for a shared angle table and a private one."""
    from ugv_stack.perception.scan import CleanScan

    rng = np.random.default_rng(10)
    r = rng.uniform(0.05, 5.0, 360)
    r[rng.choice(360, 40)] = np.nan
    r[rng.choice(360, 30)] = np.inf
    for origin in ((0.0, 0.0), (-0.032, 0.01)):
        clean = clean_scan(_scan(r, -1.0, 2 * math.pi / 360), origin=origin)
        private = CleanScan(
            clean.angles.copy(), clean.ranges, clean.valid, clean.free, clean.range_max, 1.0, origin
        )
        m = clean.valid & ~clean.free
        want = np.column_stack(
            [clean.ranges[m] * np.cos(clean.angles[m]), clean.ranges[m] * np.sin(clean.angles[m])]
        )
        if origin != (0.0, 0.0):
            want += origin
        for c in (clean, private):
            got = c.points()
            assert np.array_equal(got, want) and not got.flags.writeable
            assert c.points() is got  # computed once per scan

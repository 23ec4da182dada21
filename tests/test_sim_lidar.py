"""The analytic LiDAR: exact ranges, ROS LaserScan semantics, beam layouts."""

import math

import numpy as np
import pytest

from sim.lidar import Lidar, LidarConfig, cast_rays, cast_uniform
from sim.world import SCAN_OFFSET, FarmWorld
from ugv_stack.field import field_from_dict
from ugv_stack.messages import Pose2D

NO_NOISE = LidarConfig(noise_std=0.0)


def test_known_circle_at_known_distance_within_1cm():
    # A post of radius 0.1 m centred 2.0 m ahead: the surface is 1.9 m away on the forward beam.
    lidar = Lidar(NO_NOISE)
    scan = lidar.scan((1.0, 1.0, 0.0), np.array([[3.0, 1.0]]), np.array([0.1]), (10.0, 10.0), 5.0)
    assert scan.ranges.dtype == np.float32
    assert abs(float(scan.ranges[0]) - 1.9) < 0.01
    assert abs(float(scan.ranges[0]) - 1.9) < 1e-5  # exact up to float32
    # Beam 2 (2 deg): the nearer root of the ray-circle equation.
    a = math.radians(2.0)
    b = 2.0 * math.cos(a)
    expected = b - math.sqrt(b * b - (4.0 - 0.01))
    assert abs(float(scan.ranges[2]) - expected) < 1e-5
    assert math.isinf(float(scan.ranges[4]))  # 4 deg passes the post (0.14 m > 0.1 m)
    assert scan.header.stamp == 5.0 and scan.header.frame_id == "base_scan"


def test_fence_and_no_return_semantics():
    lidar = Lidar(NO_NOISE)
    # 1 m from the east fence (x = 10) facing east, nothing else: east beam 1 m, far beams +inf.
    scan = lidar.scan((9.0, 5.0, 0.0), np.zeros((0, 2)), np.zeros(0), (10.0, 10.0), 0.0)
    assert abs(float(scan.ranges[0]) - 1.0) < 1e-5
    assert math.isinf(float(scan.ranges[180])) and scan.ranges[180] > 0  # 9 m west > 3.5 m
    assert scan.range_min == 0.12 and scan.range_max == 3.5
    assert abs(scan.angle_increment - math.radians(1.0)) < 1e-12
    assert abs(scan.angle_max - math.radians(359.0)) < 1e-9
    assert len(scan.ranges) == 360


def test_too_close_is_neg_inf_and_dropout_is_nan():
    rng = np.random.default_rng(0)
    lidar = Lidar(LidarConfig(noise_std=0.0, dropout=0.3))
    scan = lidar.scan(
        (1.0, 1.0, 0.0), np.array([[1.15, 1.0]]), np.array([0.1]), (10, 10), 0.0, rng=rng
    )
    r = scan.ranges
    nan = np.isnan(r)
    assert 0.2 < nan.mean() < 0.4  # about 30 % dropped
    assert np.isneginf(r[0]) or nan[0]  # 0.05 m < range_min 0.12 m
    assert np.all(np.isnan(r) | np.isinf(r) | (r >= 0.12))


def test_noise_is_bounded_and_seeded():
    lidar = Lidar(LidarConfig(noise_std=0.01))
    args = ((5.0, 5.0, 0.3), np.array([[6.0, 5.0]]), np.array([0.2]), (10, 10), 0.0)
    a = lidar.scan(*args, rng=np.random.default_rng(1)).ranges
    b = lidar.scan(*args, rng=np.random.default_rng(1)).ranges
    clean = Lidar(NO_NOISE).scan(*args).ranges
    np.testing.assert_array_equal(a, b)
    fin = np.isfinite(clean) & np.isfinite(a)
    assert 0.005 < np.std(a[fin] - clean[fin]) < 0.02


@pytest.mark.parametrize("negative", [False, True])
def test_uniform_caster_matches_generic(negative):
    rng = np.random.default_rng(3)
    for _ in range(40):
        c = rng.uniform(0, 10, (60, 2))
        r = rng.uniform(0.05, 0.3, 60)
        o = rng.uniform(0.5, 9.5, 2)
        keep = np.hypot(*(c - o).T) - r > 0.01
        c, r = c[keep], r[keep]
        inc = (-1 if negative else 1) * 2 * math.pi / 400
        a0 = float(rng.uniform(-4, 4))
        ref = cast_rays(o, a0 + inc * np.arange(400), c, r, (10, 10), 8.0)
        fast = cast_uniform(o, a0, inc, 400, c, r, (10, 10), 8.0)
        np.testing.assert_allclose(fast, ref, atol=1e-9)


def test_partial_fov_and_negative_increment_layout():
    cfg = LidarConfig(beams=181, fov=math.pi, angle_min=-math.pi / 2, noise_std=0.0)
    assert abs(cfg.angle_increment - math.pi / 180) < 1e-12
    scan = Lidar(cfg).scan((5, 5, 0.0), np.array([[5.0, 6.0]]), np.array([0.1]), (10, 10), 0.0)
    assert abs(float(scan.ranges[180]) - 0.9) < 1e-5  # the last beam points left (+90 deg)
    neg = LidarConfig(negative_increment=True, noise_std=0.0)
    s2 = Lidar(neg).scan((5, 5, 0.0), np.array([[5.0, 6.0]]), np.array([0.1]), (10, 10), 0.0)
    assert s2.angle_increment < 0
    assert abs(float(s2.ranges[270]) - 0.9) < 1e-5  # -270 deg == +90 deg


def test_lds02_beam_count_varies_per_scan():
    cfg = LidarConfig.lds02(np.random.default_rng(0))
    assert cfg.range_min == 0.16 and cfg.range_max == 8.0
    lidar, rng = Lidar(cfg), np.random.default_rng(5)
    counts = {
        len(lidar.scan((5, 5, 0), np.zeros((0, 2)), np.zeros(0), (10, 10), 0.0, rng=rng).ranges)
        for _ in range(10)
    }
    assert len(counts) > 1 and all(380 <= n <= 460 for n in counts)


def test_world_scan_sees_a_stone_from_the_scan_frame():
    fm = field_from_dict(
        {"name": "t", "size": [6.0, 4.0], "stones": [{"center": [3.0, 2.0], "radius": 0.2}]}
    )
    with FarmWorld(fm, seed=0, lidar=NO_NOISE) as w:
        w.reset(Pose2D(1.5, 2.0, 0.0))
        scan = w.scan(0.0)
        # base_scan is 0.032 m behind base_link: 3.0 - 0.2 - (1.5 - 0.032) = 1.332 m
        p = w.true_pose()
        expected = math.hypot(3.0 - (p.x + SCAN_OFFSET[0]), 2.0 - p.y) - 0.2
        assert abs(float(scan.ranges[0]) - expected) < 0.01
        assert abs(float(scan.ranges[0]) - 1.332) < 0.01


def test_beams_on_people_counts_who_the_lidar_can_see():
    """Two standing workers 2.2-2.8 m from the robot: one in the open, one behind a stone. The one
    in the open takes the beams its 0.25 m body subtends (about 14 at 1 deg); the hidden one
    none."""
    fm = field_from_dict(
        {
            "name": "t",
            "size": [8.0, 6.0],
            "stones": [{"center": [3.0, 2.0], "radius": 0.4}],
            "people": [
                {"waypoints": [[4.0, 4.0], [4.0, 4.0]], "speed": 0.5, "loop": False},
                {"waypoints": [[4.0, 1.0], [4.0, 1.0]], "speed": 0.5, "loop": False},
            ],
        }
    )
    with FarmWorld(fm, seed=0, mode="dynamic", lidar=NO_NOISE) as w:
        w.reset(Pose2D(2.0, 3.0, 0.0))
        people = w.people_positions()
        beams = w.beams_on_people()
        sx, sy, _ = w.scan_pose()
        np.testing.assert_allclose(people, [[4.0, 4.0], [4.0, 1.0]], atol=1e-9)
        for j, n in enumerate(beams):
            d = math.hypot(people[j, 0] - sx, people[j, 1] - sy)
            hidden = abs(people[j, 1] - 1.0) < 0.5  # the one behind the stone
            if hidden:
                assert n == 0
            else:  # the angle the body subtends, in 1 deg beams
                assert abs(n - math.degrees(2 * math.asin(0.25 / d))) <= 1.5

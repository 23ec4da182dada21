"""People tracker on ray-cast scans: one walker, two crossing walkers, death, map filtering."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_safety import raycast

from ugv_stack.field import load_field
from ugv_stack.messages import Pose2D
from ugv_stack.perception.scan import clean_scan
from ugv_stack.perception.tracker import (
    PeopleTracker,
    _NearestCentre,
    cluster_bodies,
    cluster_points,
    cluster_stats,
)

SCAN_DT = 0.1  # 10 Hz LiDAR [s]
BODY_R = 0.25  # simulated person radius [m]


def run(tracker, people_at, poses_at, steps, t0=0.0):
    """Feed ``steps`` scans; ``people_at(t)`` -> [(x, y)], ``poses_at(t)`` -> Pose2D."""
    history = []
    for k in range(steps):
        t = t0 + k * SCAN_DT
        pose = poses_at(t)
        scan = raycast([(x, y, BODY_R) for x, y in people_at(t)], pose, stamp=t, range_max=8.0)
        history.append((t, tracker.update(clean_scan(scan), pose, t)))
    return history


def test_person_walking_across_gives_one_track_with_velocity():
    tr = PeopleTracker()
    hist = run(tr, lambda t: [(2.0, -2.0 + 1.0 * t)], lambda t: Pose2D(0.0, 0.0, 0.0), 40)
    ids = {trk.id for _, tracks in hist for trk in tracks}
    assert len(ids) == 1
    confirmed_at = next(t for t, tracks in hist if tracks)
    assert confirmed_at <= 0.3
    for t, tracks in hist:
        if t >= 1.0:
            (trk,) = tracks
            assert np.hypot(*(trk.velocity - (0.0, 1.0))) < 0.2
            assert np.hypot(trk.position[0] - 2.0, trk.position[1] - (-2.0 + t)) < BODY_R
            assert trk.cov.shape == (4, 4) and trk.confirmed


def test_moving_robot_sees_standing_person_at_rest():
    tr = PeopleTracker()
    hist = run(tr, lambda t: [(3.0, 0.5)], lambda t: Pose2D(0.2 * t, 0.0, 0.1 * t), 30)
    (trk,) = hist[-1][1]
    assert np.hypot(*trk.velocity) < 0.15  # the robot's motion is not the person's
    assert np.hypot(trk.position[0] - 3.0, trk.position[1] - 0.5) < BODY_R


def test_two_crossing_people_keep_distinct_ids():
    def people(t):  # walking past each other in opposite directions, 0.1 m between bodies
        return [(2.0, -2.0 + 1.0 * t), (2.6, 2.0 - 1.0 * t)]

    tr = PeopleTracker()
    hist = run(tr, people, lambda t: Pose2D(0.0, 0.0, 0.0), 40)
    first_ids = None
    kept, total = 0, 0
    for t, tracks in hist:
        if t < 0.5 or not tracks:
            continue
        truth = np.array(people(t))
        match = []
        for p in truth:
            d = [np.hypot(*(trk.position - p)) for trk in tracks]
            match.append(tracks[int(np.argmin(d))].id if min(d) < 0.5 else None)
        if first_ids is None and None not in match and match[0] != match[1]:
            first_ids = match
        if first_ids is not None:
            total += 2
            kept += sum(m == f for m, f in zip(match, first_ids, strict=True))
    assert first_ids is not None
    assert kept / total >= 0.8
    assert len({trk.id for _, tracks in hist for trk in tracks}) <= 3


def test_track_dies_after_disappearing():
    tr = PeopleTracker()
    run(tr, lambda t: [(2.0, 0.0)], lambda t: Pose2D(0.0, 0.0, 0.0), 10)
    assert len(tr.tracks()) == 1
    hist = run(tr, lambda t: [], lambda t: Pose2D(0.0, 0.0, 0.0), 15, t0=1.0)
    alive = [t for t, tracks in hist if tracks]
    assert alive and max(alive) <= 1.0 + tr.max_missed_s + 1e-9
    assert tr.tracks(confirmed_only=False) == []
    # Prediction between scans extrapolates without changing the filters.
    tr2 = PeopleTracker()
    run(tr2, lambda t: [(2.0, -1.0 + t)], lambda t: Pose2D(0.0, 0.0, 0.0), 15)
    (now,) = tr2.tracks()
    (ahead,) = tr2.predict(now.stamp + 0.5)
    assert ahead.position[1] - now.position[1] == pytest.approx(0.5 * now.velocity[1])
    assert tr2.tracks()[0].position[1] == now.position[1]


def test_mapped_plants_are_not_tracked_but_a_person_is():
    fm = load_field("deploy/fields/demo_field.yaml")
    centers, radii = fm.static_circles()
    pose = Pose2D(3.0, 2.0, 0.3)

    def scan_with(extra, t):
        circles = [(x, y, r) for (x, y), r in zip(centers, radii, strict=True)]
        return clean_scan(raycast(circles + extra, pose, stamp=t, range_max=8.0))

    blind = PeopleTracker()  # no map: the plants are clutter that gets tracked
    for k in range(5):
        blind.update(scan_with([], k * 0.1), pose, k * 0.1)
    assert len(blind.tracks()) > 3
    tr = PeopleTracker(fm)
    for k in range(5):
        tracks = tr.update(scan_with([], k * 0.1), pose, k * 0.1)
    assert tracks == []
    for k in range(5, 10):
        tracks = tr.update(scan_with([(5.0, 2.0, BODY_R)], k * 0.1), pose, k * 0.1)
    assert len(tracks) == 1 and np.hypot(*(tracks[0].position - (5.0, 2.0))) < BODY_R


def test_clusters_split_on_gaps_and_wrap():
    pts = np.array([[1.0, 0.0], [1.0, 0.05], [1.0, 0.5], [1.0, 0.55], [1.0, -0.05]])
    groups = cluster_points(pts, gap=0.2)
    assert sorted(len(g) for g in groups) == [2, 3]  # the last point wraps onto the first
    assert cluster_points(np.zeros((0, 2))) == []


@pytest.mark.parametrize("wrap", [True, False])
def test_cluster_stats_match_the_clusters(wrap):
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        ang = np.sort(rng.uniform(-np.pi, np.pi, n))
        r = rng.uniform(0.5, 3.0, n) * np.where(rng.random(n) < 0.2, 2.0, 1.0)
        pts = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
        groups = cluster_points(pts, 0.3, wrap=wrap)
        counts, centroids, extent = cluster_stats(pts, 0.3, wrap=wrap)
        b_counts, centres, b_extent = cluster_bodies(pts, (0.0, 0.0), 0.25, 0.3, wrap=wrap)
        assert np.array_equal(b_counts, counts) and np.allclose(b_extent, extent)
        for g, c in zip(groups, centres, strict=True):  # 0.25 m behind the nearest return
            depth = pts[g] @ (c / np.hypot(*c))
            assert np.hypot(*c) == pytest.approx(depth.min() + 0.25, abs=1e-9)
        assert len(groups) == len(counts)
        for g, c, m, e in zip(groups, counts, centroids, extent, strict=True):
            p = pts[g]
            assert c == len(g)
            assert np.allclose(m, p.mean(axis=0), rtol=0, atol=1e-12)
            assert e == pytest.approx(np.hypot(*(p.max(axis=0) - p.min(axis=0))), abs=1e-12)


def test_bucketed_nearest_centre_matches_the_kd_tree():
    from scipy.spatial import cKDTree

    fm = load_field("deploy/fields/demo_field.yaml")
    rng = np.random.default_rng(1)
    for centers in (fm.static_circles()[0], rng.uniform(0, 10, (200, 2)), np.zeros((1, 2))):
        tree, grid = cKDTree(centers), _NearestCentre(centers, 1.5)
        radii = rng.uniform(0.05, 0.3, len(centers))
        for _ in range(50):
            bound = float(rng.uniform(0.05, 1.5))
            pts = rng.uniform(-2, 12, (300, 2))
            d1, i1 = tree.query(pts, k=1, distance_upper_bound=bound)
            d2, i2 = grid.query(pts, bound)
            ok = np.isfinite(d1)
            assert np.array_equal(ok, np.isfinite(d2))
            assert np.array_equal(i1[ok], i2[ok]) and np.allclose(d1[ok], d2[ok], atol=1e-12)
            tol = rng.uniform(0, max(bound - radii.max(), 0.0), len(pts))
            hit = np.zeros(len(pts), bool)
            hit[ok] = d1[ok] <= radii[i1[ok]] + tol[ok]
            assert np.array_equal(grid.hits(pts, bound, radii, tol), hit)
        assert not grid.covers(1.6) and grid.covers(1.5)  # past the table: the k-d tree
        with pytest.raises(ValueError, match="beyond"):
            grid.query(np.zeros((1, 2)), 1.6)
        nan = np.full((2, 2), np.nan)  # a NaN point has no nearest centre
        assert not grid.hits(nan, 0.5, radii, np.zeros(2)).any()
        assert np.isinf(grid.query(nan, 0.5)[0]).all()


def test_tracker_same_tracks_with_kd_tree_static_mask():
    """The bucketed static mask is an exact replacement for the k-d tree query."""
    fm = load_field("deploy/fields/demo_field.yaml")
    centers, radii = fm.static_circles()
    circles = [(x, y, r) for (x, y), r in zip(centers, radii, strict=True)]
    a, b = PeopleTracker(fm), PeopleTracker(fm)
    b._grid = None  # the k-d tree path
    for k in range(40):
        t = k * SCAN_DT
        pose = Pose2D(3.0 + 0.005 * k, 2.0, 0.3 + 0.005 * k)
        people = [(5.0, 2.0 + 0.01 * k, BODY_R)]
        clean = clean_scan(raycast(circles + people, pose, stamp=t, range_max=8.0))
        assert np.array_equal(
            a._static_mask(a._world_points(clean, pose)[0], (pose.x, pose.y)),
            b._static_mask(b._world_points(clean, pose)[0], (pose.x, pose.y)),
        )
        ta, tb = a.update(clean, pose, t), b.update(clean, pose, t)
        assert [x.id for x in ta] == [x.id for x in tb]
        for x, y in zip(ta, tb, strict=True):
            assert np.array_equal(x.position, y.position) and np.array_equal(x.cov, y.cov)
    assert len(a.tracks()) >= 1


@pytest.mark.parametrize("seed", [3, 17])
def test_compiled_static_mask_equals_the_exact_rule(seed):
    """The compiled mask (and the k-d tree for tolerances past its table) gives the k-d tree's
    mask for random points and range-dependent tolerances (stones of other radii included),
    with and without a sensor origin; points far from the origin take the k-d tree."""
    from ugv_stack.fieldgen import generate_field

    rng = np.random.default_rng(seed)
    for fm in (load_field("deploy/fields/demo_field.yaml"), generate_field(seed)):
        a, b = PeopleTracker(fm), PeopleTracker(fm)
        b._grid = None
        assert a._grid is not None
        c, r = fm.static_circles()
        for _ in range(20):
            # Points near plant surfaces (the hard cases) and anywhere in the field.
            k = rng.integers(len(c), size=300)
            ang = rng.uniform(-np.pi, np.pi, 300)
            rad = r[k] + rng.uniform(-0.05, 0.5, 300)
            near = c[k] + rad[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
            anywhere = rng.uniform([-0.5, -0.5], [fm.width + 0.5, fm.height + 0.5], (200, 2))
            pts = np.vstack([near, anywhere])
            origin = tuple(rng.uniform([0, 0], [fm.width, fm.height]))
            for o in (origin, None):
                got = a._static_mask(pts, o)
                assert np.array_equal(got, b._static_mask(pts, o))
                assert 0 < got.sum() < len(pts)
        far = np.array([[fm.width / 2, fm.height / 2]])  # tolerance past the compiled table
        assert np.array_equal(
            a._static_mask(far, (-20.0, -20.0)), b._static_mask(far, (-20.0, -20.0))
        )
        nan = np.full((3, 2), np.nan)
        assert not a._static_mask(nan, (1.0, 1.0)).any() and not a._static_mask(nan).any()


def test_track_snapshots_do_not_alias_filter_state():
    tr = PeopleTracker()
    run(tr, lambda t: [(2.0 + 0.5 * t, 1.0)], lambda t: Pose2D(0.0, 0.0, 0.0), 8)
    (snap,) = tr.tracks(stamp=0.75)
    x_before = tr._tracks[0].kf.x.copy()
    snap.position[:] = 99.0
    snap.cov[:] = 99.0
    assert np.array_equal(tr._tracks[0].kf.x, x_before)
    assert tr.tracks()[0].position[0] != 99.0


@pytest.mark.parametrize("dist", [0.5, 1.0, 2.0, 3.5])
@pytest.mark.parametrize("bearing", [0.0, 1.2, -2.5])
def test_detection_is_the_body_centre_not_the_centroid_of_its_near_face(dist, bearing):
    """A 360-beam LiDAR sees a 0.25 m cylinder's near face; the centroid of those returns lies
    about 0.2 m in front of its centre. The tracker's detection is the centre, for a LiDAR
    mounted 0.032 m behind the axle (the TurtleBot3's) on a robot at an arbitrary pose."""
    pose = Pose2D(1.0, -0.5, 0.7)
    offset = (-0.032, 0.0)
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    sensor = Pose2D(pose.x + c * offset[0], pose.y + s * offset[0], pose.yaw)
    a = pose.yaw + bearing
    person = np.array([sensor.x + dist * np.cos(a), sensor.y + dist * np.sin(a)])
    scan = clean_scan(raycast([(*person, BODY_R)], sensor, range_max=8.0), origin=offset)
    (det,) = PeopleTracker().detect(scan, pose)
    assert np.hypot(*(det - person)) < 0.03
    (centroid,) = PeopleTracker(body_radius=0.0).detect(scan, pose)
    assert np.hypot(*(centroid - person)) > 0.15  # what the centroid alone would give
    towards_sensor = (np.array([sensor.x, sensor.y]) - person) / dist
    assert (centroid - person) @ towards_sensor > 0.15


def test_body_radius_is_checked():
    with pytest.raises(ValueError, match="body_radius"):
        PeopleTracker(body_radius=-0.1)
    with pytest.raises(ValueError, match="body_radius"):
        PeopleTracker(body_radius=float("nan"))

"""People tracker on ray-cast scans: one walker, two crossing walkers, death, map filtering."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_safety import raycast

from ugv_stack.field import load_field
from ugv_stack.messages import Pose2D
from ugv_stack.perception.scan import clean_scan
from ugv_stack.perception.tracker import PeopleTracker, cluster_points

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

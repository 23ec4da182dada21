"""Walkway-following prediction: people turn round the corners of their mapped walks, and the
supervisor keeps the closer of the two predictions."""

from __future__ import annotations

import numpy as np
import pytest

from ugv_stack.field import PersonPath, field_from_dict
from ugv_stack.messages import Pose2D
from ugv_stack.perception.tracker import Track
from ugv_stack.safety.supervisor import SafetyConfig, SafetySupervisor
from ugv_stack.safety.walkways import Walkways

# A headland loop 0.6 m inside an 8 m x 6 m fence, walked anticlockwise.
LOOP = PersonPath(((0.6, 0.6), (7.4, 0.6), (7.4, 5.4), (0.6, 5.4)), 0.8, loop=True)
FIELD = field_from_dict(
    {
        "name": "loop",
        "size": [8.0, 6.0],
        "people": [{"waypoints": [list(p) for p in LOOP.waypoints], "speed": 0.8, "loop": True}],
    }
)


def _track(pos, vel, now=0.0):
    cov = np.diag([0.01, 0.01, 0.04, 0.04])
    return Track(1, np.array(pos, float), np.array(vel, float), cov, True, 2.0, now, 10, now)


def test_a_walker_is_predicted_round_the_corner():
    w = Walkways([LOOP])
    # 1 m before the (7.4, 0.6) corner, walking east at 0.8 m/s: after 2.5 s it has turned
    # north and walked 1 m up the east side.
    q = w.follow(np.array([6.4, 0.62]), np.array([0.8, 0.0]), np.array([0.0, 2.5]))
    assert q[0] == pytest.approx([6.4, 0.6], abs=1e-9)
    assert q[1] == pytest.approx([7.4, 1.6], abs=1e-9)
    # The loop is walked one way only: a track walking it backwards does not match.
    assert w.follow(np.array([6.4, 0.62]), np.array([-0.8, 0.0]), np.array([1.0])) is None
    # Walked there and back: 0.4 m from the west end, walking west, after 1 s she has turned
    # at the end and is back where she was.
    back = Walkways([PersonPath(((0.6, 0.6), (7.4, 0.6)), 0.8, loop=False)])
    q = back.follow(np.array([1.0, 0.6]), np.array([-0.8, 0.0]), np.array([0.25, 1.0]))
    assert q == pytest.approx(np.array([[0.8, 0.6], [1.0, 0.6]]), abs=1e-9)


def test_no_walkway_match_for_slow_far_or_crossing_tracks():
    w = Walkways([LOOP])
    t = np.array([1.0])
    assert w.follow(np.array([3.0, 0.6]), np.array([0.1, 0.0]), t) is None  # standing about
    assert w.follow(np.array([3.0, 2.0]), np.array([0.8, 0.0]), t) is None  # 1.4 m off the line
    assert w.follow(np.array([3.0, 0.6]), np.array([0.0, 0.8]), t) is None  # crossing it


def test_distance_to_the_walkways():
    w = Walkways([LOOP])
    d = w.distance(np.array([[3.0, 0.6], [3.0, 1.0], [4.0, 3.0]]))
    assert d == pytest.approx([0.0, 0.4, 2.4])
    # Someone who stands at one spot (all waypoints the same) is a walkway of one point.
    still = Walkways([PersonPath(((2.0, 2.0), (2.0, 2.0)), 0.8, loop=False)])
    assert still.distance(np.array([[2.0, 2.5], [5.0, 6.0]])) == pytest.approx([0.5, 5.0])
    assert still.follow(np.array([2.0, 2.0]), np.array([0.8, 0.0]), np.array([1.0])) is None


def test_supervisor_stops_for_a_walker_who_turns_at_the_robot():
    """The robot waits 0.6 m past the corner, beside the east side of the loop; a worker 1 m
    before the corner walks east. Straight on, she passes south of it; round the corner she
    walks into it. With walkway prediction the supervisor refuses to drive alongside."""
    pose = Pose2D(7.4, 1.6, np.pi / 2)
    person = [_track([6.4, 0.6], [0.8, 0.0])]
    plain = SafetySupervisor(SafetyConfig(walkway_prediction=False, evade=False), FIELD)
    aware = SafetySupervisor(SafetyConfig(evade=False), FIELD)
    g_plain, _ = plain.person_gap(0.0, 0.0, pose, person, 0.0, horizon=3.0)
    g_aware, _ = aware.person_gap(0.0, 0.0, pose, person, 0.0, horizon=3.0)
    assert g_plain > 0.3  # constant velocity: she walks on east, well clear
    assert g_aware < 0.0  # along her walk: she reaches the robot within 3 s


def _numpy_follow(w: Walkways, p, v, dt):
    """Walkways.follow written with numpy (its form before the compiled kernel)."""
    vx, vy = float(v[0]), float(v[1])
    speed = float(np.hypot(vx, vy))
    if speed < w.min_speed or not len(w._len):
        return None
    rx, ry = float(p[0]) - w._a[:, 0], float(p[1]) - w._a[:, 1]
    s = np.minimum(np.maximum(rx * w._d[:, 0] + ry * w._d[:, 1], 0.0), w._len)
    ox, oy = rx - s * w._d[:, 0], ry - s * w._d[:, 1]
    ok = (ox * ox + oy * oy <= w.snap_m**2) & (
        w._d[:, 0] * vx + w._d[:, 1] * vy >= w.min_cos * speed
    )
    dist = np.where(ok, ox * ox + oy * oy, np.inf)
    j = int(np.argmin(dist))
    if not np.isfinite(dist[j]):
        return None
    k = int(w._path[j])
    cum = w._cums[k]
    pos = (float(w._s0[j]) + float(s[j]) + speed * dt) % cum[-1]
    i = np.clip(np.searchsorted(cum, pos, side="right") - 1, 0, len(cum) - 2) + int(w._first[k])
    return w._a[i] + (pos - w._s0[i])[:, None] * w._d[i]


def test_compiled_follow_equals_the_numpy_form():
    """Random tracks near and far from three walks (a loop, a walk there and back, a walk with
    a repeated waypoint): the same match and the same positions as the numpy form."""
    paths = [
        LOOP,
        PersonPath(((1.0, 3.0), (6.0, 3.0), (6.0, 4.0)), 0.6, loop=False),
        PersonPath(((2.0, 1.0), (2.0, 1.0), (2.0, 5.0)), 0.6, loop=True),
    ]
    w = Walkways(paths)
    rng = np.random.default_rng(7)
    dt = 0.1 * np.arange(0, 61)
    matched = 0
    for _ in range(400):
        p = rng.uniform([0, 0], [8, 6])
        v = rng.uniform(-1.2, 1.2, 2)
        got, want = w.follow(p, v, dt), _numpy_follow(w, p, v, dt)
        assert (got is None) == (want is None)
        if got is not None:
            matched += 1
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert matched >= 20

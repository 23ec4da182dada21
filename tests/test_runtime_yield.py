"""Yielding before a people's walkway: hold while a person is predicted to reach the crossing,
go while the person walks away."""

from __future__ import annotations

import numpy as np
from runtime_support import FakeClock

from ugv_stack.field import field_from_dict
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.perception.tracker import Track
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.runtime import GoalProgress, Runtime, RuntimeConfig

# 8 m x 12 m; a worker walks x = 4 m between y = 0.6 and 11.4 m, there and back.
ALLEY = field_from_dict(
    {
        "name": "alley",
        "size": [8.0, 12.0],
        "people": [{"waypoints": [[4.0, 0.6], [4.0, 11.4]], "speed": 0.8, "loop": False}],
    }
)


def _progress() -> GoalProgress:
    path = np.column_stack([np.arange(3.0, 6.01, 0.1), np.full(31, 3.0)])
    return GoalProgress(Goal("g", 6.0, 3.0, "P"), path, 3.0, 0.0, 100.0)


def _walker(y: float, vy: float) -> Track:
    cov = np.diag([0.01, 0.01, 0.04, 0.04])
    return Track(1, np.array([4.0, y]), np.array([0.0, vy]), cov, True, 2.0, 0.0, 10, 0.0)


def _rt(**cfg) -> Runtime:
    return Runtime(HeadingPolicy(), ALLEY, RuntimeConfig(**cfg), clock=FakeClock())


def test_hold_while_a_walker_comes_towards_the_crossing():
    rt = _rt()
    pose = Pose2D(3.35, 3.0, 0.0)  # 0.1 m before the walkway's edge (x = 3.45 m)
    assert rt._must_yield(pose, _progress(), [_walker(1.0, 0.8)], 0.0)  # 2 m away, coming
    assert not rt._must_yield(pose, _progress(), [_walker(4.2, 0.8)], 0.0)  # past, walking off
    assert not rt._must_yield(pose, _progress(), [], 0.0)
    # The radius-only rule (horizon 0) holds for the walker walking off too.
    assert _rt(yield_horizon_s=0.0)._must_yield(pose, _progress(), [_walker(4.2, 0.8)], 0.0)


def test_no_hold_inside_the_walkway_or_far_from_it():
    rt = _rt()
    coming = [_walker(1.0, 0.8)]
    assert not rt._must_yield(Pose2D(4.0, 3.0, 0.0), _progress(), coming, 0.0)  # already in it
    # 1.45 m before the walkway: the entry is beyond yield_lookahead_m (0.7 m).
    assert not rt._must_yield(Pose2D(2.0, 3.0, 0.0), _progress(), coming, 0.0)

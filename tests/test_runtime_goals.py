"""The runtime's goal state machine, fed hand-built Odometry / Imu / Scan messages at 10 Hz."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runtime_support import OPEN_FIELD, START, T0, FakeClock, Feeder, imu, odom, scan

from ugv_stack.messages import Goal, Pose2D
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.runtime import Runtime, RuntimeConfig
from ugv_stack.safety.types import ActionType

GOAL = Goal("g-ahead", START.x + 1.0, START.y, "P1")  # 1 m straight ahead, open ground


def _runtime(policy=None, **cfg) -> Runtime:
    return Runtime(policy or HeadingPolicy(), OPEN_FIELD, RuntimeConfig(**cfg), clock=FakeClock())


def _states(outs) -> list[tuple[str, str, str]]:
    return [(s.goal_id, s.state, s.reason) for o in outs for s in o.statuses]


def test_goal_ahead_is_driven_reached_then_sprayed():
    rt = _runtime()
    f = Feeder(rt)
    f.warmup()
    assert [(s.state, s.reason) for s in rt.set_goal(GOAL, f.t)] == [("active", "")]
    outs = f.run(20.0, until=lambda o: any(s.state == "sprayed" for s in o.statuses))
    states = _states(outs)
    assert [s[1] for s in states] == ["reached", "sprayed"], states
    k_reached = next(i for i, o in enumerate(outs) if o.statuses)
    # Until reached, the policy drove and the supervisor let its command through unchanged.
    for o in outs[:k_reached]:
        assert o.policy_cmd is not None and o.decision.action == ActionType.NONE
        assert (o.cmd.v, o.cmd.w) == (o.policy_cmd.v, o.policy_cmd.w)
    assert max(o.cmd.v for o in outs) > 0.2
    # "reached" exactly when the odometry pose came within the tolerance (0.12 m by default).
    tol = rt.cfg.goal_tolerance_m
    d = [math.hypot(GOAL.x - o.pose.x, GOAL.y - o.pose.y) for o in outs]
    assert d[k_reached] <= tol < d[k_reached - 1]
    # Spraying: standstill (no policy call, zero command) for spray_s, then "sprayed".
    t_reached = outs[k_reached].statuses[0].stamp
    t_sprayed = outs[-1].statuses[0].stamp
    assert t_sprayed - t_reached == pytest.approx(1.0, abs=1e-3)
    for o in outs[k_reached:]:
        assert o.policy_cmd is None and (o.cmd.v, o.cmd.w) == (0.0, 0.0)
    assert rt.goal is None and rt.bad_messages == 0
    assert rt.events == []  # nothing to intervene on, and spraying is not an intervention
    # With the goal done the loop keeps sending stops.
    after = f.tick()
    assert after.statuses == [] and (after.cmd.v, after.cmd.w) == (0.0, 0.0)


@pytest.mark.parametrize("t0", [T0, 4321.987])
def test_reached_and_sprayed_follow_the_odometry_pose(t0):
    """Odometry creeping at 0.12 m/s whatever the command: "reached" on the first tick at which
    the odometry is within the 0.2 m tolerance set here, "sprayed" spray_s (1 s, ten ticks)
    later, whatever rounding the stamps carry."""
    rt = _runtime(goal_tolerance_m=0.2)
    t = t0
    for k in range(10):
        t = t0 + 0.05 * k
        rt.handle(odom(t, START))
        rt.handle(scan(t))
    rt.set_goal(GOAL, t)
    seen, dist_at = [], []
    for k in range(1, 120):
        for j in (1, 2):
            ts = t + 0.1 * (k - 1) + 0.05 * j
            x = START.x + 0.12 * (ts - t)
            rt.handle(odom(ts, Pose2D(x, START.y, 0.0), 0.12, 0.0))
            rt.handle(imu(ts))
            if j == 2 and k % 2 == 0:
                rt.handle(scan(ts))
        out = rt.tick(ts)
        seen += [(s.state, round(s.stamp - t, 3)) for s in out.statuses]
        dist_at.append(GOAL.x - x)
        if out.statuses and out.statuses[-1].state == "sprayed":
            break
    first = next(i for i, d in enumerate(dist_at) if d <= 0.2 + 1e-9)
    t_reached = round(0.1 * (first + 1), 3)
    assert seen == [("reached", t_reached), ("sprayed", round(t_reached + 1.0, 3))]


@pytest.mark.parametrize(
    "x, y, reason",
    [
        (6.0, 1.4, "in_clearance"),  # on a plant of the crop row
        (6.0 + 0.08 + 0.12, 2.0, "in_clearance"),  # 0.12 m from a plant's surface (< 0.155)
        (3.0 + 0.5 + 0.15 + 0.1, 3.0, "in_clearance"),  # 0.10 m beside a stone
        (-0.5, 2.0, "outside_field"),
        (4.0, 4.5, "outside_field"),
        (math.nan, 2.0, "outside_field"),
        (3.0, 3.0, "no_path"),  # inside the ring of stones
    ],
)
def test_unservable_goals_fail_with_their_reason(x, y, reason):
    rt = _runtime()
    f = Feeder(rt)
    f.warmup()
    st = rt.set_goal(Goal("bad", x, y), f.t)
    assert [(s.goal_id, s.state, s.reason) for s in st] == [("bad", "failed", reason)]
    assert rt.goal is None
    out = f.tick()
    assert out.policy_cmd is None and (out.cmd.v, out.cmd.w) == (0.0, 0.0)


def test_a_stuck_robot_fails_on_the_time_limit():
    rt = _runtime(time_limit_slack_s=0.5)
    f = Feeder(rt, frozen=True)  # wheels spin, odometry says the robot does not move
    f.warmup()
    t0 = f.t
    rt.set_goal(GOAL, t0)
    limit = 3.0 * rt.goal.shortest_m / 0.22 + 0.5
    outs = f.run(limit + 1.0, until=lambda o: bool(o.statuses))
    assert _states(outs) == [("g-ahead", "failed", "time_limit")]
    assert outs[-1].statuses[0].stamp - t0 == pytest.approx(limit, abs=0.11)
    assert all(o.policy_cmd is not None for o in outs[:-1])  # it kept trying until then
    assert rt.goal is None and (outs[-1].cmd.v, outs[-1].cmd.w) == (0.0, 0.0)


def test_cancel_stops_the_robot_and_only_matches_the_active_goal():
    rt = _runtime()
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    assert f.run(1.0)[-1].cmd.v > 0.05
    assert rt.cancel("some-other-goal", f.t) == []
    assert rt.goal is not None
    st = rt.cancel(GOAL.goal_id, f.t)
    assert [(s.state, s.goal_id) for s in st] == [("cancelled", GOAL.goal_id)]
    assert rt.goal is None and rt.cancel(GOAL.goal_id, f.t) == []
    outs = f.run(1.0)
    assert all(o.policy_cmd is None and (o.cmd.v, o.cmd.w) == (0.0, 0.0) for o in outs)
    assert _states(outs) == []


def test_no_odometry_means_no_goal_and_a_stop():
    rt = _runtime()
    f = Feeder(rt, odometry=False)  # scans only
    f.warmup()
    assert [(s.state, s.reason) for s in rt.set_goal(GOAL, f.t)] == [("failed", "no_odometry")]
    out = f.tick()
    assert (out.cmd.v, out.cmd.w) == (0.0, 0.0) and out.pose is None


def test_stale_odometry_refuses_a_new_goal():
    rt = _runtime()
    f = Feeder(rt)
    f.warmup()
    f.odometry = False
    f.run(0.5)  # 0.5 s without odometry (> the 0.3 s timeout)
    assert [(s.state, s.reason) for s in rt.set_goal(GOAL, f.t)] == [("failed", "no_odometry")]


def test_lost_odometry_never_counts_as_reached():
    """The EKF extrapolates the last speed for up to 1 s; that must not make a goal "reached"."""
    rt = _runtime()
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    f.run(20.0, until=lambda o: math.hypot(GOAL.x - f.pose.x, GOAL.y - f.pose.y) < 0.36)
    assert f.v > 0.2  # at full speed 0.36 m short: 1 s of extrapolation would "arrive"
    f.odometry = False
    outs = f.run(4.0, until=lambda o: bool(o.statuses))
    assert _states(outs) == [("g-ahead", "failed", "no_odometry")]
    assert math.hypot(GOAL.x - f.pose.x, GOAL.y - f.pose.y) > 0.2  # truly short of the goal
    stopped = [o for o in outs if o.decision.rule == "odom_timeout"]
    assert stopped and all((o.cmd.v, o.cmd.w) == (0.0, 0.0) for o in stopped)
    # Failed after odom_lost_s (2 s) without odometry, not at the time limit.
    assert len(outs) <= 21


def test_new_goal_does_not_cut_a_protective_hold_short():
    """After a protective-field stop the way must be clear for hold_time (1 s), new goal or not."""
    rt = _runtime(policy=lambda obs: (0.15, 0.0))
    f = Feeder(rt, frozen=True)
    # A wall 0.2 m ahead (too wide to be a person): inside the protective field.
    ang = (np.arange(360) * math.pi / 180 + math.pi) % (2 * math.pi) - math.pi
    f.scan_ranges = np.where(np.abs(ang) < math.radians(70), 0.2 / np.cos(ang), np.inf)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    outs = f.run(0.6)
    assert {o.decision.rule for o in outs} == {"protective_field"}
    t_violation = outs[-1].cmd.stamp
    f.scan_ranges = None  # the wall is gone
    outs = f.run(0.5)
    assert {o.decision.rule for o in outs} == {"hold"}
    rt.set_goal(Goal("g2", GOAL.x, GOAL.y + 0.5), f.t)  # a new goal half-way through the hold
    outs = f.run(2.0, until=lambda o: o.cmd.v > 0.0)
    moved = outs[-1]
    assert moved.cmd.v > 0.0 and moved.decision.rule == "none"
    assert all(o.decision.rule == "hold" and o.cmd.v == 0.0 for o in outs[:-1])
    assert moved.cmd.stamp - t_violation >= 1.0 - 1e-6

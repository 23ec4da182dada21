"""The runtime under bad input: malformed messages, a failing policy, stale sensors; the executed
command fed back to the policy; the same messages give the same commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runtime_support import OPEN_FIELD, START, FakeClock, Feeder, odom, scan

from ugv_stack.messages import Goal, Header, Imu, Odometry, Pose2D, Scan, Twist
from ugv_stack.policy.heuristic import HeadingPolicy
from ugv_stack.policy.observation import twist_to_action
from ugv_stack.runtime import Runtime, RuntimeConfig

GOAL = Goal("g", START.x + 2.0, START.y, "P1")


def _driving(policy=None, **cfg) -> tuple[Runtime, Feeder]:
    """A runtime driving toward GOAL for 1 s in the open."""
    rt = Runtime(policy or HeadingPolicy(), OPEN_FIELD, RuntimeConfig(**cfg), clock=FakeClock())
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    f.run(1.0)
    assert f.outputs[-1].cmd.v > 0.1
    return rt, f


def _bad_messages(t: float) -> list:
    inc = 2 * math.pi / 360
    inf = np.full(360, np.inf)

    def sc(ranges=inf, stamp=t, amin=0.0, ainc=inc, header=True, rmin=0.12):
        h = Header(stamp, "base_scan") if header else None
        return Scan(h, amin, amin + 359 * inc, ainc, rmin, 3.5, ranges)

    return [
        sc(ranges=None),
        sc(ranges="not ranges"),
        sc(ranges=5.0),
        sc(ranges=np.array(["x"] * 360)),
        sc(ranges=np.zeros((360, 2))),
        sc(ranges=np.full((360, 1), np.inf)),
        sc(ranges=np.full(360, 1.0 + 1.0j)),
        sc(ranges=[1.0, None, 2.0]),
        sc(stamp=math.nan),
        sc(stamp="yesterday"),
        sc(amin=math.nan),
        sc(ainc=math.inf),
        sc(rmin=None),
        sc(header=False),
        Odometry(Header(t, "odom"), None, 0.1, 0.0),
        Odometry(Header(t, "odom"), Pose2D(math.nan, 1.0, 0.0), 0.1, 0.0),
        Odometry(Header(t, "odom"), Pose2D("a", 1.0, 0.0), 0.1, 0.0),
        Odometry(Header(None, "odom"), Pose2D(1.0, 1.0, 0.0), 0.1, 0.0),
        Odometry(Header(t, "odom"), Pose2D(1.0, 1.0, 0.0), math.inf, 0.0),
        Imu(Header(t, "imu_link"), math.nan),
        Imu(Header(t, "imu_link"), "fast"),
        Imu(Header(t, "imu_link"), 0.0, wz_variance=None),
        None,
        "a scan",
        42,
        Twist(0.1, 0.0),
        object(),
    ]


def test_malformed_messages_are_counted_and_never_raise():
    rt, f = _driving()
    good_clean, good_stamp = rt.clean, rt.scan_stamp
    bad = _bad_messages(f.t)
    for i, m in enumerate(bad):
        before = rt.bad_messages
        rt.handle(m)  # must not raise
        assert rt.bad_messages == before + 1, (i, m)
    # A malformed scan changes nothing: the last good scan is still the one in use.
    assert rt.clean is good_clean and rt.scan_stamp == good_stamp
    out = rt.tick(f.t)
    assert out.cmd.is_finite() and out.cmd.v > 0.1  # nothing malformed reached the estimate
    # ... and the loop goes on as before.
    outs = f.run(1.0)
    assert all(o.cmd.v > 0.1 for o in outs) and rt.bad_messages == len(bad)


def test_nan_beams_are_not_malformed_but_stop_the_robot():
    """REP-117: NaN beams are invalid beams of a valid scan; every sector unknown -> stop."""
    rt, f = _driving()
    f.scan_ranges = np.full(360, np.nan)
    outs = f.run(0.5)
    assert rt.bad_messages == 0
    assert rt.sectors.unknown.all()
    assert outs[-1].decision.rule == "unknown_sector" and outs[-1].cmd.v == 0.0
    assert all(o.cmd.is_finite() for o in outs)


def test_late_duplicate_and_out_of_order_odometry_are_not_malformed():
    rt, f = _driving()
    t = f.t
    rt.handle(odom(t, f.pose, f.v))  # duplicate
    rt.handle(odom(t - 0.02, f.pose, f.v))  # out of order, within the history
    rt.handle(odom(t - 0.4, START))  # late
    assert rt.bad_messages == 0


@pytest.mark.parametrize(
    "policy",
    [
        lambda obs: (math.nan, 0.5),
        lambda obs: (0.1, math.inf),
        lambda obs: (5.0, 0.0),  # out of range
        lambda obs: None,
        lambda obs: (0.1,),
        lambda obs: ("fast", "left"),
        lambda obs: 1 / 0,
    ],
    ids=["nan", "inf", "out_of_range", "none", "one_value", "strings", "raises"],
)
def test_a_failing_policy_gives_a_finite_stop(policy):
    rt = Runtime(policy, OPEN_FIELD, RuntimeConfig(), clock=FakeClock())
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    outs = f.run(0.5)
    for o in outs:
        assert o.cmd.is_finite() and (o.cmd.v, o.cmd.w) == (0.0, 0.0)
        assert o.decision.rule == "bad_command"
    assert [e.rule for e in rt.events] == ["bad_command"]  # one event when it began
    assert np.allclose(rt.prev_action, [-1.0, 0.0])  # the executed stop, not the bad output


@pytest.mark.parametrize("policy", [lambda obs: (math.nan, 0.5), lambda obs: 1 / 0])
def test_a_failing_policy_without_supervisor_gives_zero(policy):
    rt = Runtime(policy, OPEN_FIELD, RuntimeConfig(use_supervisor=False), clock=FakeClock())
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    for o in f.run(0.3):
        assert o.decision is None and (o.cmd.v, o.cmd.w) == (0.0, 0.0)


def test_stale_scan_stops_the_robot():
    rt, f = _driving()
    f.scans = False
    outs = f.run(1.0)
    age = [o.cmd.stamp - rt.scan_stamp for o in outs]
    for o, a in zip(outs, age, strict=True):
        if a > 0.5 + 1e-6:
            assert o.decision.rule == "scan_timeout" and (o.cmd.v, o.cmd.w) == (0.0, 0.0)
        else:
            assert o.cmd.v > 0.1
    assert any(a > 0.5 for a in age) and any(a <= 0.5 for a in age)
    assert "scan_timeout" in [e.rule for e in rt.events]
    f.scans = True  # scans come back: the robot drives on
    assert f.run(0.5)[-1].cmd.v > 0.1


def test_without_supervisor_the_policy_command_passes_through():
    """A return 0.2 m ahead stops the robot with the supervisor, not without it."""
    ranges = np.full(360, np.inf)
    ranges[:4] = ranges[-4:] = 0.2
    cmds = {}
    for sup in (True, False):
        rt = Runtime(
            lambda obs: (0.2, 0.3), OPEN_FIELD, RuntimeConfig(use_supervisor=sup), clock=FakeClock()
        )
        f = Feeder(rt, frozen=True, scan_ranges=ranges)
        f.warmup()
        rt.set_goal(GOAL, f.t)
        cmds[sup] = [(o.cmd.v, o.cmd.w, o.decision is None) for o in f.run(0.5)]
    assert all(c == (0.0, 0.0, False) for c in cmds[True])
    assert all(c == (0.2, 0.3, True) for c in cmds[False])


def test_previous_action_in_the_observation_is_the_executed_command():
    seen: list[np.ndarray] = []

    def policy(obs):
        seen.append(obs.copy())
        return 0.22, 0.4

    rt = Runtime(policy, OPEN_FIELD, RuntimeConfig(), clock=FakeClock())
    f = Feeder(rt, frozen=True)
    # A wall 0.35 m ahead (too wide to be a person): in the slowdown band, so the supervisor
    # halves the command.
    ang = (np.arange(360) * math.pi / 180 + math.pi) % (2 * math.pi) - math.pi
    f.scan_ranges = np.where(np.abs(ang) < math.radians(70), 0.35 / np.cos(ang), np.inf)
    f.warmup()
    rt.set_goal(GOAL, f.t)
    outs = f.run(1.0)
    executed = [(o.cmd.v, o.cmd.w) for o in outs]
    assert {o.decision.rule for o in outs} == {"slowdown"}
    assert executed[-1] == pytest.approx((0.11, 0.2))  # scaled, curvature kept
    np.testing.assert_allclose(seen[0][-2:], [0.0, 0.0])  # nothing executed before the first
    for obs, (v, w) in zip(seen[1:], executed[:-1], strict=True):
        np.testing.assert_allclose(obs[-2:], twist_to_action(v, w), atol=1e-6)


def _replay(seed: int) -> list[tuple]:
    """A fixed message sequence (independent of the commands) with obstacles coming and going."""
    rng = np.random.default_rng(seed)
    rt = Runtime(HeadingPolicy(), OPEN_FIELD, RuntimeConfig(), clock=FakeClock())
    t = 1.7e9
    rt.handle(odom(t, START))
    rt.set_goal(GOAL, t)
    out = []
    for k in range(1, 80):
        ts = t + 0.1 * k
        x = START.x + 0.02 * k
        for dt in (-0.05, 0.0):
            rt.handle(odom(ts + dt, Pose2D(x + 0.2 * dt, START.y, 0.01 * k), 0.2, 0.01))
        if k % 2 == 0:
            r = np.where(rng.random(360) < 0.05, rng.uniform(0.15, 3.0, 360), np.inf)
            if 30 <= k < 40:
                r[rng.integers(0, 360, 20)] = np.nan
            rt.handle(scan(ts, r))
        o = rt.tick(ts)
        out.append((o.cmd.v, o.cmd.w, o.decision.rule, tuple(s.state for s in o.statuses)))
    return out


def test_same_messages_give_the_same_commands():
    a, b = _replay(3), _replay(3)
    assert a == b
    assert len({r[2] for r in a}) >= 2  # the supervisor acted on some ticks, not on others
    assert _replay(4) != a


def test_odometry_restarting_at_its_origin_keeps_the_field_pose():
    """turtlebot3_node restarted under a running runtime: odometry jumps from (3.0, 1.0, 0.5)
    back to (0, 0, 0) while the robot stands still. After the EKF's reset the runtime re-anchors
    map -> odom so the robot stays where it is in the field (without it, the field pose would
    jump by over 3 m and the crop rule would guard the wrong plants)."""
    from ugv_stack.field import DEMO_FIELD, load_field

    rt = Runtime(HeadingPolicy(), load_field(DEMO_FIELD), RuntimeConfig(localise=False))
    rt.map_from_odom = Pose2D(-1.9, 1.0, 0.0)  # odom (3.0, 1.0) is field (1.1, 2.0)
    t = 100.0
    for _ in range(20):
        t += 0.05
        rt.handle(Odometry(Header(t, "odom"), Pose2D(3.0, 1.0, 0.5), 0.0, 0.0))
    before = rt._to_map(rt.ekf.pose())
    assert (before.x, before.y) == pytest.approx((1.1, 2.0), abs=0.01)
    for _ in range(10):
        t += 0.05
        rt.handle(Odometry(Header(t, "odom"), Pose2D(0.0, 0.0, 0.0), 0.0, 0.0))
    assert rt.ekf.counters.resets == 2 and rt.odometry_restarts == 1
    after = rt._to_map(rt.ekf.pose())
    assert (after.x, after.y, after.yaw) == pytest.approx(
        (before.x, before.y, before.yaw), abs=0.02
    )
    # A robot that had only turned (odom 0.05 m from its origin, heading 1.5 rad) whose
    # odometry restarts: the heading jump alone is a restart too.
    rt2 = Runtime(HeadingPolicy(), load_field(DEMO_FIELD), RuntimeConfig(localise=False))
    rt2.map_from_odom = Pose2D(1.05, 2.0, 0.0)
    for _ in range(20):
        t += 0.05
        rt2.handle(Odometry(Header(t, "odom"), Pose2D(0.05, 0.0, 1.5), 0.0, 0.0))
    turned = rt2._to_map(rt2.ekf.pose())
    for _ in range(10):
        t += 0.05
        rt2.handle(Odometry(Header(t, "odom"), Pose2D(0.0, 0.0, 0.0), 0.0, 0.0))
    assert rt2.odometry_restarts == 1
    back = rt2._to_map(rt2.ekf.pose())
    assert (back.x, back.y, back.yaw) == pytest.approx((turned.x, turned.y, turned.yaw), abs=0.02)
    # A re-initialisation elsewhere (not at the origin) is left to the odometry.
    for _ in range(10):
        t += 0.05
        rt.handle(Odometry(Header(t, "odom"), Pose2D(2.0, 2.0, 0.0), 0.0, 0.0))
    assert rt.ekf.counters.resets == 3 and rt.odometry_restarts == 1


def test_a_recovery_creep_waits_while_the_runtime_yields_at_a_walkway():
    """The creep drives forward; yielding before a walkway (a person about to cross) holds
    it. Backing up and turning still run (they do not enter the walkway)."""
    rt = Runtime(HeadingPolicy(), OPEN_FIELD, RuntimeConfig(), clock=FakeClock())
    f = Feeder(rt)
    f.warmup()
    rt.set_goal(Goal("g", 4.0, 1.5, "x"), f.t)
    f.tick()
    g = rt.goal
    rt._must_yield = lambda *a: True  # a person about to cross the walkway ahead
    g.recovery, g.recovery_again = ("creep", f.t + 2.0), True
    out = f.tick()
    assert out.policy_cmd.v == 0.0 and g.recovery is not None and g.recovery[0] == "creep"
    g.recovery = ("backup", f.t + 2.0)
    out = f.tick()
    assert out.policy_cmd.v < 0.0  # backing up is not held
    rt._must_yield = lambda *a: False
    g.recovery = ("creep", f.t + 2.0)
    out = f.tick()
    assert out.policy_cmd.v == pytest.approx(rt.cfg.recovery_creep_mps)

"""Fault injection: bad scans, frozen odometry, time jumps, NaN policies, malformed inputs.

The supervisor must never raise, must always return a finite twist, and must stop where the
inputs cannot be trusted.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from helpers_safety import inputs, raycast, state
from hypothesis import given, settings
from hypothesis import strategies as st

from ugv_stack.field import load_field
from ugv_stack.messages import Header, Pose2D, Scan, Twist
from ugv_stack.perception.scan import clean_scan, scan_sectors
from ugv_stack.perception.tracker import Track
from ugv_stack.safety.supervisor import SafetyInputs, SafetySupervisor
from ugv_stack.safety.types import ActionType, Rule

NOW = 10.0


def _with_ranges(ranges) -> Scan:
    base = raycast([])
    n = len(ranges)
    inc = 2 * math.pi / max(n, 1)
    return dataclasses.replace(
        base, ranges=np.asarray(ranges, float), angle_increment=inc, angle_max=-math.pi + inc * n
    )


def test_nan_scan_blocks_travel_but_not_turning():
    sv = SafetySupervisor()
    inp = inputs(_with_ranges(np.full(360, np.nan)))
    d = sv.decide(Twist(0.1, 0.0), inp, NOW)
    assert d.stopped and d.rule == Rule.UNKNOWN_SECTOR
    assert sv.decide(Twist(0.0, 1.0), inp, NOW).action == ActionType.NONE


def test_neg_inf_beams_are_obstacles():
    r = np.full(360, np.inf)
    r[175:185] = -np.inf  # "too close" straight ahead (beam 180 is 0 rad)
    d = SafetySupervisor().decide(Twist(0.1, 0.0), inputs(_with_ranges(r)), NOW)
    assert d.stopped and d.rule == Rule.PROTECTIVE_FIELD


def test_all_inf_scan_is_free():
    d = SafetySupervisor().decide(Twist(0.2, 0.0), inputs(_with_ranges(np.full(360, np.inf))), NOW)
    assert d.action == ActionType.NONE and d.twist.v == 0.2


def test_empty_scan_stops():
    d = SafetySupervisor().decide(Twist(0.1, 0.0), inputs(_with_ranges([])), NOW)
    assert d.stopped and d.rule == Rule.SCAN_INVALID


def test_frozen_odometry_stops():
    sv = SafetySupervisor()
    last_odom = NOW
    stopped = None
    for k in range(20):
        t = NOW + 0.05 * k
        inp = inputs(now=t, odom_age=t - last_odom)  # odometry stopped arriving at NOW
        d = sv.decide(Twist(0.1, 0.0), inp, t)
        if d.stopped:
            stopped = t - NOW
            assert d.rule == Rule.ODOM_TIMEOUT
            break
    assert stopped is not None and 0.3 < stopped <= 0.351


def test_time_jump_backwards_stops_then_recovers():
    sv = SafetySupervisor()
    assert sv.decide(Twist(0.1, 0.0), inputs(now=NOW), NOW).action == ActionType.NONE
    back = NOW - 5.0
    d = sv.decide(Twist(0.1, 0.0), inputs(now=back), back)
    assert d.stopped and d.rule == Rule.CLOCK
    # Inputs restamped on the new clock are trusted again on the next tick.
    d = sv.decide(Twist(0.1, 0.0), inputs(now=back + 0.05), back + 0.05)
    assert d.action == ActionType.NONE


def test_time_jump_forward_stops_on_stale_inputs():
    sv = SafetySupervisor()
    inp = inputs(now=NOW)
    assert sv.decide(Twist(0.1, 0.0), inp, NOW).action == ActionType.NONE
    d = sv.decide(Twist(0.1, 0.0), inp, NOW + 100.0)  # same inputs, clock leapt ahead
    assert d.stopped and d.rule in (Rule.CMD_TIMEOUT, Rule.SCAN_TIMEOUT, Rule.ODOM_TIMEOUT)
    assert {a.rule for a in d.active} >= {Rule.CMD_TIMEOUT, Rule.SCAN_TIMEOUT, Rule.ODOM_TIMEOUT}


def test_nan_policy_every_tick_never_moves():
    sv = SafetySupervisor()
    rng = np.random.default_rng(3)
    for k in range(50):
        t = NOW + 0.05 * k
        v = float(rng.choice([np.nan, np.inf, -np.inf, 0.1]))
        w = float(rng.choice([np.nan, 0.2]))
        d = sv.decide(Twist(v, w), inputs(now=t), t)
        assert d.twist.is_finite()
        if math.isfinite(v) and math.isfinite(w):
            assert d.action == ActionType.NONE and d.twist.v == v
        else:
            assert d.stopped and d.rule == Rule.BAD_COMMAND and d.twist.v == d.twist.w == 0.0


def test_no_inputs_fails_closed():
    sv = SafetySupervisor()
    for inp in (None, SafetyInputs()):
        d = sv.decide(Twist(0.1, 0.0), inp, NOW)
        assert d.stopped and d.twist == Twist(0.0, 0.0, NOW)
    d = sv.decide(Twist(0.1, 0.0), inputs(), math.nan)
    assert d.stopped and d.rule == Rule.CLOCK and d.twist.is_finite()


def test_non_finite_state_and_tracks():
    sv = SafetySupervisor(field=load_field("deploy/fields/demo_field.yaml"))
    bad_state = dataclasses.replace(inputs(), state=state(Pose2D(math.nan, 1.0, 0.0), NOW))
    d = sv.decide(Twist(0.1, 0.0), bad_state, NOW)
    assert d.stopped and d.rule == Rule.STATE_INVALID
    nan_track = Track(1, np.array([np.nan, 0.0]), np.zeros(2), np.eye(4), True, 1.0, NOW, 5, NOW)
    d = sv.decide(Twist(0.1, 0.0), inputs(pose=Pose2D(0.5, 0.5, 0.0), people=[nan_track]), NOW)
    assert d.stopped and d.rule == Rule.PERSON
    odd = Track(2, np.zeros(3), np.zeros(2), np.eye(2), True, 1.0, NOW, 5, NOW)  # wrong shapes
    d = sv.decide(Twist(0.1, 0.0), inputs(pose=Pose2D(0.5, 0.5, 0.0), people=[odd]), NOW)
    assert d.stopped and d.twist.is_finite()


floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 0.1, -0.1, 1e308, -1e-300]),
)


@settings(max_examples=150, deadline=None)
@given(
    ranges=st.lists(floats, max_size=50),
    angle_min=floats,
    inc=floats,
    rmin=floats,
    rmax=floats,
    v=floats,
    w=floats,
    pose=st.tuples(floats, floats, floats),
    ages=st.tuples(floats, floats, floats, floats),
    goal=st.one_of(st.none(), st.tuples(floats, floats)),
    now=floats,
)
def test_fuzz_never_crashes_and_stops_on_bad_inputs(
    ranges, angle_min, inc, rmin, rmax, v, w, pose, ages, goal, now
):
    scan = Scan(Header(0.0), angle_min, angle_min, inc, rmin, rmax, np.array(ranges, float))
    with np.errstate(all="ignore"):  # overflowing angles are the point of the test
        clean = clean_scan(scan)
        sectors = scan_sectors(clean)
    t = now
    inp = SafetyInputs(
        state=state(Pose2D(*pose), 0.0),
        clean=clean,
        sectors=sectors,
        scan_stamp=t - ages[0],
        odom_stamp=t - ages[1],
        cmd_stamp=t - ages[2],
        loop_duration=ages[3],
        goal=goal,
        cmd_new=True,
    )
    sv = SafetySupervisor(field=load_field("deploy/fields/demo_field.yaml"))
    d = sv.decide(Twist(v, w), inp, now)
    assert d.twist.is_finite()
    assert abs(d.twist.v) <= 0.22 * 1.05 + 1e-12 and abs(d.twist.w) <= 2.84 * 1.05 + 1e-12
    untrusted = (
        not all(math.isfinite(x) for x in (v, w, now, *pose))
        or len(clean.angles) == 0
        or not np.all(np.isfinite(clean.angles))
    )
    if untrusted:
        assert d.stopped

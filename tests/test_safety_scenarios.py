"""Scenario tests for the safety supervisor, one per fail-safe rule (after Nav2's tests)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers_safety import inputs, raycast

from ugv_stack.field import CropRow, FieldMap, load_field
from ugv_stack.messages import Pose2D, Twist
from ugv_stack.perception.tracker import Track
from ugv_stack.safety.geometry import stopping_distance
from ugv_stack.safety.supervisor import SafetyConfig, SafetyInputs, SafetySupervisor
from ugv_stack.safety.types import ActionType, Rule

NOW = 10.0
CFG = SafetyConfig()
FRONT = CFG.footprint_radius + CFG.lateral_margin  # footprint front (inflated) [m]
POST_R = 0.03  # a thin post [m]


def post_ahead(gap: float, y: float = 0.0):
    """A post whose surface is ``gap`` [m] ahead of the inflated footprint's front."""
    return raycast([(FRONT + gap + POST_R, y, POST_R)])


def decide(sv, cmd, inp, now=NOW):
    return sv.decide(cmd, inp, now)


def test_stop_obstacle_inside_protective_field():
    sv = SafetySupervisor()
    S = stopping_distance(0.22, CFG.t_response, CFG.a_brake, CFG.field_margin)
    d = decide(sv, Twist(0.22, 0.0), inputs(post_ahead(0.5 * S)))
    assert d.action == ActionType.STOP and d.rule == Rule.PROTECTIVE_FIELD
    assert d.twist.v == 0.0 and d.twist.w == 0.0
    # The field follows the speed: at a crawl the same post is outside it.
    slow = SafetySupervisor()
    d = decide(slow, Twist(0.02, 0.0), inputs(post_ahead(0.5 * S)))
    assert d.rule != Rule.PROTECTIVE_FIELD and d.twist.v > 0.0


def test_slowdown_in_band():
    cfg = SafetyConfig(approach_time=0.5)  # keep approach out of the way
    sv = SafetySupervisor(cfg)
    S = stopping_distance(0.2, cfg.t_response, cfg.a_brake, cfg.field_margin) + 0.2 * 0.05
    d = decide(sv, Twist(0.2, 0.0), inputs(post_ahead(S + 0.5 * cfg.slowdown_band)))
    assert d.action == ActionType.SLOWDOWN and d.rule == Rule.SLOWDOWN
    assert d.twist.v == pytest.approx(0.2 * cfg.slowdown_ratio)
    d = decide(sv, Twist(0.2, 0.0), inputs(post_ahead(S + cfg.slowdown_band + 0.05)))
    assert d.action == ActionType.NONE and d.twist.v == pytest.approx(0.2)


def test_approach_time_to_collision():
    cfg = SafetyConfig(slowdown_band=0.0)
    sv = SafetySupervisor(cfg)
    v = 0.22
    d = decide(sv, Twist(v, 0.3), inputs(post_ahead(0.2)))
    # Collision 0.2 m ahead (on the straight path; the arc bends a little) -> scale t_c / T.
    assert d.action == ActionType.APPROACH and d.rule == Rule.APPROACH
    t_c = 0.2 / v
    assert d.scale == pytest.approx(t_c / cfg.approach_time, abs=0.05)
    assert d.twist.w / d.twist.v == pytest.approx(0.3 / v)  # curvature kept
    # Closer obstacle -> smaller scale; beyond v * T -> no action.
    closer = decide(sv, Twist(v, 0.0), inputs(post_ahead(0.15)))
    assert 0.0 < closer.scale < d.scale
    far = decide(sv, Twist(v, 0.0), inputs(post_ahead(v * cfg.approach_time + 0.05)))
    assert far.action == ActionType.NONE


def test_source_timeout_stale_scan():
    sv = SafetySupervisor()
    d = decide(sv, Twist(0.1, 0.0), inputs(scan_age=0.6))
    assert d.stopped and d.rule == Rule.SCAN_TIMEOUT
    assert decide(sv, Twist(0.1, 0.0), inputs(scan_age=0.4)).action == ActionType.NONE
    d = decide(sv, Twist(0.1, 0.0), inputs(scan_age=-0.5))  # stamped in the future
    assert d.stopped and d.rule == Rule.SCAN_TIMEOUT


def test_source_timeout_stale_odom():
    sv = SafetySupervisor()
    d = decide(sv, Twist(0.1, 0.0), inputs(odom_age=0.35))
    assert d.stopped and d.rule == Rule.ODOM_TIMEOUT
    assert decide(sv, Twist(0.1, 0.0), inputs(odom_age=0.25)).action == ActionType.NONE


def test_resume_after_clear_hold_time():
    sv = SafetySupervisor()
    cmd = Twist(0.2, 0.0)
    t = NOW
    assert decide(sv, cmd, inputs(post_ahead(0.03), now=t), t).rule == Rule.PROTECTIVE_FIELD
    resumed = None
    for k in range(1, 60):  # the post is gone; 20 Hz ticks
        t = NOW + 0.05 * k
        d = decide(sv, cmd, inputs(now=t), t)
        if not d.stopped:
            resumed = t
            break
        assert d.rule == Rule.HOLD
    assert resumed is not None
    assert CFG.hold_time <= resumed - NOW <= CFG.hold_time + 0.051


def _person(pid, pos, vel, stamp, std=0.05):
    cov = np.diag([std**2, std**2, 0.05**2, 0.05**2])
    return Track(pid, np.array(pos, float), np.array(vel, float), cov, True, 2.0, stamp, 10, stamp)


def test_person_crossing_in_front():
    """A person walks across 1 m ahead at 1 m/s: stop while they are near the path."""
    sv = SafetySupervisor()
    cmd = Twist(0.2, 0.0)
    x_robot = 0.0
    rules = []
    min_gap_moving = math.inf
    dt = 0.05
    for k in range(160):
        t = NOW + dt * k
        py = -3.5 + 1.0 * (t - NOW)
        person = _person(1, (1.2, py), (0.0, 1.0), t)
        inp = inputs(now=t, pose=Pose2D(x_robot, 0.0, 0.0), people=[person])
        d = decide(sv, cmd, inp, t)
        rules.append(d.rule)
        if d.twist.v > 0:
            gap = math.hypot(1.2 - x_robot, py) - CFG.footprint_radius - 0.25
            min_gap_moving = min(min_gap_moving, gap)
        x_robot += d.twist.v * dt
    assert Rule.PERSON in rules and Rule.HOLD in rules
    assert rules[0] == Rule.NONE and rules[-1] == Rule.NONE  # moving before and after
    assert min_gap_moving >= CFG.person_clearance
    # A person walking parallel, 1.5 m to the side, does not stop the robot.
    side = _person(2, (0.5, 1.5), (0.5, 0.0), NOW)
    d = decide(SafetySupervisor(), cmd, inputs(people=[side]))
    assert d.action == ActionType.NONE
    # Standing still next to a person is allowed (only motion is limited).
    near = _person(3, (0.4, 0.0), (0.0, 0.0), NOW)
    assert decide(SafetySupervisor(), Twist(0.0, 0.0), inputs(people=[near])).rule == Rule.NONE
    assert decide(SafetySupervisor(), cmd, inputs(people=[near])).rule == Rule.PERSON


def _one_plant_field(x, y, r=0.08):
    return FieldMap("one-plant", (6.0, 6.0), [CropRow((x, y), (x, y), 0.3, r)])


def test_plant_at_edge_of_arc():
    v, w = 0.2, 0.8
    R = v / w  # 0.25 m turning radius about (1, 1.25)
    ang = math.radians(50)
    cx, cy = 1.0, 1.0 + R

    def plant_at(radial_gap):
        rr = R + CFG.footprint_radius + 0.08 + radial_gap  # outside the arc, at 50 deg
        return _one_plant_field(cx + rr * math.sin(ang), cy - rr * math.cos(ang))

    pose = Pose2D(1.0, 1.0, 0.0)
    d = decide(SafetySupervisor(field=plant_at(0.02)), Twist(v, w), inputs(pose=pose))
    assert d.rule == Rule.CROP and d.scale < 1.0  # within the clearance: scaled or refused
    d = decide(SafetySupervisor(field=plant_at(0.08)), Twist(v, w), inputs(pose=pose))
    assert d.action == ActionType.NONE  # clear of the clearance: untouched
    # Turning in place beside the plant stays allowed, so the robot can get out.
    d = decide(SafetySupervisor(field=plant_at(0.02)), Twist(0.0, 2.0), inputs(pose=pose))
    assert d.action == ActionType.NONE


def test_crop_refuses_drive_into_plant():
    fm = _one_plant_field(1.4, 1.0)
    d = decide(SafetySupervisor(field=fm), Twist(0.22, 0.0), inputs(pose=Pose2D(1.0, 1.0, 0.0)))
    assert d.rule == Rule.CROP and d.scale < 1.0
    d = decide(SafetySupervisor(field=fm), Twist(0.22, 0.0), inputs(pose=Pose2D(1.18, 1.0, 0.0)))
    assert d.stopped and d.rule == Rule.CROP
    # Backing away from it is allowed.
    d = decide(SafetySupervisor(field=fm), Twist(-0.1, 0.0), inputs(pose=Pose2D(1.18, 1.0, 0.0)))
    assert d.action == ActionType.NONE


def test_cease_on_missing_command():
    sv = SafetySupervisor()
    cmd = Twist(0.1, 0.0)
    # The runtime ticks at 20 Hz with the last command; no new command arrives after NOW.
    stopped_at = None
    for k in range(20):
        t = NOW + 0.05 * k
        inp = inputs(now=t, cmd_age=t - NOW)
        if decide(sv, cmd, inp, t).stopped:
            stopped_at = t - NOW
            break
    assert stopped_at is not None and CFG.cmd_timeout < stopped_at <= CFG.cmd_timeout + 0.051
    assert decide(sv, None, inputs(now=t), t).rule == Rule.CMD_TIMEOUT
    no_cmd = SafetyInputs(**{**inputs(now=t).__dict__, "cmd_stamp": None})
    d = decide(sv, cmd, no_cmd, t)
    assert d.stopped and d.rule == Rule.CMD_TIMEOUT


@pytest.mark.parametrize(
    "v,w",
    [(math.nan, 0.0), (0.1, math.nan), (math.inf, 0.0), (0.1, -math.inf), (0.5, 0.0), (0.1, 4.0)],
)
def test_nan_policy_output(v, w):
    d = decide(SafetySupervisor(), Twist(v, w), inputs())
    assert d.stopped and d.rule == Rule.BAD_COMMAND
    assert d.twist.is_finite() and d.twist.v == 0.0 and d.twist.w == 0.0


def test_goal_inside_plant_clearance():
    fm = load_field("deploy/fields/demo_field.yaml")
    sv = SafetySupervisor(field=fm)
    plant = fm.plants[5]
    pose = Pose2D(3.0, 2.0, 0.0)
    d = decide(sv, Twist(0.1, 0.0), inputs(pose=pose, goal=(plant[0] + 0.1, plant[1])))
    assert d.stopped and d.rule == Rule.GOAL_IN_PLANT and "R1-P6" in d.reason
    d = decide(sv, Twist(0.1, 0.0), inputs(pose=pose, goal=(plant[0], plant[1] + 0.4)))
    assert d.rule != Rule.GOAL_IN_PLANT


def test_loop_overrun():
    sv = SafetySupervisor()
    d = decide(sv, Twist(0.1, 0.0), inputs(loop=0.25))
    assert d.stopped and d.rule == Rule.LOOP_OVERRUN
    assert decide(sv, Twist(0.1, 0.0), inputs(loop=0.02)).action == ActionType.NONE


def _scan_with_nan(center_deg: float, half_width_deg: float = 20.0):
    scan = raycast([])
    ang = np.degrees(scan.angles)
    rel = (ang - center_deg + 180.0) % 360.0 - 180.0
    r = scan.ranges.copy()
    r[np.abs(rel) <= half_width_deg] = np.nan
    return type(scan)(**{**scan.__dict__, "ranges": r})


def test_unknown_sector_ahead_blocks_behind_does_not():
    sv = SafetySupervisor()
    d = decide(sv, Twist(0.15, 0.0), inputs(_scan_with_nan(0.0)))
    assert d.stopped and d.rule == Rule.UNKNOWN_SECTOR
    d = decide(sv, Twist(0.15, 0.0), inputs(_scan_with_nan(180.0)))
    assert d.action == ActionType.NONE
    # Reversing into the unknown sector behind is blocked; turning in place is not.
    assert decide(sv, Twist(-0.15, 0.0), inputs(_scan_with_nan(180.0))).rule == Rule.UNKNOWN_SECTOR
    assert decide(sv, Twist(0.0, 1.5), inputs(_scan_with_nan(0.0))).action == ActionType.NONE


def test_inf_beams_are_free_space():
    d = decide(SafetySupervisor(), Twist(0.22, 0.5), inputs(raycast([])))  # all +inf
    assert d.action == ActionType.NONE and d.twist.v == pytest.approx(0.22)


def test_most_restrictive_wins_and_events_once():
    fm = _one_plant_field(1.45, 1.0)
    sv = SafetySupervisor(field=fm)
    pose = Pose2D(1.0, 1.0, 0.0)
    scan = raycast([(0.45, 0.0, 0.08)])  # the plant as seen by the LiDAR
    d1 = decide(sv, Twist(0.22, 0.0), inputs(scan, pose=pose))
    rules = {a.rule for a in d1.active}
    assert {Rule.CROP, Rule.APPROACH} <= rules
    assert d1.scale == pytest.approx(min(a.scale for a in d1.active))
    assert {e.rule for e in d1.events} == rules and all(e.pose == pose for e in d1.events)
    d2 = decide(sv, Twist(0.22, 0.0), inputs(scan, pose=pose, now=NOW + 0.05), NOW + 0.05)
    assert d2.events == ()  # still the same interventions: no new events


def test_config_range_check_names_parameter():
    with pytest.raises(ValueError, match="a_brake"):
        SafetyConfig(a_brake=0.0)
    with pytest.raises(ValueError, match="scan_timeout"):
        SafetyConfig(scan_timeout=math.nan)
    with pytest.raises(ValueError, match="speed_ladder"):
        SafetyConfig(speed_ladder=(0.5, 0.8))
    with pytest.raises(ValueError, match="footprint"):
        SafetyConfig(footprint="triangle")


def test_scan_is_moved_into_the_current_robot_frame():
    """A scan 0.4 s old while turning at 2.5 rad/s: its returns have rotated by -1 rad."""
    post = raycast([(0.2 * math.cos(1.0), 0.2 * math.sin(1.0), POST_R)])  # 1 rad to the left
    base = inputs(post, scan_age=0.4)
    for w_est, stops in ((2.5, True), (-2.5, False), (0.0, False)):
        st = dataclasses.replace(base.state, w=w_est)
        d = SafetySupervisor().decide(Twist(0.1, 0.0), dataclasses.replace(base, state=st), NOW)
        assert (d.rule == Rule.PROTECTIVE_FIELD) is stops, (w_est, d.rule)


def test_config_from_dict():
    cfg = SafetyConfig.from_dict({"hold_time": 0.5, "speed_ladder": [0.5, 0.25]})
    assert cfg.hold_time == 0.5 and cfg.speed_ladder == (0.5, 0.25)
    with pytest.raises(ValueError, match="unknown parameter"):
        SafetyConfig.from_dict({"hold": 1.0})


def test_mapped_plant_in_the_field_stops_without_arming_the_hold():
    """A mapped plant just ahead stops the approach, but turning away is clear at once; the
    same return without a map (it could be anyone) arms the 1 s hold."""
    fm = load_field("deploy/fields/demo_field.yaml")
    (px, py), r = fm.static_circles()[0][5], fm.static_circles()[1][5]
    pose = Pose2D(px - r - FRONT - 0.05, py, 0.0)
    scan = raycast([(px, py, r)], pose)
    results = {}
    for name, sv in (("mapped", SafetySupervisor(field=fm)), ("unmapped", SafetySupervisor())):
        first = decide(sv, Twist(0.2, 0.0), inputs(scan, pose=pose, now=NOW), NOW)
        assert first.stopped
        turn = decide(sv, Twist(0.0, 1.0), inputs(scan, pose=pose, now=NOW + 0.1), NOW + 0.1)
        results[name] = turn.rule
    assert results["unmapped"] == Rule.HOLD
    assert results["mapped"] != Rule.HOLD

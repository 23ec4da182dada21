"""Replay the real rosbag2 through perception and the supervisor (no field map).

The bag (TurtleBot4 indoors, 720-beam RPLIDAR with ~175 +inf beams per scan, /odom, teleop
/cmd_vel up to 0.5 m/s) is replayed in stamp order; the supervisor ticks at 20 Hz on the bag
clock with the recorded command scaled to the TurtleBot3 limits. It must not crash and must not
stop because of the +inf beams (the way is clear: nothing comes closer than 0.6 m).

The RPLIDAR driver also reports returns beyond its range_max (18-19 m down a corridor) as finite
numbers; REP-117 makes those invalid, so two supervisors run side by side: one on the scans as
recorded, one on the scans with those beams set to +inf (what REP-117 asks the driver to send).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from ugv_stack.bridge.rosbag import BagReader, read_bag
from ugv_stack.errors import UserError
from ugv_stack.messages import Twist
from ugv_stack.perception.ekf import OdomEKF
from ugv_stack.perception.scan import clean_scan, scan_sectors
from ugv_stack.perception.tracker import PeopleTracker
from ugv_stack.safety.supervisor import SafetyConfig, SafetyInputs, SafetySupervisor
from ugv_stack.safety.types import ActionType, Rule

BAG = Path(__file__).resolve().parents[1].parent / "shared/data/real_bags/macfirst_floor_take_2"
TICK_S = 0.05  # supervisor rate 20 Hz [s]
V_SCALE = 0.22 / 0.5  # teleop 0.5 m/s -> TurtleBot3 0.22 m/s
W_MAX = 2.84  # [rad/s]

needs_bag = pytest.mark.skipif(not BAG.is_dir(), reason=f"real bag not found at {BAG}")


def replay():
    reader = BagReader(BAG)
    yaw_offset = reader.static_yaw("rplidar_link")  # the RPLIDAR is mounted turned by 90 deg
    ekf, tracker = OdomEKF(), PeopleTracker()
    sv, sv_raw = SafetySupervisor(SafetyConfig()), SafetySupervisor(SafetyConfig())
    clean = sectors = raw = raw_sectors = cmd = None
    cmd_stamp = odom_stamp = None
    ticks: list[tuple[float, str, Twist, bool]] = []
    raw_rules: list[str] = []
    inf_beams, n_tracks = [], 0
    next_tick = None

    def tick(t):
        st = ekf.predict_to(t)
        inp = SafetyInputs(
            state=st,
            clean=clean,
            sectors=sectors,
            odom_stamp=odom_stamp,
            loop_duration=0.002,
            cmd_new=cmd_stamp is not None and t - cmd_stamp < TICK_S,
            cmd_stamp=cmd_stamp,
            people=tracker.predict(t),
        )
        d = sv.decide(cmd, inp, t)
        assert d.twist.is_finite()
        d_raw = sv_raw.decide(cmd, dataclasses.replace(inp, clean=raw, sectors=raw_sectors), t)
        assert d_raw.twist.is_finite()
        raw_rules.append(d_raw.rule)
        fresh = cmd is not None and t - cmd_stamp <= sv.config.cmd_timeout
        ticks.append((t, d.rule, cmd, fresh and st is not None and clean is not None))

    for m in reader.messages(["/scan", "/odom", "/cmd_vel"]):
        if next_tick is None:
            next_tick = m.stamp
        while next_tick <= m.stamp:
            tick(next_tick)
            next_tick += TICK_S
        if m.topic == "/scan":
            r = m.msg.ranges
            inf_beams.append(int(np.isposinf(r).sum()))
            raw = clean_scan(m.msg, yaw_offset=yaw_offset)
            raw_sectors = scan_sectors(raw)
            far = np.where(np.isfinite(r) & (r > m.msg.range_max), np.inf, r)
            clean = clean_scan(dataclasses.replace(m.msg, ranges=far), yaw_offset=yaw_offset)
            sectors = scan_sectors(clean)
            st = ekf.predict_to(m.stamp)
            if st is not None:
                n_tracks = max(n_tracks, len(tracker.update(clean, st.pose, m.stamp)))
        elif m.topic == "/odom":
            ekf.update_odom(m.msg)
            odom_stamp = m.stamp
        else:
            v = float(np.clip(m.msg.v * V_SCALE, -0.22, 0.22))
            cmd = Twist(v, float(np.clip(m.msg.w, -W_MAX, W_MAX)), m.stamp)
            cmd_stamp = m.stamp
    return reader, ekf, sv, ticks, raw_rules, inf_beams, n_tracks


@needs_bag
def test_real_bag_replay_does_not_stop_on_inf_beams():
    reader, ekf, sv, ticks, raw_rules, inf_beams, n_tracks = replay()
    assert reader.stats.yielded == {"/scan": 357, "/odom": 920, "/cmd_vel": 192}
    assert np.mean(inf_beams) > 150  # the case under test: many +inf beams per scan
    assert len(ticks) > 800 and ekf.counters.accepted > 900
    by_rule = Counter(rule for _, rule, _, _ in ticks)
    moving = [rule for _, rule, cmd, fresh in ticks if fresh and (cmd.v != 0 or cmd.w != 0)]
    print(f"\nbag replay: {len(ticks)} ticks at 20 Hz; by rule {dict(by_rule)}")
    print(f"as recorded (beams > range_max invalid): {dict(Counter(raw_rules))}")
    print(f"{len(moving)} ticks with a fresh non-zero command: {dict(Counter(moving))}")
    print(f"EKF {ekf.counters}; max confirmed tracks {n_tracks}; events {sv.events}")
    scan_rules = (Rule.UNKNOWN_SECTOR, Rule.SCAN_INVALID, Rule.SCAN_TIMEOUT)
    # Not one tick stopped as unknown / invalid / stale: +inf beams are free space.
    assert all(by_rule[r] == 0 for r in scan_rules)
    # The way is clear (nothing within 0.6 m): no protective-field stop either.
    assert len(moving) > 100
    assert sum(r in (*scan_rules, Rule.PROTECTIVE_FIELD) for r in moving) == 0
    # As recorded, the only extra stops are the unknown sectors of the > range_max returns.
    extra = Counter(raw_rules) - by_rule
    assert set(extra) <= {Rule.UNKNOWN_SECTOR, Rule.HOLD}


@needs_bag
def test_bag_messages_are_in_stamp_order_and_converted():
    last = -math.inf
    kinds = set()
    for m in read_bag(BAG, ["/scan", "/odom"]):
        assert m.stamp >= last
        last = m.stamp
        kinds.add(type(m.msg).__name__)
        if m.topic == "/scan":
            assert len(m.msg.ranges) == 720 and m.msg.range_max == pytest.approx(12.0)
        else:
            assert m.msg.header.frame_id == "odom" and abs(m.msg.pose.yaw) <= math.pi
    assert kinds == {"Scan", "Odometry"}


def test_missing_or_corrupt_bag_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="not found"):
        BagReader(tmp_path / "nope")
    with pytest.raises(UserError, match="no metadata.yaml"):
        BagReader(tmp_path)
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"this is not sqlite")
    with pytest.raises(UserError, match="not a readable rosbag2"):
        BagReader(junk)


@needs_bag
def test_truncated_bag_is_a_user_error(tmp_path):
    bad = tmp_path / "bag"
    shutil.copytree(BAG, bad)
    db = next(bad.glob("*.db3"))
    db.chmod(0o644)
    data = db.read_bytes()
    db.write_bytes(data[:4096] + b"\0" * 1000)  # keep the header, destroy the pages
    with pytest.raises(UserError, match="rosbag2"):
        for _ in read_bag(bad):
            pass
    with pytest.raises(UserError, match="no topic"):
        list(read_bag(BAG, ["/nope"]))
    with pytest.raises(UserError, match="unsupported type"):
        list(read_bag(BAG, ["/tf"]))


def test_supervisor_stop_action_type_is_stop():
    # Guard for the replay's accounting: a stopped decision is ActionType.STOP.
    d = SafetySupervisor().decide(None, None, 0.0)
    assert d.action == ActionType.STOP and d.stopped

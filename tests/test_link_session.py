"""The link over real zenoh on loopback: a ``link serve`` child process and ground sessions here."""

from __future__ import annotations

import json
import sqlite3
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from link_support import PREFIX, ROBOT, goal, ground, make_key, onboard, wait_for

from ugv_stack import cli
from ugv_stack.goals import reasons as R
from ugv_stack.goals.signing import KIND_SUBMIT, Signer

pytestmark = pytest.mark.network
FAST = ("--dry-run", "--dry-run-speed", "20", "--dry-run-spray", "0.2")


def _db_snapshot(db) -> tuple:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        return (
            con.execute("SELECT COUNT(*) FROM goals").fetchone()[0],
            con.execute("SELECT COALESCE(MAX(seq), 0) FROM status").fetchone()[0],
        )


def test_send_ack_status_cancel_telemetry(tmp_path):
    key = make_key(tmp_path)
    with onboard(tmp_path, key, *FAST) as robot, ground(robot.endpoint, key) as client:
        statuses: list = []
        lock = threading.Lock()

        def on_status(seq, s):
            with lock:
                statuses.append((seq, s.goal_id, s.state, s.reason))

        follower = client.follow_status(on_status)
        tel: list[dict] = []
        client.subscribe_telemetry(tel.append)

        a = goal(x=1.0, y=2.0, priority=5)
        ack = client.send([a])[0]
        assert (ack.accepted, ack.duplicate, ack.state, ack.goal_id) == (
            True,
            False,
            "queued",
            a["goal_id"],
        )
        dup = client.send([a])[0]
        assert dup.accepted and dup.duplicate
        clash = client.send([{**a, "crop_id": "R1-P6"}])[0]
        assert (clash.accepted, clash.reason) == (False, R.CONFLICT)

        # a low-priority goal waits behind a; cancel it while queued
        b = goal(x=8.0, y=6.0, priority=0, expires_at=time.time() + 600)
        assert client.send([b])[0].accepted
        c = client.cancel(b["goal_id"])
        assert (c.cancelled, c.state) == (True, "cancelled")
        again = client.cancel(b["goal_id"])
        assert (again.cancelled, again.reason, again.state) == (False, R.ALREADY_FINAL, "cancelled")
        assert client.cancel("no-such-goal").reason == R.UNKNOWN_GOAL

        def states(gid):
            with lock:
                return [s for _, g, s, _ in statuses if g == gid]

        assert wait_for(lambda: "sprayed" in states(a["goal_id"]), 10.0), statuses
        assert states(a["goal_id"]) == ["queued", "active", "reached", "sprayed"]
        assert states(b["goal_id"]) == ["queued", "cancelled"]
        with lock:
            seqs = [s for s, *_ in statuses]
        assert seqs == list(range(1, len(seqs) + 1))  # every change once, in order

        assert wait_for(lambda: len(tel) >= 3, 5.0)
        last = tel[-1]
        assert last["robot"] == ROBOT and last["safety"] == "dry_run"
        assert set(last["pose"]) == {"x", "y", "yaw"} and isinstance(last["queue"], int)
        assert [m["seq"] for m in tel] == sorted(m["seq"] for m in tel)
        assert last["link"]["rejects"] == {R.CONFLICT: 1, R.ALREADY_FINAL: 1, R.UNKNOWN_GOAL: 1}
        assert last["link"]["accepted"] == 2 and last["link"]["duplicates"] == 1
        follower.close()
        rc = robot.stop()
        assert rc == 0
        assert wait_for(lambda: not client.robot_alive(0.3), 5.0)  # liveliness token gone
    stopped = [json.loads(x) for x in robot.output() if x.startswith("{")]
    assert stopped and stopped[-1]["event"] == "stopped" and stopped[-1]["accepted"] == 2


def test_offline_ground_station_catches_up_from_history(tmp_path, capsys):
    key = make_key(tmp_path)
    with onboard(tmp_path, key, *FAST) as robot:
        goals = [goal(x=1.0 + 0.3 * i, y=2.0) for i in range(3)]
        with ground(robot.endpoint, key) as client:
            assert all(a.accepted for a in client.send(goals))
            seen = client.history(0)
            last_seen = seen[-1][0]
        # the ground station is offline while the robot works through the queue
        with sqlite3.connect(f"file:{tmp_path / 'queue.db'}?mode=ro", uri=True) as con:
            assert wait_for(
                lambda: (
                    con.execute("SELECT COUNT(*) FROM goals WHERE state='sprayed'").fetchone()[0]
                    == 3
                ),
                15.0,
            )
        with ground(robot.endpoint, key) as client:
            got = []
            follower = client.follow_status(
                lambda seq, s: got.append((seq, s.goal_id, s.state)), since=last_seen
            )
            assert wait_for(
                lambda: any(s == "sprayed" and g == goals[2]["goal_id"] for _, g, s in got), 5.0
            )
            follower.close()
            full = [(seq, s.goal_id, s.state) for seq, s in client.history(0)]
        assert got == [row for row in full if row[0] > last_seen]  # exactly what was missed
        assert {g["goal_id"] for g in goals} == {g for _, g, s in got if s == "sprayed"}
        # the CLI does the same
        argv = [
            "ground",
            "history",
            "--since",
            str(last_seen),
            "--json",
            "--connect",
            robot.endpoint,
        ]
        assert cli.main(argv) == 0
        rows = json.loads(capsys.readouterr().out)
        assert [(r["seq"], r["goal_id"], r["state"]) for r in rows] == got


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzzlink")
    key = make_key(tmp)
    with onboard(tmp, key) as robot, ground(robot.endpoint, key, timeout_s=3.0) as client:
        yield robot, client, tmp / "queue.db", key


junk_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    payload=st.one_of(
        st.binary(max_size=300),
        junk_json.map(lambda v: json.dumps(v).encode()),
        st.builds(lambda n: b"{" + b" " * n + b"}", st.integers(65 * 1024, 70 * 1024)),
    )
)
def test_wire_fuzz_never_stores_and_never_kills_the_robot(served, payload):
    robot, client, db, _ = served
    before = _db_snapshot(db)
    rep = client.submit_raw(payload)
    assert rep is not None and rep["ok"] is False and rep["acks"] == []
    assert rep["reason"] in R.ALL_REASONS and rep["reason"] != R.INTERNAL
    if len(payload) > 64 * 1024:
        assert rep["reason"] == R.TOO_LARGE
    assert robot.alive() and _db_snapshot(db) == before


def test_wire_forged_replayed_and_then_a_good_goal(served):
    robot, client, db, key = served
    before = _db_snapshot(db)
    assert client.submit_raw(b"")["reason"] == R.NOT_JSON  # a query without payload
    forged = Signer(b"\x07" * 32, ROBOT).sign(KIND_SUBMIT, goal(), time.time())
    assert client.submit_raw(forged)["reason"] == R.BAD_SIGNATURE
    assert client.submit_raw(json.dumps(goal()).encode())["reason"] == R.UNSIGNED
    assert _db_snapshot(db) == before
    raw = client.signer.sign(KIND_SUBMIT, goal(), time.time())
    assert client.submit_raw(raw)["acks"][0]["accepted"]
    assert client.submit_raw(raw)["reason"] == R.REPLAYED
    assert _db_snapshot(db)[0] == before[0] + 1 and robot.alive()
    # a FeatureCollection over the wire: lat/lon converted onboard
    from link_support import demo_field

    lat, lon = demo_field().xy_to_latlon(3.3, 2.8)
    props = {k: v for k, v in goal().items() if k not in ("x", "y")}
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]}, "properties": props}]}  # fmt: skip
    acks = client.send(fc)
    assert [(a.goal_id, a.accepted) for a in acks] == [(props["goal_id"], True)]
    assert PREFIX in client.keys.goal_submit


def test_onboard_link_api_for_the_runtime(tmp_path):
    """What the onboard runtime uses: next_goal / publish_status / set_telemetry_source."""
    from link_support import demo_field

    from ugv_stack.bridge.link_process import free_port
    from ugv_stack.bridge.zenoh_session import make_config
    from ugv_stack.commands.onboard_link import open_onboard_link
    from ugv_stack.messages import Pose2D

    key = make_key(tmp_path)
    port = free_port()
    conf = make_config(listen=[f"tcp/127.0.0.1:{port}"])
    with open_onboard_link(robot=ROBOT, field=demo_field(), db=tmp_path / "q.db", key=key, conf=conf,
                           telemetry_hz=10.0) as h, ground(f"tcp/127.0.0.1:{port}", key) as client:  # fmt: skip
        got, tel = [], []
        client.subscribe_status(lambda seq, s: got.append((seq, s.state, s.reason)))
        client.subscribe_telemetry(tel.append)
        assert wait_for(lambda: len(tel) >= 1, 5.0)  # subscriptions have reached the robot
        g = goal()
        assert client.send([g])[0].accepted
        assert h.queue.next_goal().goal_id == g["goal_id"]
        h.link.set_telemetry_source(
            lambda: {"pose": Pose2D(1.0, 2.0, 0.5), "speed": 0.2, "safety": "ok"}
        )
        assert h.link.publish_status(g["goal_id"], "reached")
        assert not h.link.publish_status(g["goal_id"], "queued")  # not allowed from reached
        assert h.link.publish_status(g["goal_id"], "failed", "nozzle blocked")
        assert wait_for(lambda: len(got) == 4, 5.0), got
        assert got == [
            (1, "queued", ""),
            (2, "active", ""),
            (3, "reached", ""),
            (4, "failed", "nozzle blocked"),
        ]
        assert wait_for(lambda: any(m.get("safety") == "ok" for m in tel), 3.0)
        m = [m for m in tel if m.get("safety") == "ok"][-1]
        assert (
            m["pose"] == {"x": 1.0, "y": 2.0, "yaw": 0.5} and m["goal"] is None and m["queue"] == 0
        )

        def broken():
            raise RuntimeError("sensor gone")

        h.link.set_telemetry_source(broken)
        assert wait_for(lambda: "telemetry_error" in str(tel[-1].get("safety")), 3.0)

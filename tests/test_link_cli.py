"""``ugv-stack ground ...`` and ``bench link`` against a real ``link serve`` child process."""

from __future__ import annotations

import json

import pytest
from link_support import demo_field, goal, make_key, onboard

from ugv_stack import cli

pytestmark = pytest.mark.network


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_ground_cli_send_file_cancel_watch(tmp_path, capsys):
    key = make_key(tmp_path)
    with onboard(tmp_path, key) as robot:
        net = ["--connect", robot.endpoint, "--key", str(key)]
        rc, out, _ = run(capsys, "ground", "send", "--x", "3.3", "--y", "2.8", "--crop-id", "R3-P7",
                         "--priority", "2", "--json", *net)  # fmt: skip
        assert rc == 0
        [ack] = json.loads(out)
        assert ack["accepted"] and ack["state"] == "queued" and ack["latency_ms"] > 0
        lat, lon = demo_field().xy_to_latlon(4.2, 3.6)
        rc, out, _ = run(
            capsys,
            "ground",
            "send",
            "--lat",
            str(lat),
            "--lon",
            str(lon),
            "--crop-id",
            "R5-P10",
            *net,
        )
        assert rc == 0 and "accepted (stored; queued)" in out
        rc, out, _ = run(
            capsys, "ground", "send", "--x", "2.7", "--y", "1.6", "--crop-id", "R1-P5", *net
        )
        assert rc == 1 and "rejected: in_clearance" in out

        # a GeoJSON export without goal_ids: sending it twice is idempotent
        props = {k: v for k, v in goal().items() if k not in ("x", "y", "goal_id", "created_at")}
        feats = []
        for x in (1.9, 2.2):
            lat, lon = demo_field().xy_to_latlon(x, 2.0)
            feats.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": [lon, lat]},
                    "properties": props,
                }
            )
        gj = tmp_path / "goals.geojson"
        gj.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
        rc, out, _ = run(capsys, "ground", "send", "--file", str(gj), "--json", *net)
        first = json.loads(out)
        assert rc == 0 and [a["duplicate"] for a in first] == [False, False]
        rc, out, _ = run(capsys, "ground", "send", "--file", str(gj), "--json", *net)
        second = json.loads(out)
        assert rc == 0 and [a["duplicate"] for a in second] == [True, True]
        assert [a["goal_id"] for a in first] == [a["goal_id"] for a in second]
        gid = first[0]["goal_id"]

        rc, out, _ = run(capsys, "ground", "cancel", gid, *net)
        assert rc == 0 and "cancelled" in out
        rc, out, _ = run(capsys, "ground", "cancel", gid, *net)
        assert rc == 1 and "already_final" in out

        rc, out, _ = run(capsys, "ground", "watch", "--once", "--json", "--connect", robot.endpoint)
        snap = json.loads(out)
        assert rc == 0 and snap["alive"] and snap["goals"][gid]["state"] == "cancelled"
        assert snap["counts"] == {"queued": 3, "cancelled": 1}
        assert snap["telemetry"]["queue"] == 3
        assert snap["telemetry"]["link"]["rejects"] == {"in_clearance": 1, "already_final": 1}
        rc, out, _ = run(capsys, "ground", "watch", "--once", "--connect", robot.endpoint)
        assert rc == 0 and "robot ugv1: alive" in out and "cancelled" in out


def test_ground_cli_errors_are_one_line(tmp_path, capsys):
    key = make_key(tmp_path)
    cases = [
        (["ground", "send", "--x", "1", "--y", "2", "--crop-id", "a", "--key", str(key), "--timeout", "0.5",
          "--connect", "tcp/127.0.0.1:9"], "not reachable"),
        (["ground", "send", "--x", "1", "--crop-id", "a", "--key", str(key)], "both coordinates"),
        (["ground", "send", "--x", "1", "--y", "1", "--key", str(key)], "--crop-id is required"),
        (["ground", "send", "--file", str(tmp_path / "none.json"), "--key", str(key)], "not found"),
        (["ground", "send", "--x", "1", "--y", "1", "--crop-id", "a", "--key", str(tmp_path / "k")], "key file not found"),
        (["ground", "send", "--x", "1", "--y", "1", "--crop-id", "a", "--key", str(key), "--connect", "nope"], "expected PROTOCOL/ADDRESS"),
        (["ground", "send", "--robot", "a/b", "--x", "1", "--y", "1", "--crop-id", "a", "--key", str(key)], "robot name"),
    ]  # fmt: skip
    bad = tmp_path / "bad.json"
    bad.write_text("{ nope")
    cases.append(
        (["ground", "send", "--file", str(bad), "--key", str(key)], "not valid JSON at line 1")
    )
    for argv, msg in cases:
        rc, _, err = run(capsys, *argv)
        assert rc == 2, argv
        assert msg in err and len(err.strip().splitlines()) == 1, err


def test_bench_link_smoke(tmp_path, capsys):
    rc, out, _ = run(capsys, "bench", "link", "--goals", "100", "--latency-goals", "30",
                     "--telemetry-s", "0.6", "--dir", str(tmp_path), "--json")  # fmt: skip
    res = json.loads(out)
    assert res["burst_acked"] == 100 and res["burst_stored_once"] == 100
    assert res["latency_acked"] == 30 and 0 < res["ack_p50_ms"] <= res["ack_p99_ms"]
    assert res["telemetry_published"] >= 1 and res["onboard_exit"] == 0
    assert rc == (0 if res["pass"] else 1)

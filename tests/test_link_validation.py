"""Goal validation and the submit/cancel core: one reject reason per kind of bad input."""

from __future__ import annotations

import json
import math

import pytest
from link_support import ROBOT, demo_field, goal

from ugv_stack.field import field_from_dict
from ugv_stack.goals import reasons as R
from ugv_stack.goals.intake import GoalIntake
from ugv_stack.goals.queue import GoalQueue
from ugv_stack.goals.reasons import Reject
from ugv_stack.goals.schema import MAX_PAYLOAD_BYTES, goal_items, parse_json, validate_goal
from ugv_stack.goals.signing import KIND_CANCEL, KIND_SUBMIT, Signer, Verifier

KEY = bytes(range(32))
FIELD = demo_field()


def reason_of(item, field=FIELD, now=None) -> str:
    with pytest.raises(Reject) as e:
        validate_goal(item, field, now if now is not None else item.get("created_at", 0) + 1)
    return e.value.reason


def test_valid_goal_is_normalised_and_hashed_stably():
    g = goal(goal_id="6F1D3C2E-8A43-4B7E-9A51-3F0C6D9E2B10", extra_note="drone-7")
    out, h = validate_goal(g, FIELD, g["created_at"])
    assert out.goal_id == "6f1d3c2e-8a43-4b7e-9a51-3f0c6d9e2b10"
    assert (out.x, out.y, out.priority, out.crop_id) == (2.7, 2.0, 1, "R1-P5")
    assert out.extra == {"extra_note": "drone-7"}
    assert validate_goal(dict(g), FIELD, g["created_at"] + 5)[1] == h
    assert validate_goal({**g, "priority": 2}, FIELD, g["created_at"])[1] != h


def test_latlon_goes_through_the_field_datum():
    lat, lon = FIELD.xy_to_latlon(2.7, 2.0)
    g = goal()
    del g["x"], g["y"]
    out, _ = validate_goal({**g, "lat": lat, "lon": lon}, FIELD, g["created_at"])
    assert math.isclose(out.x, 2.7, abs_tol=1e-6) and math.isclose(out.y, 2.0, abs_tol=1e-6)
    assert out.extra == {"lat": lat, "lon": lon}
    no_datum = field_from_dict({"name": "nd", "size": [10, 8]})
    assert reason_of({**g, "lat": lat, "lon": lon}, field=no_datum) == R.NO_DATUM


def test_geojson_feature_collection_splits_into_goals():
    lat, lon = FIELD.xy_to_latlon(2.7, 2.0)
    props = {k: v for k, v in goal().items() if k not in ("x", "y", "schema")}
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [lon, lat]},
                "properties": props,
            },
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": []},
                "properties": props,
            },
        ],
    }
    items = goal_items(fc)
    assert isinstance(items[0], dict) and items[0]["lat"] == lat and items[0]["lon"] == lon
    assert isinstance(items[1], Reject) and items[1].reason == R.WRONG_TYPE
    out, _ = validate_goal(items[0], FIELD, props["created_at"])
    assert math.isclose(out.x, 2.7, abs_tol=1e-6)


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"schema": "ugv.goal/9"}, R.UNKNOWN_SCHEMA),
        ({"crop_id": None}, R.WRONG_TYPE),
        ({"x": "3.2"}, R.WRONG_TYPE),
        ({"priority": 1.5}, R.WRONG_TYPE),
        ({"priority": True}, R.WRONG_TYPE),
        ({"goal_id": "not-a-uuid"}, R.BAD_VALUE),
        ({"confidence": 1.5}, R.BAD_VALUE),
        ({"priority": 1000}, R.BAD_VALUE),
        ({"x": 1e999}, R.BAD_VALUE),
        ({"x": 12.0}, R.OUTSIDE_FIELD),
        ({"x": -0.5}, R.OUTSIDE_FIELD),
        ({"x": 0.05, "y": 3.0}, R.OUTSIDE_FIELD),  # inside, but closer to the fence than 0.15 m
        ({"x": 2.7, "y": 1.6}, R.IN_CLEARANCE),  # on plant R1-P5
        ({"x": 2.7, "y": 1.75}, R.IN_CLEARANCE),  # 0.07 m from its surface
        ({"x": 0.6, "y": 4.25}, R.IN_CLEARANCE),  # next to stone 0 at (0.6, 4.0), r 0.15
    ],
)
def test_each_bad_field_has_its_reason(change, reason):
    assert reason_of({**goal(), **change}) == reason


def test_missing_fields_and_expiry():
    for k in ("goal_id", "crop_id", "created_at", "schema"):
        g = goal()
        del g[k]
        assert reason_of(g) == R.MISSING_FIELD, k
    g = goal()
    del g["x"]
    assert reason_of(g) == R.MISSING_FIELD
    g = goal(expires_at=goal()["created_at"] + 10)
    assert reason_of(g, now=g["created_at"] + 11) == R.EXPIRED
    assert reason_of({**g, "expires_at": g["created_at"] - 1}) == R.BAD_VALUE


def test_parse_json_limits():
    for raw in (b"{", b"\xff\xfe", b"[NaN]", b'{"a": Infinity}', b"[" * 60_000):
        with pytest.raises(Reject) as e:
            parse_json(raw)
        assert e.value.reason == R.NOT_JSON, raw[:10]
    with pytest.raises(Reject) as e:
        parse_json(b" " * (MAX_PAYLOAD_BYTES + 1))
    assert e.value.reason == R.TOO_LARGE


@pytest.fixture()
def intake(tmp_path):
    clock = [1_718_000_000.0]
    q = GoalQueue(tmp_path / "q.db", clock=lambda: clock[0])
    it = GoalIntake(q, Verifier(KEY, ROBOT, max_skew_s=30), FIELD, clock=lambda: clock[0])
    it.clock = clock
    yield it
    q.close()


def test_intake_signature_freshness_and_idempotency(intake):
    now = intake.clock[0]
    signer = Signer(KEY, ROBOT)
    g = goal(created_at=now)
    raw = signer.sign(KIND_SUBMIT, g, now)
    first = intake.submit(raw)
    assert first["ok"] and first["acks"][0]["accepted"] and not first["acks"][0]["duplicate"]
    assert intake.submit(raw)["reason"] == R.REPLAYED
    again = intake.submit(signer.sign(KIND_SUBMIT, g, now))  # fresh nonce, same goal
    assert again["acks"][0] == {**first["acks"][0], "duplicate": True}
    changed = intake.submit(signer.sign(KIND_SUBMIT, {**g, "x": 3.0}, now))["acks"][0]
    assert (changed["accepted"], changed["reason"]) == (False, R.CONFLICT)

    env = json.loads(signer.sign(KIND_SUBMIT, goal(created_at=now), now))
    assert (
        intake.submit(json.dumps({k: v for k, v in env.items() if k != "sig"}).encode())["reason"]
        == R.UNSIGNED
    )
    env["body"]["priority"] = 9  # tampered after signing
    assert intake.submit(json.dumps(env).encode())["reason"] == R.BAD_SIGNATURE
    forged = Signer(b"\x01" * 32, ROBOT).sign(KIND_SUBMIT, goal(created_at=now), now)
    assert intake.submit(forged)["reason"] == R.BAD_SIGNATURE
    assert intake.submit(signer.sign(KIND_SUBMIT, goal(), now - 31))["reason"] == R.STALE
    assert intake.submit(signer.sign(KIND_SUBMIT, goal(), now + 31))["reason"] == R.STALE
    other = Signer(KEY, "ugv2").sign(KIND_SUBMIT, goal(), now)
    assert intake.submit(other)["reason"] == R.WRONG_ROBOT
    assert intake.submit(signer.sign(KIND_CANCEL, goal(), now))["reason"] == R.WRONG_KIND
    c = intake.counters()
    assert c["accepted"] == 1 and c["duplicates"] == 1
    assert c["rejects"] == {
        R.REPLAYED: 1, R.CONFLICT: 1, R.UNSIGNED: 1, R.BAD_SIGNATURE: 2,
        R.STALE: 2, R.WRONG_ROBOT: 1, R.WRONG_KIND: 1,
    }  # fmt: skip
    assert intake.queue.count() == 1


def test_intake_batch_rejects_only_the_bad_goal(intake):
    now = intake.clock[0]
    good, bad = goal(created_at=now), goal(created_at=now, x=2.7, y=1.6)
    rep = intake.submit(
        Signer(KEY, ROBOT).sign(KIND_SUBMIT, {"schema": "ugv.goal/1", "goals": [good, bad]}, now)
    )
    assert rep["ok"]
    assert [a["accepted"] for a in rep["acks"]] == [True, False]
    assert (
        rep["acks"][1]["reason"] == R.IN_CLEARANCE and rep["acks"][1]["goal_id"] == bad["goal_id"]
    )
    assert intake.queue.count() == 1


def test_intake_cancel_and_history(intake):
    now = intake.clock[0]
    s = Signer(KEY, ROBOT)
    g = goal(created_at=now)
    intake.submit(s.sign(KIND_SUBMIT, g, now))
    assert (
        intake.cancel(s.sign(KIND_CANCEL, {"goal_id": g["goal_id"]}, now))["state"] == "cancelled"
    )
    assert (
        intake.cancel(s.sign(KIND_CANCEL, {"goal_id": g["goal_id"]}, now))["reason"]
        == R.ALREADY_FINAL
    )
    assert intake.cancel(s.sign(KIND_CANCEL, {"goal_id": "nope"}, now))["reason"] == R.UNKNOWN_GOAL
    assert intake.cancel(s.sign(KIND_CANCEL, {"goal_id": 7}, now))["reason"] == R.WRONG_TYPE
    h = intake.history("0")
    assert [x["state"] for x in h["statuses"]] == ["queued", "cancelled"] and h["last_seq"] == 2
    assert intake.history("1")["statuses"][0]["seq"] == 2
    page = intake.history("0", "1")
    assert len(page["statuses"]) == 1 and page["more"]
    assert intake.history("-1")["reason"] == R.BAD_VALUE
    assert intake.history("abc")["reason"] == R.BAD_VALUE
    assert intake.history(str(10**23))["reason"] == R.BAD_VALUE  # beyond SQLite's integers

"""Hypothesis against the submit core (in process, real SQLite): junk never gets in, never crashes."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from link_support import ROBOT, demo_field, goal

from ugv_stack.goals import reasons as R
from ugv_stack.goals.intake import GoalIntake
from ugv_stack.goals.queue import GoalQueue
from ugv_stack.goals.schema import MAX_PAYLOAD_BYTES
from ugv_stack.goals.signing import KIND_SUBMIT, Signer, Verifier

KEY = b"\x42" * 32
SIGNER = Signer(KEY, ROBOT)
CONTENT_REASONS = {
    R.MISSING_FIELD, R.WRONG_TYPE, R.BAD_VALUE, R.UNKNOWN_SCHEMA, R.OUTSIDE_FIELD,
    R.IN_CLEARANCE, R.EXPIRED, R.NO_DATUM, R.CONFLICT, R.TOO_MANY,
}  # fmt: skip


@pytest.fixture(scope="module")
def intake():
    with tempfile.TemporaryDirectory() as d:
        q = GoalQueue(Path(d) / "q.db")
        yield GoalIntake(q, Verifier(KEY, ROBOT), demo_field())
        q.close()


def snapshot(it: GoalIntake) -> tuple:
    return it.queue.count(), it.queue.last_seq(), it.queue.pending_count()


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=16),
    lambda kids: (
        st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=10), kids, max_size=5)
    ),
    max_leaves=20,
)


@settings(max_examples=150, deadline=None)
@given(
    raw=st.one_of(
        st.binary(max_size=512),
        json_values.map(lambda v: json.dumps(v).encode()),
        st.text(max_size=200).map(str.encode),
        st.integers(MAX_PAYLOAD_BYTES + 1, MAX_PAYLOAD_BYTES + 4096).map(
            lambda n: b"[" + b"0," * (n // 2) + b"0]"
        ),
    )
)
def test_malformed_and_oversized_payloads_are_refused(intake, raw):
    before = snapshot(intake)
    rep = intake.submit(raw)
    assert rep["ok"] is False and rep["acks"] == []
    assert rep["reason"] in R.ALL_REASONS and rep["reason"] != R.INTERNAL
    if len(raw) > MAX_PAYLOAD_BYTES:
        assert rep["reason"] == R.TOO_LARGE
    assert snapshot(intake) == before


@settings(max_examples=120, deadline=None)
@given(
    mutation=st.sampled_from(["body", "ts", "nonce", "robot", "kind", "sig", "v", "extra"]),
    value=json_values,
)
def test_tampered_or_forged_envelopes_are_refused(intake, mutation, value):
    orig = SIGNER.envelope(KIND_SUBMIT, goal(), time.time())
    env = {**orig, mutation: value if mutation != "body" else {**orig["body"], "x": value}}
    assume(env != orig)
    before = snapshot(intake)
    rep = intake.submit(json.dumps(env).encode())
    assert rep["ok"] is False
    expected = {
        R.BAD_SIGNATURE,
        R.WRONG_TYPE,
        R.MISSING_FIELD,
        R.UNKNOWN_SCHEMA,
        R.BAD_VALUE,
        R.UNSIGNED,
    }
    assert rep["reason"] in expected
    assert snapshot(intake) == before


@settings(max_examples=60, deadline=None)
@given(key=st.binary(min_size=32, max_size=64).filter(lambda k: k != KEY))
def test_wrong_key_is_bad_signature(intake, key):
    before = snapshot(intake)
    rep = intake.submit(Signer(key, ROBOT).sign(KIND_SUBMIT, goal(), time.time()))
    assert rep["reason"] == R.BAD_SIGNATURE and snapshot(intake) == before


@settings(max_examples=40, deadline=None)
@given(replays=st.integers(1, 3), skew=st.floats(31, 1e6) | st.floats(-1e6, -31))
def test_replayed_and_stale_are_refused(intake, replays, skew):
    raw = SIGNER.sign(KIND_SUBMIT, goal(), time.time())
    assert intake.submit(raw)["acks"][0]["accepted"]
    before = snapshot(intake)
    for _ in range(replays):
        assert intake.submit(raw)["reason"] == R.REPLAYED
    assert intake.submit(SIGNER.sign(KIND_SUBMIT, goal(), time.time() + skew))["reason"] == R.STALE
    assert snapshot(intake) == before


@settings(max_examples=150, deadline=None)
@given(
    drop=st.sets(
        st.sampled_from(["goal_id", "crop_id", "x", "y", "created_at", "schema"]), max_size=2
    ),
    changes=st.dictionaries(
        st.sampled_from(
            [
                "x",
                "y",
                "priority",
                "confidence",
                "goal_id",
                "crop_id",
                "expires_at",
                "lat",
                "disease",
            ]
        ),
        json_values,
        max_size=3,
    ),
)
def test_signed_but_invalid_goals_get_a_content_reason(intake, drop, changes):
    assume(drop or changes)
    g = {k: v for k, v in goal().items() if k not in drop}
    g.update(changes)
    before = snapshot(intake)
    rep = intake.submit(SIGNER.sign(KIND_SUBMIT, g, time.time()))
    assert rep["ok"] is True and len(rep["acks"]) == 1
    ack = rep["acks"][0]
    if surely_invalid(g):
        assert not ack["accepted"], (g, ack)
    if ack["accepted"]:  # the mutation happened to leave a valid goal
        assert snapshot(intake)[0] == before[0] + 1
    else:
        assert ack["reason"] in CONTENT_REASONS, ack
        assert snapshot(intake) == before


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v  # not NaN


def surely_invalid(g: dict) -> bool:
    """True where the goal schema (docs/protocol.md) must refuse ``g``, whatever else it
    holds: a required text missing or not a string, a position missing, given twice (x/y and
    lat/lon) or not a number."""
    if any(not isinstance(g.get(k), str) for k in ("schema", "goal_id", "crop_id")):
        return True
    has_xy, has_ll = "x" in g or "y" in g, "lat" in g or "lon" in g
    if has_xy and has_ll:
        return True
    if has_ll:
        return not ("lat" in g and "lon" in g and _is_number(g["lat"]) and _is_number(g["lon"]))
    return not (_is_number(g.get("x")) and _is_number(g.get("y")))

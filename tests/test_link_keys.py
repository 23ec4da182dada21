"""Key files (0600, refused when readable by others), the verifier's replay cache, zenoh configs."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from link_support import ROBOT, goal

from ugv_stack import cli
from ugv_stack.bridge.keys import LinkKeys, all_robots
from ugv_stack.bridge.zenoh_session import make_config
from ugv_stack.errors import UserError
from ugv_stack.field import DEMO_FIELD
from ugv_stack.goals import reasons as R
from ugv_stack.goals.reasons import Reject
from ugv_stack.goals.signing import KIND_SUBMIT, Signer, Verifier, canonical, keygen, load_key

DEPLOY = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"


def test_keygen_cli_writes_mode_0600_and_refuses_overwrite(tmp_path, capsys):
    path = tmp_path / "k" / "ugv1.key"
    assert cli.main(["ground", "keygen", "--out", str(path)]) == 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    key = load_key(path)
    assert len(key) == 32
    assert cli.main(["ground", "keygen", "--out", str(path)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["ground", "keygen", "--out", str(path), "--force"]) == 0
    assert load_key(path) != key


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604])
def test_key_readable_by_others_is_refused(tmp_path, mode):
    path = keygen(tmp_path / "k.key")
    os.chmod(path, mode)
    with pytest.raises(UserError, match="readable by group/others"):
        load_key(path)


def test_bad_key_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_key(tmp_path / "missing.key")
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    short.chmod(0o600)
    with pytest.raises(UserError, match="at least 32"):
        load_key(short)
    junk = tmp_path / "junk.key"
    junk.write_text("not hex at all\n")
    junk.chmod(0o600)
    with pytest.raises(UserError, match="hex"):
        load_key(junk)


def test_link_serve_refuses_world_readable_key_in_one_line(tmp_path):
    key = keygen(tmp_path / "k.key")
    key.chmod(0o644)
    out = subprocess.run(
        [sys.executable, "-m", "ugv_stack.cli", "link", "serve", "--robot", ROBOT,
         "--db", str(tmp_path / "q.db"), "--key", str(key), "--listen", "tcp/127.0.0.1:0"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert out.returncode == 2
    assert "readable by group/others" in out.stderr and "chmod 600" in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_replay_cache_is_bounded_and_forgets_only_what_is_stale():
    key = b"k" * 32
    v = Verifier(key, ROBOT, max_skew_s=10, cache_max=3)
    s = Signer(key, ROBOT)
    raws = [s.envelope(KIND_SUBMIT, goal(), 100.0 + i) for i in range(5)]
    for i, env in enumerate(raws):
        v.verify(env, KIND_SUBMIT, 100.0 + i)
    assert len(v) == 3
    with pytest.raises(Reject) as e:  # evicted nonce: its timestamp is below the floor
        v.verify(raws[0], KIND_SUBMIT, 105.0)
    assert e.value.reason == R.STALE
    with pytest.raises(Reject) as e:
        v.verify(raws[4], KIND_SUBMIT, 105.0)
    assert e.value.reason == R.REPLAYED
    v2 = Verifier(key, ROBOT, max_skew_s=10)
    v2.verify(s.envelope(KIND_SUBMIT, goal(), 100.0), KIND_SUBMIT, 100.0)
    v2.verify(s.envelope(KIND_SUBMIT, goal(), 125.0), KIND_SUBMIT, 125.0)
    assert len(v2) == 1  # the first is past 2 x skew: it can no longer pass the skew check


def test_canonical_encoding_is_sorted_and_compact():
    assert canonical({"b": 1, "a": [1.5, "é"]}) == '{"a":[1.5,"é"],"b":1}'.encode()
    with pytest.raises(ValueError):
        canonical({"x": float("nan")})


def test_keys_and_session_config():
    k = LinkKeys("ugv1", "farm/north-field")
    assert k.goal_submit == "farm/north-field/ugv/ugv1/goal/submit"
    assert k.history_selector(5, 10) == "farm/north-field/ugv/ugv1/status/history?since=5;limit=10"
    assert all_robots("farm/f", "telemetry") == "farm/f/ugv/*/telemetry"
    for bad in ("ugv/1", "*", "a b", "", "@x"):
        with pytest.raises(UserError):
            LinkKeys(bad)
    conf = make_config(connect=["tcp/127.0.0.1:7447"])
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("listen/endpoints") == "[]"
    with pytest.raises(UserError, match="expected PROTOCOL/ADDRESS"):
        make_config(connect=["bogus"])
    for bad in ("tcp/127.0.0.1", "tcp/127.0.0.1:abc", "tcp/127.0.0.1:70000", "tcp/:7447"):
        with pytest.raises(UserError, match="HOST:PORT"):  # zenoh would retry these forever
            make_config(connect=[bad])
    assert make_config(listen=["tcp/127.0.0.1:0"])  # any free port, to listen
    with pytest.raises(UserError, match="protocol 'tpc' is not one of"):
        make_config(connect=["tpc/127.0.0.1:7447"])
    for ok in ("tcp/[::1]:7447", "tls/robot.local:7447", "udp/10.0.0.2:7447?rel=0"):
        assert make_config(connect=[ok])
    with pytest.raises(UserError, match="not found"):
        make_config(config_file="/nonexistent.json5")


@pytest.mark.parametrize("name", ["router.json5", "robot.json5", "ground.json5"])
def test_deploy_configs_load_in_zenoh(name):
    import json

    conf = make_config(config_file=DEPLOY / name)
    assert conf.get_json("scouting/multicast/enabled") == "false"
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"]
    if name == "router.json5":
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] and acl["default_permission"] == "deny"
        rules = {r["id"]: r for r in acl["rules"]}
        submitters = set()  # subjects allowed to send queries on goal/** into the router
        for pol in acl["policies"]:
            for rid in pol["rules"]:
                r = rules[rid]
                goal_keys = [k for k in r["key_exprs"] if "/goal/" in k]
                if (
                    r["permission"] == "allow"
                    and "ingress" in r["flows"]
                    and "query" in r["messages"]
                    and goal_keys
                ):
                    submitters.update(pol["subjects"])
        assert submitters == {"ground"}
        subjects = {s["id"]: s for s in acl["subjects"]}
        assert subjects["ground"]["cert_common_names"] == ["ground-station"]


def test_protocol_doc_example_envelope_verifies():
    import json

    doc = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()
    block = doc.split("<!-- example-envelope -->", 1)[1].split("```json", 1)[1].split("```", 1)[0]
    env = json.loads(block)
    body = Verifier(bytes(range(32)), "ugv1").verify(env, KIND_SUBMIT, env["ts"])
    assert body["crop_id"] == "R3-P6"
    with pytest.raises(Reject):
        Verifier(bytes(range(32)), "ugv1").verify(
            {**env, "ts": env["ts"] + 1}, KIND_SUBMIT, env["ts"]
        )


def test_link_serve_names_the_prefix_of_a_field_whose_name_is_not_a_key_chunk(tmp_path):
    """A field named "North Field #2" is served under farm/North-Field--2: the ready line
    carries the prefix and a one-line note tells the user what to give ground commands."""
    text = Path(DEMO_FIELD).read_text()
    assert "name: demo-field" in text
    field = tmp_path / "north.yaml"
    field.write_text(text.replace("name: demo-field", 'name: "North Field #2"'))
    key = keygen(tmp_path / "k.key")
    proc = subprocess.Popen(
        [sys.executable, "-m", "ugv_stack.cli", "link", "serve", "--robot", ROBOT,
         "--field", str(field), "--db", str(tmp_path / "q.db"), "--key", str(key),
         "--listen", "tcp/127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        ready = json.loads(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert ready["event"] == "ready" and ready["prefix"] == "farm/North-Field--2"
    assert ready["base"] == f"farm/North-Field--2/ugv/{ROBOT}"
    note = [line for line in err.splitlines() if "not a key chunk" in line]
    assert len(note) == 1 and "--prefix farm/North-Field--2" in note[0]
    assert proc.returncode == 0

"""Evaluation: summary rates on constructed records, a real ONNX model in the simulator, and
``ugv-stack eval`` refusing bad models with one line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ugv_stack.cli import main
from ugv_stack.policy.card import write_card
from ugv_stack.policy.evaluate import OUTCOMES, EvalSpec, evaluate, format_table, summarise
from ugv_stack.policy.observation import DEFAULT_LAYOUT

KEYS = (
    "episodes",
    "success_rate",
    "collision_rate",
    "crop_contact_rate",
    "person_contact_rate",
    "timeout_rate",
    "mean_path_length_m",
    "mean_time_to_goal_s",
    "path_ratio",
)
RATES = [k for k in KEYS if k.endswith("_rate")]


def _rec(outcome, path=2.0, shortest=1.6, t=10.0, person=math.inf):
    return {
        "outcome": outcome,
        "path_length_m": path,
        "shortest_path_m": shortest,
        "time_s": t,
        "min_person_dist_m": person,
    }


def test_summarise_rates_means_and_path_ratio():
    recs = [
        _rec("success", 2.0, 1.6, 10.0, 0.8),
        _rec("success", 3.0, 2.0, 14.0, 1.5),
        _rec("collision", 0.5, 1.0, 3.0),
        _rec("crop_contact"),
        _rec("person_contact", person=-0.05),
        _rec("timeout", 9.0, 4.0, 60.0),
        _rec("success", 1.0, 0.0, 5.0),  # shortest 0: no path ratio from it
        _rec("timeout"),
    ]
    r = summarise(recs)
    assert r["episodes"] == 8
    assert r["success_rate"] == pytest.approx(3 / 8)
    assert r["collision_rate"] == r["crop_contact_rate"] == r["person_contact_rate"] == 1 / 8
    assert r["timeout_rate"] == pytest.approx(2 / 8)
    assert sum(r[k] for k in RATES) == pytest.approx(1.0)
    # Means over successes only.
    assert r["mean_path_length_m"] == pytest.approx(2.0)
    assert r["mean_time_to_goal_s"] == pytest.approx(29.0 / 3)
    assert r["path_ratio"] == pytest.approx((2.0 / 1.6 + 3.0 / 2.0) / 2)
    assert r["min_person_dist_m"] == pytest.approx(-0.05)
    table = format_table(r)
    assert "37.5%" in table and "path ratio" in table


def test_summarise_without_success_or_people():
    r = summarise([_rec("timeout"), _rec("collision")])
    assert r["success_rate"] == 0.0 and r["timeout_rate"] == 0.5
    assert r["mean_path_length_m"] is None and r["mean_time_to_goal_s"] is None
    assert r["path_ratio"] is None
    assert r["min_person_dist_m"] is None  # nobody seen: None, not Infinity (JSON has none)
    json.loads(json.dumps(r), parse_constant=_no_constants)
    assert "-" in format_table(r)
    with pytest.raises(ValueError, match="no episode records"):
        summarise([])


def _no_constants(name):
    raise AssertionError(f"{name} in JSON output")


def _onnx_model(path, n_obs: int = DEFAULT_LAYOUT.size, layout=DEFAULT_LAYOUT):
    """A real ONNX graph with its card: a proportional heading controller, v = 0.15 m/s,
    w = 2.5 * goal angle, clipped to the action limits (no training needed)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    w_mat = np.zeros((n_obs, 2), np.float32)
    w_mat[min(layout.n_sectors + 1, n_obs - 1), 1] = 2.5 * math.pi  # obs[41] = angle / pi
    consts = {
        "W": w_mat,
        "b": np.array([0.15, 0.0], np.float32),
        "hi": np.array([layout.v_max, layout.w_max], np.float32),
        "lo": np.array([0.0, -layout.w_max], np.float32),
    }
    nodes = [
        helper.make_node("MatMul", ["obs", "W"], ["m"]),
        helper.make_node("Add", ["m", "b"], ["a"]),
        helper.make_node("Min", ["a", "hi"], ["c"]),
        helper.make_node("Max", ["c", "lo"], ["cmd"]),
    ]
    graph = helper.make_graph(
        nodes,
        "heading",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", n_obs])],
        [helper.make_tensor_value_info("cmd", TensorProto.FLOAT, ["batch", 2])],
        [numpy_helper.from_array(v, k) for k, v in consts.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    write_card(path, {"name": path.stem, "observation": layout.to_dict()})
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return _onnx_model(tmp_path_factory.mktemp("eval") / "heading.onnx")


def test_evaluate_a_real_model_three_episodes(model):
    spec = EvalSpec(model=str(model), mode="dynamic", episodes=3, seed=0, workers=1)
    r = evaluate(spec, progress=False)
    assert set(KEYS) <= set(r)
    assert r["episodes"] == 3 and r["mode"] == "dynamic" and r["model"] == str(model)
    assert r["environment"] == "ugv/FarmNav-v2"
    assert sum(r[k] for k in RATES) == pytest.approx(1.0)
    for k in RATES:
        assert r[k] * 3 == pytest.approx(round(r[k] * 3))  # whole episodes
    if r["success_rate"] > 0:
        assert r["mean_path_length_m"] > 0 and r["mean_time_to_goal_s"] > 0
    json.loads(json.dumps(r), parse_constant=_no_constants)
    # Deterministic: the same spec gives the same figures.
    assert evaluate(spec, progress=False) == r


def test_eval_cli_json_on_a_field(model, capsys):
    rc = main(
        [
            "eval",
            "--model",
            str(model),
            "--field",
            "deploy/fields/demo_field.yaml",
            "--mode",
            "static",
            "--episodes",
            "2",
            "--workers",
            "1",
            "--json",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    r = json.loads(out, parse_constant=_no_constants)
    assert set(KEYS) <= set(r) and r["episodes"] == 2
    assert r["field"] == "deploy/fields/demo_field.yaml" and r["min_person_dist_m"] is None
    assert sum(r[k] for k in RATES) == pytest.approx(1.0)
    assert set(OUTCOMES) == {k[: -len("_rate")] for k in RATES}


def _bad_models(tmp_path, model):
    card = model.with_name("heading.card.json").read_text()
    missing = tmp_path / "none.onnx"
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x01garbage" * 10)
    (tmp_path / "corrupt.card.json").write_text(card)
    mismatch = tmp_path / "mismatch.onnx"
    mismatch.write_bytes(model.read_bytes())
    c = json.loads(card)
    c["observation"]["n_sectors"] = 24
    (tmp_path / "mismatch.card.json").write_text(json.dumps(c))
    nocard = tmp_path / "nocard.onnx"
    nocard.write_bytes(model.read_bytes())
    narrow = _onnx_model(tmp_path / "narrow.onnx", n_obs=28)  # graph 28 wide, card says 44
    return [
        (missing, "model file not found"),
        (corrupt, "not a loadable ONNX model"),
        (mismatch, "n_sectors is 24 in the card"),
        (nocard, "model card not found"),
        (narrow, "does not match the card's observation size 44"),
    ]


def test_eval_cli_rejects_bad_models_in_one_line(model, tmp_path, capsys):
    for path, needle in _bad_models(tmp_path, model):
        rc = main(["eval", "--model", str(path), "--episodes", "1", "--workers", "1", "--json"])
        cap = capsys.readouterr()
        lines = cap.err.strip().splitlines()
        assert rc == 2, (path, cap.err)
        assert len(lines) == 1 and lines[0].startswith("ugv-stack: error: "), cap.err
        assert needle in lines[0] and path.stem in lines[0]  # names the file
        assert "Traceback" not in cap.err and cap.out == ""


def test_eval_cli_rejects_bad_arguments(model, tmp_path, capsys):
    for args, needle in [
        (["--episodes", "0"], "--episodes"),
        (["--field", str(tmp_path / "nofield.yaml")], "--field"),
    ]:
        rc = main(["eval", "--model", str(model), "--workers", "1", *args])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0]
    # A file that is not a field map fails before any worker or progress bar starts.
    bad = tmp_path / "goals.yaml"
    bad.write_text("crops: []\n")
    rc = main(["eval", "--model", str(model), "--field", str(bad), "--workers", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [err[-1]] and "goals.yaml" in err[0] and "size" in err[0]


def test_eval_cli_gate_reports_its_settings_and_where_people_were_met(model, capsys):
    args = ["eval", "--model", str(model), "--field", "deploy/fields/demo_field.yaml"]
    args += ["--episodes", "2", "--workers", "1", "--json", "--gate-m", "50", "--gate-range-m"]
    rc = main([*args, "20", "--gate-walkways"])
    r = json.loads(capsys.readouterr().out, parse_constant=_no_constants)
    assert rc == 0 and r["shield"] is False
    assert r["gate"] == {
        "clear_m": 50.0,
        "range_m": 20.0,
        "horizon_s": 4.0,
        "walkways": True,
        "outside_only": False,
        "motions": False,
        "cap_m": 0.5,
        "check_command": False,
        "growth_mps": 0.0,
        "latest_contact": False,
    }
    # Someone is always in sight and closer than 50 m: the gate holds the robot, except when
    # standing would be worse than driving on.
    assert r["gate_stop_share"] > 0.5 and r["success_rate"] == 0.0
    for k in ("person_contact_standing_rate", "person_contact_in_walkway_rate"):
        assert 0.0 <= r[k] <= r["person_contact_rate"]
    rc = main(["eval", "--model", str(model), "--episodes", "1", "--workers", "1", "--json"])
    r = json.loads(capsys.readouterr().out, parse_constant=_no_constants)
    assert rc == 0 and r["gate"] is None and r["gate_stop_share"] == 0.0


def test_eval_cli_people_estimates_from_the_tracker_are_reported(model, capsys):
    args = ["eval", "--model", str(model), "--field", "deploy/fields/demo_field.yaml"]
    args += ["--episodes", "1", "--workers", "1", "--json"]
    rc = main([*args, "--people-estimates", "tracker", "--gate-m", "0.3", "--gate-motions"])
    r = json.loads(capsys.readouterr().out, parse_constant=_no_constants)
    assert rc == 0 and r["people_estimates"] == "tracker" and r["gate"]["motions"] is True
    assert sum(r[k] for k in RATES) == pytest.approx(1.0)
    rc = main(args)
    r = json.loads(capsys.readouterr().out, parse_constant=_no_constants)
    assert rc == 0 and r["people_estimates"] == "model"


def test_eval_cli_rejects_bad_gate_options_in_one_line(model, capsys):
    for args, needle in [
        (["--gate-range-m", "8"], "--gate-range-m: only with --gate-m"),
        (["--gate-walkways"], "--gate-walkways: only with --gate-m"),
        (["--gate-check-command"], "--gate-check-command: only with --gate-m"),
        (["--gate-growth", "0.1"], "--gate-growth: only with --gate-m"),
        (["--gate-cap-m", "0.3"], "--gate-cap-m: only with --gate-m"),
        (["--gate-latest-contact"], "--gate-latest-contact: only with --gate-m"),
        (
            ["--gate-m", "0.3", "--gate-motions", "--gate-latest-contact"],
            "latest_contact: only with check_command",
        ),
        (["--gate-m", "0.3", "--gate-cap-m", "0"], "gate cap_m: must be > 0"),
        (["--gate-m", "0.3", "--gate-motions", "--gate-growth", "0.1"], "only with check_command"),
        (["--gate-m", "0.3", "--gate-check-command"], "check_command: only with motions"),
        (["--gate-outside-only"], "--gate-outside-only: only with --gate-m"),
        (["--gate-m", "-1"], "--gate: gate clear_m: must be > 0, got -1.0"),
        (["--gate-m", "0.3", "--gate-horizon-s", "inf"], "gate horizon_s: expected a finite"),
        (["--gate-m", "0.3", "--shield"], "--gate-m: not with --shield"),
    ]:
        rc = main(["eval", "--model", str(model), "--episodes", "1", "--workers", "1", *args])
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0], (args, cap.err)
        assert "Traceback" not in cap.err and cap.out == ""


def test_write_card_keeps_the_tracker_estimates_row_apart(tmp_path, capsys):
    from ugv_stack.policy.card import read_card

    m = _onnx_model(tmp_path / "h.onnx")
    args = ["eval", "--model", str(m), "--field", "deploy/fields/demo_field.yaml"]
    args += ["--episodes", "1", "--workers", "1", "--write-card", "--json"]
    assert main(args) == 0 and main([*args, "--people-estimates", "tracker"]) == 0
    capsys.readouterr()
    ev = read_card(m)["evaluation"]
    model_row = ev["dynamic/raw/deploy/fields/demo_field.yaml"]
    tracker_row = ev["dynamic/raw/deploy/fields/demo_field.yaml/tracker"]
    assert model_row["people_estimates"] == "model" and model_row["episodes"] == 1
    assert tracker_row["people_estimates"] == "tracker" and tracker_row["episodes"] == 1

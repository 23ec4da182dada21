"""`ugv-stack demo` end to end, in process and over the real zenoh link, with the shipped model."""

import json

import pytest

from ugv_stack.cli import main
from ugv_stack.policy.card import read_card
from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

# One diseased plant 1.6 m down the first lane from the dock (1.1, 2.0).
ONE_GOAL = {
    "schema": "ugv.goal/1",
    "goal_id": "2b1f4d0e-6a53-4bd7-9c0e-1f2a3b4c5d6e",
    "crop_id": "R1-P5",
    "x": 2.7,
    "y": 2.0,
    "priority": 1,
    "disease": "late_blight",
    "confidence": 0.9,
    "created_at": 1765699200.0,
}


def test_shipped_model_loads_with_a_matching_card():
    card = read_card(DEFAULT_MODEL)
    assert card["algo"] == "td3" and card["parity_max_abs_diff"] <= 1e-5
    v, w = OnnxPolicy()(__import__("numpy").zeros(44, "float32"))
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0


@pytest.mark.parametrize("linked", [False, True], ids=["in-process", "zenoh-link"])
def test_demo_sprays_a_goal_and_writes_its_report(tmp_path, capsys, linked):
    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps(ONE_GOAL))
    args = ["demo", "--goals", str(goals), "--mode", "static", "--out", str(tmp_path / "out")]
    assert main(args + ([] if linked else ["--in-process"])) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [g["crop_id"] for g in report["goals"]] == ["R1-P5"]
    assert report["goals"][0]["outcome"] == "sprayed"
    assert report["goals"][0]["final_error_m"] <= 0.25
    assert report["plant_contacts"] == 0 and report["person_contacts_while_moving"] == 0
    assert (tmp_path / "out" / "trajectory.png").stat().st_size > 10_000
    if linked:
        assert report["link"]["acknowledged"] == 1 and report["link"]["rejected"] == 0
        assert report["link"]["final_states"] == {"R1-P5": "sprayed"}
    out = capsys.readouterr().out
    assert "sprayed 1/1" in out


def test_demo_rejects_a_bad_goal_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "goals.json"
    bad.write_text(json.dumps(dict(ONE_GOAL, x=3.0, y=1.6)))  # on a plant of row 1
    assert main(["demo", "--goals", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugv-stack: error:") and "\n" not in err


def test_an_onboard_process_that_dies_before_ready_is_named_by_its_last_error_line():
    import subprocess
    import sys

    from ugv_stack.commands.demo_link import _StderrTail, _wait_ready
    from ugv_stack.errors import UserError

    code = "import sys; print('warming up', file=sys.stderr); sys.exit('error: no such field')"
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    with pytest.raises(UserError, match=r"^the onboard process exited: error: no such field$"):
        _wait_ready(proc, 10.0, _StderrTail(proc))

"""The simulator's commands: ``sim episode``, ``bench sim`` and the interim ``demo``."""

import json

import pytest

from ugv_stack.cli import main


def test_sim_episode_writes_picture_and_summary(tmp_path, capsys):
    rc = main(
        [
            "sim",
            "episode",
            "--mode",
            "static",
            "--policy",
            "scripted",
            "--seed",
            "2",
            "--out",
            str(tmp_path),
            "--json",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["outcome"] == "success" and summary["field"] == "demo-field"
    assert (tmp_path / "episode.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "episode.json").read_text())["steps"] == summary["steps"]


def test_sim_episode_random_on_a_generated_field(tmp_path, capsys):
    rc = main(
        [
            "sim",
            "episode",
            "--generated",
            "--seed",
            "4",
            "--mode",
            "dynamic",
            "--policy",
            "random",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "generated-4 dynamic random seed 4:" in out and (tmp_path / "episode.png").exists()


def test_bench_sim_json_keys(capsys):
    assert main(["bench", "sim", "--steps", "150", "--scans", "50", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["beams"] == 360
    for mode in ("static", "dynamic"):
        assert res[mode]["steps_per_s"] > 0 and res[mode]["steps"] == 150
    assert res["lidar_scans_per_s"] > 0
    assert set(res["reference_ms"]) == {"before", "after"}
    assert res["reference_ms"]["after"]["python_loop_ms"] > 0


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["sim", "episode", "--field", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugv-stack: error:") and "not found" in err and "\n" not in err
    with pytest.raises(SystemExit) as e:  # argparse: one line naming the argument, then exit 2
        main(["bench", "sim", "--steps", "0"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--steps" in err and "must be an integer >= 1" in err and "\n" not in err
    assert main(["demo", "--goals", str(tmp_path / "none.json"), "--out", str(tmp_path)]) == 2


def test_unwritable_output_is_one_line_error(tmp_path, capsys):
    """An output path that cannot be written (a file where a folder must be) is a one-line
    error naming the path, not a traceback."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    target = blocker / "field.yaml"
    assert main(["field", "generate", "--seed", "1", "--out", str(target)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugv-stack: error:") and str(target) in err and "\n" not in err

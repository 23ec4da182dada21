"""The simulator's commands: ``sim episode``, ``bench sim`` and the interim ``demo``."""

import json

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


def test_demo_writes_trajectory_and_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--goals", "1", "--mode", "static"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["goals_requested"] == 1 and len(report["legs"]) == 1
    assert report["legs"][0]["outcome"] == "success"
    assert (tmp_path / "trajectory.png").stat().st_size > 10_000
    assert "plants reached" in capsys.readouterr().out


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["sim", "episode", "--field", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugv-stack: error:") and "not found" in err and "\n" not in err
    assert main(["bench", "sim", "--steps", "0"]) == 2
    assert main(["demo", "--goals", "0", "--out", str(tmp_path)]) == 2

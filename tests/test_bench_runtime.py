"""``ugv-stack bench runtime``: the latency report's shape, repeats and bad flags."""

import json

import pytest

from ugv_stack.cli import main

STAGES = {"estimate_us", "observe_us", "odom_imu_us", "policy_us", "shield_us", "localise_us"}


def test_bench_runtime_json_reports_every_stage_and_the_median_of_runs(tmp_path, capsys):
    rc = main(["bench", "runtime", "--goals", "1", "--runs", "2", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (tmp_path / "latency.png").stat().st_size > 20_000
    saved = json.loads((tmp_path / "runtime.json").read_text())
    assert saved["runs"] == out["runs"] and saved["tick_p99_us"] == out["tick_p99_us"]
    assert out["goals"] == 1 and out["beams"] == 360 and out["policy"] == "onnx"
    assert STAGES <= set(out["stages"])
    assert len(out["runs"]) == 2
    p99s = sorted(r["tick_p99_us"] for r in out["runs"])
    assert out["tick_p99_us"] == pytest.approx(sum(p99s) / 2, abs=0.11)  # median of two
    for r in out["runs"]:
        assert 0 < r["tick_p50_us"] <= r["tick_p99_us"] <= r["tick_max_us"]
    # One goal of the demo: far fewer ticks than the six-goal mission's 4,078, and the same
    # mission each run (the counts come from the runs' identical ticks).
    assert 50 < out["ticks"] < 4078
    assert out["stages"]["odom_imu_us"]["n"] == out["ticks"]
    assert 0 < out["scan_ticks"]["n"] < out["ticks"]
    for when in ("before", "after"):  # the machine's speed, next to the figures it explains
        assert out["reference_ms"][when]["python_loop_ms"] > 0
        assert out["reference_ms"][when]["numpy_5x5_ms"] > 0


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--runs", "0"], "--runs must be at least 1, got 0"),
        (["--goals", "7"], "--goals must be between 1 and 6, got 7"),
    ],
)
def test_bench_runtime_bad_flags_are_one_line_errors(flags, message, capsys):
    rc = main(["bench", "runtime", *flags])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"ugv-stack: error: bench runtime: {message}"

"""``ugv-stack bench tracker``: the tracker's misses and errors against the truth."""

import json
import math

import numpy as np
import pytest

from sim.tracker_accuracy import Samples, sample_tick, summarise
from ugv_stack.cli import main


def _walk(s: Samples, ticks: int, err: float, miss_every: int = 0) -> None:
    """A walker 1.5 m east of the robot walking north at 1 m/s, tracked ``err`` m too far
    east and ``err`` m/s too fast, unseen every ``miss_every``-th tick; a clutter track 2 m
    west of the robot every tick."""
    for t in range(ticks):
        people, vel = np.array([[1.5, 0.1 * t]]), np.array([[0.0, 1.0]])
        clutter = np.array([[-2.0, 0.0]])
        seen = not (miss_every and t % miss_every == 0)
        tp = np.vstack([people + [err, 0.0], clutter]) if seen else clutter
        tv = np.vstack([vel + [0.0, err], [[0.0, 0.0]]]) if seen else np.zeros((1, 2))
        sample_tick(s, 0, t, (0.0, 0.0), people, vel, tp, tv)


def test_errors_misses_and_false_tracks_are_counted_against_the_truth():
    s = Samples()
    _walk(s, 20, 0.1, miss_every=4)
    r = summarise(s)
    assert r["samples"] == 20 and r["ticks"] == 20
    assert r["miss_rate"] == pytest.approx(5 / 20)
    assert r["mean_miss_run_ticks"] == 1.0  # single ticks
    assert r["position_error_m"]["mean_xy"] == pytest.approx([0.1, 0.0])
    assert r["position_error_m"]["rms"] == pytest.approx(0.1)
    assert r["velocity_error_mps"]["mean_xy"] == pytest.approx([0.0, 0.1])
    assert r["false_tracks_per_tick"] == 1.0  # the clutter track, every tick
    assert r["velocity_error_autocorr"]["1"] == [None, None]  # a constant error: undefined
    by = {b["from_m"]: b for b in r["miss_rate_by_range"]}
    assert by[1.0]["samples"] <= 20 and by[0.0]["samples"] == 0 and by[0.0]["miss_rate"] is None


def test_a_walker_beyond_range_or_a_track_too_far_off_is_not_a_match():
    s = Samples()
    people, vel = np.array([[1.0, 0.0], [5.0, 0.0]]), np.zeros((2, 2))
    sample_tick(s, 0, 0, (0.0, 0.0), people, vel, np.array([[1.9, 0.0]]), np.zeros((1, 2)))
    assert s.dist == [1.0] and math.isnan(s.pos_err[0][0])  # 0.9 m off: a miss ...
    assert s.false_tracks == 1  # ... and a track near nobody
    with pytest.raises(ValueError, match="no walker came within range"):
        summarise(Samples())


def test_velocity_error_autocorrelation_sees_a_slow_error():
    s = Samples()
    for t in range(200):  # the error flips sign every 10 ticks: correlated at lag 1, not 10
        e = 0.2 if (t // 10) % 2 else -0.2
        people, vel = np.array([[1.0, 0.0]]), np.zeros((1, 2))
        sample_tick(s, 0, t, (0.0, 0.0), people, vel, people.copy(), np.array([[e, e]]))
    ac = summarise(s)["velocity_error_autocorr"]
    assert ac["1"][0] > 0.7 and ac["10"][0] < -0.9


def test_bench_tracker_cli_on_two_sil_episodes(tmp_path, capsys):
    out = tmp_path / "t"
    rc = main(
        ["bench", "tracker", "--episodes", "2", "--workers", "1", "--json", "--out", str(out)]
    )
    r = json.loads(capsys.readouterr().out)
    assert rc == 0 and r["bench"] == "tracker" and r["episodes"] == 2 and r["samples"] > 0
    assert 0.0 <= r["miss_rate"] <= 1.0 and r["position_error_m"]["rms"] < 0.5
    assert r["model_noise"]["miss_p"] == 0.05
    assert (out / "tracker.png").stat().st_size > 0
    assert json.loads((out / "tracker.json").read_text())["samples"] == r["samples"]
    assert sum(b["share"] for b in r["miss_rate_by_beams"]) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize(
    "args, needle",
    [(["--episodes", "0"], "--episodes: must be >= 1"), (["--model", "no.onnx"], "no.onnx")],
)
def test_bench_tracker_rejects_bad_arguments_in_one_line(args, needle, capsys):
    rc = main(["bench", "tracker", "--workers", "1", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0]


def test_misses_are_split_by_the_beams_that_reach_the_walker():
    s = Samples()
    people, vel = np.array([[1.0, 0.0], [2.0, 1.0]]), np.zeros((2, 2))
    for t in range(10):  # the first walker is hidden (0 beams) and missed, the second seen
        sample_tick(s, 0, t, (0.0, 0.0), people, vel, people[1:], vel[1:], beams=np.array([0, 9]))
    by = {b["beams_from"]: b for b in summarise(s)["miss_rate_by_beams"]}
    assert by[0]["miss_rate"] == 1.0 and by[0]["share"] == 0.5
    assert by[6]["miss_rate"] == 0.0 and by[6]["share"] == 0.5
    assert by[1]["miss_rate"] is None and by[1]["share"] == 0.0

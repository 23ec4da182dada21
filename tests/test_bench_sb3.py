"""``ugv-stack bench sb3``: the Trainer's on_step hook, the SB3 mapping and a tiny real run."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from toy_env import PointGoal  # noqa: E402

from ugv_stack.cli import main  # noqa: E402
from ugv_stack.commands import bench_sb3  # noqa: E402
from ugv_stack.policy.td3 import TD3Config  # noqa: E402
from ugv_stack.policy.train import Trainer, TrainSpec, load_checkpoint  # noqa: E402

TOY = {"hidden": [32, 32], "batch_size": 32, "learning_starts": 50, "n_envs": 1}


def _trainer(tmp_path, **kw) -> Trainer:
    spec = TrainSpec(n_workers=0, out=str(tmp_path), overrides=dict(TOY), **kw)
    return Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)


def test_on_step_time_is_off_the_training_clock(tmp_path):
    tr = _trainer(tmp_path, minutes=0.01)  # 0.6 s of training
    calls = []

    def hook(t, wall_s):
        calls.append(wall_s)
        if len(calls) == 1:
            time.sleep(0.5)  # an "evaluation"

    t0 = time.monotonic()
    ck = load_checkpoint(tr.run(on_step=hook))
    elapsed = time.monotonic() - t0
    assert elapsed >= 0.6 + 0.5
    assert 0.6 <= ck["wall_s"] <= elapsed - 0.45
    assert calls == sorted(calls) and calls[1] - calls[0] < 0.4  # the sleep is not counted


def test_on_step_returning_true_stops_the_run(tmp_path):
    tr = _trainer(tmp_path, steps=10**6)
    ck = load_checkpoint(tr.run(on_step=lambda t, w: t.env_steps >= 40))
    assert ck["env_steps"] == 40


def test_sb3_hyperparameters_match_the_fast_preset():
    cfg = TD3Config.preset("fast")
    hp, changed = bench_sb3.sb3_hyperparameters(cfg, cfg.n_envs)
    assert hp["gradient_steps"] / (hp["train_freq"] * cfg.n_envs) == cfg.updates_per_step
    assert hp["net_arch"] == [128, 128] and hp["batch_size"] == 256
    assert (hp["learning_rate"], hp["gamma"], hp["tau"]) == (1e-3, 0.99, 0.005)
    assert hp["learning_starts"] == 5000 and hp["action_noise_sigma"] == 0.1
    assert set(changed) == {"learning_starts", "gradient_steps", "net_arch", "action_noise_sigma"}
    assert "n_steps" not in hp  # one-step returns: nothing passed, any SB3 >= 2.3 takes it
    cfg.n_step = 3
    hp, changed = bench_sb3.sb3_hyperparameters(cfg, cfg.n_envs)
    assert hp["n_steps"] == 3 and changed["n_steps"] == [1, 3]


def test_schedule_time_to_and_ratio():
    s = bench_sb3.Schedule(600, 120)
    assert s.marks == [120, 240, 360, 480]  # 600 is the final evaluation after training
    assert s.due(100) is None and s.due(130) == 120 and s.due(130) is None
    assert bench_sb3.Schedule(60, 120).marks == []
    curve = [{"train_wall_s": 120, "success_rate": 0.3}, {"train_wall_s": 240, "success_rate": 0.6}]
    assert bench_sb3.time_to(curve, 0.5) == 240 and bench_sb3.time_to(curve, 0.8) is None
    ours = {"time_to_50_s": 120.0, "time_to_80_s": 240.0, "budget_s": 600}
    sb3 = {"time_to_50_s": 360.0, "time_to_80_s": None, "budget_s": 600}
    r = bench_sb3.ratios(ours, sb3)
    assert r["50"]["ratio"] == 3.0 and r["80"] == {"ratio": None, "lower_bound": 2.5}


def test_missing_sb3_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import now raises ImportError
    assert main(["bench", "sb3", "--minutes", "0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'ugv-stack[sb3]'" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "args", [["--minutes", "0"], ["--eval-episodes", "0"], ["--eval-every-min", "-1"]]
)
def test_bad_budget_is_rejected(args, capsys):
    with pytest.raises(SystemExit) as e:  # argparse's check of the flag, before any work
        main(["bench", "sb3", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert args[0] in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_tiny_real_run(tmp_path, capsys):
    """Both learners train for 3 s each on the real environment and are evaluated twice."""
    pytest.importorskip("stable_baselines3", reason="the optional extra 'sb3' is not installed")
    out = tmp_path / "b"
    args = ["bench", "sb3", "--minutes", "0.05", "--eval-every-min", "0.025"]
    args += ["--eval-episodes", "1", "--max-path-m", "1.5", "--json", "--out", str(out)]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert json.loads((out / "sb3_vs_ours.json").read_text())["ours"] == res["ours"]
    assert (out / "sb3_vs_ours.png").read_bytes()[:4] == b"\x89PNG"
    for name in ("ours", "sb3"):
        r = res[name]
        marks = [p["mark_s"] for p in r["curve"]]
        assert marks == [1.5, 3.0]
        walls = [p["train_wall_s"] for p in r["curve"]]
        assert walls[0] >= 1.5 and walls[1] >= 3.0 and walls[1] < 3.0 + 1.5
        steps = [p["env_steps"] for p in r["curve"]]
        assert 0 < steps[0] <= steps[1]
        for p in r["curve"]:
            assert sum(p["outcomes"].values()) == 1 and p["eval_steps"] > 0
        assert r["final_success_rate"] == r["curve"][-1]["success_rate"]
    assert res["sb3"]["hyperparameters"]["gradient_steps"] == 2
    assert res["env_kwargs"]["max_path_m"] == 1.5 and res["env_kwargs"]["reward"] == "progress"
    assert set(res["ratio_sb3_over_ours"]) == {"50", "80"}

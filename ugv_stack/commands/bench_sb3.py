"""``ugv-stack bench sb3``: our TD3 against Stable-Baselines3's TD3, success rate vs wall time.

Both train on ``FarmNavEnv(**farm_env_kwargs(TrainSpec(preset="fast", mode=...)))`` for the same
training wall-clock budget, one after the other (ours first). Every ``--eval-every-min`` of
training, and at the end, the current deterministic actor runs the same ``--eval-episodes``
eval-pool episodes (fields from ``EVAL_FIELD_SEEDS``, episode seeds as ``ugv-stack eval``);
evaluation time is excluded from the training clock.

SB3 gets our ``fast`` preset wherever it has the knob: net_arch (128, 128) for actor and critics
(SB3 default [400, 300]), learning_starts 5000 (default 100), Gaussian action noise 0.1 (default
none), and with the same 4 environments train_freq 1 step x gradient_steps 2, i.e. 0.5 updates
per environment step (default 1 step x 1 with one env). lr 1e-3, batch 256, gamma 0.99, tau
0.005, buffer 1M, policy delay 2, target noise 0.2 / clip 0.5 are SB3's defaults and ours alike.
Rewards reach SB3 multiplied by ``--sb3-reward-scale`` (default ours, 0.1) through a wrapper;
SB3's TD3 has no gradient clipping (ours clips at 10), no saturation penalty and no LayerNorm
in its MLPs (none is a knob of its TD3 policy; ours has LayerNorm after every hidden layer),
and steps its environments in-process between updates (ours overlaps a simulator process with
the learner). Both learners use one torch thread by default (``--sb3-threads``; on this 2-core
CPU two threads made SB3's actor forward about 5x slower while another process ran).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg_int, positive, positive_int
from ugv_stack.errors import UserError

THRESHOLDS = (0.5, 0.8)
SB3_MISSING = (
    "stable-baselines3 is not installed; install the optional extra: pip install 'ugv-stack[sb3]'"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sb3", help="our TD3 vs Stable-Baselines3 TD3: success vs wall time")
    p.add_argument("--minutes", type=positive, default=10.0, help="training budget for each [min]")
    p.add_argument("--mode", choices=["static", "dynamic"], default="static")
    p.add_argument("--eval-every-min", type=positive, default=2.0, help="evaluation period [min]")
    p.add_argument("--eval-episodes", type=positive_int, default=30)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--max-path-m", type=positive, default=None, help="cap task path length [m]")
    p.add_argument("--sb3-reward-scale", type=positive, default=None, help="default: ours (0.1)")
    p.add_argument("--sb3-vec", choices=["dummy", "subproc"], default="dummy")
    p.add_argument(
        "--sb3-threads", type=positive_int, default=1, help="torch threads (ours uses 1)"
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default=None, help="write OUT/sb3_vs_ours.json and .png")
    p.set_defaults(func=_run)


def require_sb3():
    try:
        import stable_baselines3
    except ImportError:
        raise UserError(SB3_MISSING) from None
    return stable_baselines3


# -- evaluation --------------------------------------------------------------------------------
def eval_seeds(seed: int, n: int) -> list[int]:
    from ugv_stack.policy.splits import EVAL_EPISODE_SEED_OFFSET

    return [EVAL_EPISODE_SEED_OFFSET + seed * 100_000 + i for i in range(n)]


def run_actor_episodes(env, act: Callable, seeds: list[int]) -> dict:
    """One episode per seed with ``act(obs) -> normalised action``; outcome counts and rate."""
    import numpy as np

    outcomes: Counter[str] = Counter()
    steps = 0
    for s in seeds:
        obs, _ = env.reset(seed=int(s))
        while True:
            obs, _, term, trunc, info = env.step(np.clip(act(obs), -1.0, 1.0).astype(np.float32))
            steps += 1
            if term or trunc:
                break
        outcomes[info["outcome"]] += 1
    return {
        "success_rate": outcomes["success"] / len(seeds),
        "outcomes": dict(sorted(outcomes.items())),
        "eval_steps": steps,
    }


def time_to(curve: list[dict], level: float) -> float | None:
    """Training wall time [s] of the first evaluation at or above ``level``, else None."""
    for p in curve:
        if p["success_rate"] >= level:
            return p["train_wall_s"]
    return None


class Schedule:
    """Evaluation marks [s] before the budget; the final evaluation comes after training."""

    def __init__(self, budget_s: float, every_s: float) -> None:
        k = max(0, math.ceil(budget_s / every_s - 1e-9) - 1)
        self.marks = [every_s * (i + 1) for i in range(k)]

    def due(self, t: float) -> float | None:
        if self.marks and t >= self.marks[0]:
            return self.marks.pop(0)
        return None


class Curve:
    """Evaluates a learner at marks, recording points and eval wall time."""

    def __init__(self, env, seeds: list[int], name: str, log: bool) -> None:
        self.env, self.seeds, self.name, self.log = env, seeds, name, log
        self.points: list[dict] = []
        self.eval_wall_s = 0.0

    def evaluate(self, act: Callable, mark_s: float, train_wall_s: float, **counters) -> None:
        t0 = time.perf_counter()
        res = run_actor_episodes(self.env, act, self.seeds)
        dt = time.perf_counter() - t0
        self.eval_wall_s += dt
        self.points.append(
            dict(
                mark_s=round(mark_s, 1),
                train_wall_s=round(train_wall_s, 1),
                **counters,
                **res,
                eval_wall_s=round(dt, 1),
            )
        )
        if self.log:
            print(
                f"\n[{self.name}] {train_wall_s / 60:5.2f} min: success "
                f"{res['success_rate']:.0%} {res['outcomes']} (eval {dt:.0f} s)",
                file=sys.stderr,
            )


def summary(curve: Curve, budget_s: float) -> dict:
    pts = curve.points
    return {
        "curve": pts,
        **{f"time_to_{int(x * 100)}_s": time_to(pts, x) for x in THRESHOLDS},
        "final_success_rate": pts[-1]["success_rate"] if pts else None,
        "best_success_rate": max(p["success_rate"] for p in pts) if pts else None,
        "budget_s": budget_s,
        "eval_wall_s": round(curve.eval_wall_s, 1),
    }


# -- the two learners --------------------------------------------------------------------------
def train_ours(spec, eval_env, seeds: list[int], every_s: float, log: bool) -> dict:
    import torch

    from ugv_stack.policy.train import Trainer

    budget_s = spec.minutes * 60
    tr = Trainer(spec, progress=log)
    curve, sched = Curve(eval_env, seeds, "ours", log), Schedule(budget_s, every_s)

    def act(obs):
        with torch.no_grad():
            return tr.agent.actor(torch.as_tensor(obs[None], dtype=torch.float32)).numpy()[0]

    def counters() -> dict:
        return {
            "env_steps": tr.env_steps,
            "episodes": tr.episode,
            "updates": tr.agent.n_updates,
        }

    def hook(t: Trainer, wall_s: float) -> None:
        mark = sched.due(wall_s)
        if mark is not None:
            curve.evaluate(act, mark, wall_s, **counters())

    tr.run(on_step=hook)
    train_s = float(torch.load(tr.ck_dir / "last.pt", weights_only=False)["wall_s"])
    curve.evaluate(act, budget_s, train_s, **counters())
    out = summary(curve, budget_s)
    out["hyperparameters"] = tr.cfg.to_dict()
    out["torch_threads"] = torch.get_num_threads()
    return out


def _sb3_env(kw: dict, reward_scale: float):
    from stable_baselines3.common.monitor import Monitor

    from ugv_stack.policy.train import make_farm_env

    env = make_farm_env(**kw)
    if reward_scale != 1.0:
        import gymnasium as gym

        env = gym.wrappers.TransformReward(env, lambda r: r * reward_scale)
    return Monitor(env)


def sb3_hyperparameters(cfg, n_envs: int) -> tuple[dict, dict]:
    """SB3 TD3 keyword arguments matching ``cfg`` (our TD3Config), and what differs from SB3's
    defaults (name -> [sb3 default, ours])."""
    gradient_steps = cfg.updates_per_step * n_envs
    if abs(gradient_steps - round(gradient_steps)) > 1e-9 or gradient_steps < 1:
        raise UserError(f"updates_per_step {cfg.updates_per_step} x {n_envs} envs: not an integer")
    if cfg.actor_lr != cfg.critic_lr:
        raise UserError("SB3 TD3 has one learning rate; our preset's actor and critic lr differ")
    kw = {
        "learning_rate": cfg.actor_lr,
        "buffer_size": cfg.buffer_size,
        "learning_starts": cfg.learning_starts,
        "batch_size": cfg.batch_size,
        "tau": cfg.tau,
        "gamma": cfg.gamma,
        "train_freq": 1,
        "gradient_steps": int(round(gradient_steps)),
        "policy_delay": cfg.policy_delay,
        "target_policy_noise": cfg.target_noise,
        "target_noise_clip": cfg.noise_clip,
        "net_arch": list(cfg.hidden),
        "action_noise_sigma": cfg.expl_noise,
    }
    defaults = {
        "learning_rate": 1e-3,
        "buffer_size": 1_000_000,
        "learning_starts": 100,
        "batch_size": 256,
        "tau": 0.005,
        "gamma": 0.99,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_delay": 2,
        "target_policy_noise": 0.2,
        "target_noise_clip": 0.5,
        "net_arch": [400, 300],
        "action_noise_sigma": None,
    }
    if cfg.n_step != 1:  # SB3 has n-step returns since 2.6 (``n_steps``); passed only when used
        kw["n_steps"], defaults["n_steps"] = cfg.n_step, 1
    changed = {k: [defaults[k], v] for k, v in kw.items() if defaults[k] != v}
    return kw, changed


def train_sb3(
    spec,
    cfg,
    eval_env,
    seeds: list[int],
    every_s: float,
    log: bool,
    reward_scale: float,
    vec: str,
    threads: int,
) -> dict:
    import functools

    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from ugv_stack.policy.train import farm_env_kwargs

    torch.set_num_threads(threads)
    budget_s = spec.minutes * 60
    n_envs = cfg.n_envs
    hp, changed = sb3_hyperparameters(cfg, n_envs)
    fns = [functools.partial(_sb3_env, farm_env_kwargs(spec), reward_scale) for _ in range(n_envs)]
    venv = SubprocVecEnv(fns, start_method="spawn") if vec == "subproc" else DummyVecEnv(fns)
    sigma = hp.pop("action_noise_sigma")
    net_arch = hp.pop("net_arch")
    model = TD3(
        "MlpPolicy",
        venv,
        action_noise=NormalActionNoise(np.zeros(2), sigma * np.ones(2)),
        policy_kwargs={"net_arch": net_arch},
        seed=spec.seed,
        device="cpu",
        verbose=0,
        **hp,
    )
    curve, sched = Curve(eval_env, seeds, "sb3", log), Schedule(budget_s, every_s)

    def act(obs):
        return model.predict(obs, deterministic=True)[0]

    def counters() -> dict:
        return {
            "env_steps": int(model.num_timesteps),
            "episodes": int(model._episode_num),
            "updates": int(model._n_updates),
        }

    class EvalCallback(BaseCallback):
        """Stops at the budget and evaluates at the marks; eval time is off the clock."""

        def _on_training_start(self) -> None:
            self.t0, self.paused, self.train_s = time.monotonic(), 0.0, 0.0
            self.bar = None
            if log:
                from tqdm import tqdm

                self.bar = tqdm(total=round(budget_s), unit="s", desc="sb3", file=sys.stderr)

        def _on_step(self) -> bool:
            now = time.monotonic()
            self.train_s = now - self.t0 - self.paused
            if self.bar is not None and self.train_s - self.bar.n >= 1.0:
                self.bar.update(int(self.train_s - self.bar.n))
            if self.train_s >= budget_s:
                return False
            mark = sched.due(self.train_s)
            if mark is not None:
                curve.evaluate(act, mark, self.train_s, **counters())
                self.paused += time.monotonic() - now
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    cb = EvalCallback()
    try:
        model.learn(total_timesteps=10**12, callback=cb)
    finally:
        venv.close()
    curve.evaluate(act, budget_s, cb.train_s, **counters())
    out = summary(curve, budget_s)
    out.update(
        {
            "version": require_sb3().__version__,
            "hyperparameters": dict(hp, net_arch=net_arch, action_noise_sigma=sigma),
            "changed_from_sb3_defaults": changed,
            "n_envs": n_envs,
            "vec_env": vec,
            "reward_scale": reward_scale,
            "torch_threads": threads,
        }
    )
    return out


# -- report ------------------------------------------------------------------------------------
def ratios(ours: dict, sb3: dict) -> dict:
    """SB3 time to reach X / ours; where only ours reached X, a lower bound (budget / ours)."""
    out = {}
    for x in THRESHOLDS:
        key = f"time_to_{int(x * 100)}_s"
        a, b = ours[key], sb3[key]
        if a and b:
            out[f"{int(x * 100)}"] = {"ratio": b / a, "lower_bound": None}
        elif a and b is None:
            out[f"{int(x * 100)}"] = {"ratio": None, "lower_bound": sb3["budget_s"] / a}
        else:
            out[f"{int(x * 100)}"] = {"ratio": None, "lower_bound": None}
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, label in (("ours", "ours (TD3, fast preset)"), ("sb3", "Stable-Baselines3 TD3")):
        pts = result[name]["curve"]
        ax.plot(
            [p["train_wall_s"] / 60 for p in pts],
            [p["success_rate"] for p in pts],
            marker="o",
            label=label,
        )
    for x in THRESHOLDS:
        ax.axhline(x, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training wall time [min] (evaluation excluded)")
    ax.set_ylabel(f"success rate ({result['eval_episodes']} eval episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"TD3 on FarmNav {result['mode']}: ours vs SB3, seed {result['seed']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_bench(a: argparse.Namespace) -> dict:
    if not a.minutes > 0:
        raise UserError(f"--minutes: must be > 0, got {a.minutes}")
    if not a.eval_every_min > 0:
        raise UserError(f"--eval-every-min: must be > 0, got {a.eval_every_min}")
    if a.eval_episodes <= 0:
        raise UserError(f"--eval-episodes: must be > 0, got {a.eval_episodes}")
    if a.max_path_m is not None and not a.max_path_m > 0:
        raise UserError(f"--max-path-m: must be > 0, got {a.max_path_m}")
    threads = a.sb3_threads
    if threads <= 0:
        raise UserError(f"--sb3-threads: must be > 0, got {threads}")
    sb3_module = require_sb3()
    import tempfile

    from sim.env import FarmNavEnv
    from ugv_stack.policy.splits import EVAL_FIELD_SEEDS
    from ugv_stack.policy.train import TrainSpec, algo_config, farm_env_kwargs

    log = not a.json
    with tempfile.TemporaryDirectory(prefix="bench_sb3_") as tmp:
        run_dir = Path(a.out) / "ours" if a.out else Path(tmp) / "ours"
        spec = TrainSpec(
            algo="td3",
            mode=a.mode,
            preset="fast",
            seed=a.seed,
            out=str(run_dir),
            minutes=a.minutes,
            checkpoint_every=10**9,
            max_path_m=a.max_path_m,
            command="ugv-stack bench sb3",
        )
        cfg = algo_config(spec)
        # checked before either learner trains (SB3 has n-step returns since 2.6)
        if cfg.n_step != 1 and "n_steps" not in inspect.signature(sb3_module.TD3).parameters:
            raise UserError("n_step: this Stable-Baselines3 has no n-step returns (2.6 or later)")
        reward_scale = cfg.reward_scale if a.sb3_reward_scale is None else a.sb3_reward_scale
        kw = farm_env_kwargs(spec)
        eval_kw = {k: v for k, v in kw.items() if k != "field"}
        eval_kw["field_seeds"] = EVAL_FIELD_SEEDS
        eval_env = FarmNavEnv(**eval_kw)
        seeds = eval_seeds(a.seed, a.eval_episodes)
        every_s = a.eval_every_min * 60
        try:
            ours = train_ours(spec, eval_env, seeds, every_s, log)
            import gc

            gc.collect()
            sb3 = train_sb3(
                spec, cfg, eval_env, seeds, every_s, log, reward_scale, a.sb3_vec, threads
            )
        finally:
            eval_env.close()
    return {
        "bench": "sb3",
        "mode": a.mode,
        "seed": a.seed,
        "minutes": a.minutes,
        "eval_every_min": a.eval_every_min,
        "eval_episodes": a.eval_episodes,
        "eval_seeds": [seeds[0], seeds[-1]],
        "env_kwargs": {k: (str(v) if isinstance(v, range) else v) for k, v in kw.items()},
        "ours": ours,
        "sb3": sb3,
        "ratio_sb3_over_ours": ratios(ours, sb3),
        "cpu_count": os.cpu_count(),
    }


def _fmt_s(v: float | None) -> str:
    return "-" if v is None else f"{v / 60:.2f} min"


def _run(a: argparse.Namespace) -> int:
    res = run_bench(a)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sb3_vs_ours.json").write_text(json.dumps(res, indent=2))
        plot(res, out / "sb3_vs_ours.png")
        res["files"] = [str(out / "sb3_vs_ours.json"), str(out / "sb3_vs_ours.png")]
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"{'':<24}{'ours':>12}{'sb3':>12}")
    for key, label in (("time_to_50_s", "time to 50 %"), ("time_to_80_s", "time to 80 %")):
        print(f"{label:<24}{_fmt_s(res['ours'][key]):>12}{_fmt_s(res['sb3'][key]):>12}")
    for key, label in (("final_success_rate", "final success"), ("best_success_rate", "best")):
        print(f"{label:<24}{res['ours'][key]:>12.1%}{res['sb3'][key]:>12.1%}")
    for x, r in res["ratio_sb3_over_ours"].items():
        if r["ratio"] is not None:
            print(f"ratio sb3/ours to {x} %: {r['ratio']:.2f}")
        elif r["lower_bound"] is not None:
            print(f"ratio sb3/ours to {x} %: > {r['lower_bound']:.2f} (sb3 did not reach it)")
    for f in res.get("files", []):
        print(f"wrote {f}")
    return 0

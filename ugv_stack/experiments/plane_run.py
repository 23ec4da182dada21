"""DDPG against TD3 in the paper's 2-D plane (``sim.plane``): one training run, and the paper's
table rows computed from its episodes.

:func:`train_plane` trains one learner (``ugv_stack.policy.td3`` / ``ddpg`` through the shared
:class:`~ugv_stack.policy.train.Trainer`, one environment as the paper's) and rolls out the
greedy actor; :func:`plane_metrics` turns the per-episode rows into the rows of the paper's
table ``tab:performance_comparison_scenarios``; :func:`aggregate` averages them over seeds (the
paper averages five trials) without dropping the runs where a figure is missing.

Definitions (the paper's words in quotes; ``W`` = 100, every trailing window is a full one, so
nothing is decided on fewer than 100 episodes):

* ``converged_episode`` ("completely converged"): the first episode e >= W at which the mean
  reward of episodes e-W+1..e is > -5 AND their mean steps are < 30 (``layouts()["continuous_2d"]
  ["convergence_criterion"]``; the paper's text says "less than -5", the authors' code tests
  ``> -5``). None if never.
* ``convergence_start_episode`` ("convergence starts"): the first episode e >= W at which at
  least half of episodes e-W+1..e reached the goal. The paper describes the start as the agent
  "could identify rewarding actions" but "struggled to maintain consistent performance"; a
  trailing success rate of 50 % is that moment, and, unlike the authors' code's marker (trailing
  mean steps <= 30, which needs almost every episode to succeed), it comes before complete
  convergence, as every start in the paper's table does. None if never.
* ``stability`` ("stability measure"): over the episodes after ``convergence_start_episode``
  (e > start, to the end of training), the fraction with steps < 30 (the criterion's threshold;
  a timeout takes 100 steps). None if convergence never started or no episode came after.
* ``training_time_s``: the learner's wall time for all the episodes; ``time_to_converge_s``:
  its wall time at ``converged_episode`` (the authors' code stops training there, so the paper's
  "training time" is closest to this one).
* ``path_length``: the length [units] of the greedy path (the trained actor without noise from
  the start) to the goal: the paper's planned path. None when the greedy actor did not reach
  the goal within the step limit (``reached_goal`` False); the length of that path, wherever
  it ended, is ``greedy_path_length``.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ugv_stack.stats import trailing_sum

WINDOW = 100  # trailing window [episodes]
REWARD_ABOVE = -5.0  # convergence: trailing mean reward above this ...
STEPS_BELOW = 30  # ... and trailing mean steps below this; also the stability threshold
START_SUCCESS = 0.5  # convergence starts: trailing success rate at least this

# Per-preset settings for the plane on top of the learner's preset (``--set`` overrides win).
# One environment, as the paper trains. ``paper``: learning starts after 100 transitions, as the
# authors' 2-D TD3 code (their DDPG starts after one batch, 64); the preset's 25 000 random
# warm-up steps come from the 3-D code base and would be 250 random episodes here. ``fast``
# keeps plain networks for both learners (TD3's ``fast`` preset has LayerNorm, DDPG's not), so
# the comparison is of the algorithms alone, as recorded in BENCHMARKS.md.
PLANE_OVERRIDES: dict[str, dict[str, Any]] = {
    "paper": {"n_envs": 1, "learning_starts": 100},
    "fast": {"n_envs": 1, "layer_norm": False},
}


@dataclass
class PlaneRun:
    """One training run: its per-episode rows, the greedy rollout and the wall time [s]."""

    algo: str
    scenario: str
    seed: int
    preset: str
    rows: list[dict] = field(default_factory=list)
    greedy: dict = field(default_factory=dict)
    training_time_s: float = 0.0
    env_steps: int = 0
    updates: int = 0
    out: str = ""
    interrupted: bool = False  # Ctrl-C ended the training before its episodes

    def to_dict(self) -> dict:
        return asdict(self)


def make_plane_env(**kwargs: Any):
    """Environment factory (imports the simulator where it runs)."""
    from sim.plane import FarmPlaneEnv

    return FarmPlaneEnv(**kwargs)


def plane_spec(
    algo: str,
    scenario: str,
    episodes: int,
    seed: int = 0,
    preset: str = "paper",
    out: str | Path = "runs/paper/plane",
    overrides: dict | None = None,
    env_kwargs: dict | None = None,
):
    """The :class:`~ugv_stack.policy.train.TrainSpec` of one plane run (validated: a bad
    algorithm, preset or override raises :class:`~ugv_stack.errors.UserError` here)."""
    from ugv_stack.errors import UserError
    from ugv_stack.policy.train import TrainSpec, algo_config

    if "n_envs" in (overrides or {}):
        raise UserError(
            "--set n_envs: the plane trains one environment per run (as the paper), not "
            f"{overrides['n_envs']!r}"
        )
    spec = TrainSpec(
        algo=algo,
        mode=f"plane-{scenario}",
        preset=preset,
        seed=seed,
        out=str(out),
        episodes=episodes,
        checkpoint_every=episodes + 1,  # one checkpoint, at the end
        n_workers=0,  # the plane steps in microseconds: a worker process would only add pipes
        overrides={**PLANE_OVERRIDES.get(preset, {}), **(overrides or {})},
        env_kwargs={"scenario": scenario, **(env_kwargs or {})},
        command="ugv-stack paper plane",
    )
    algo_config(spec)
    return spec


def greedy_rollout(agent, env) -> dict:
    """Run ``agent``'s actor without noise from ``env``'s start; returns the path [units]."""
    obs, info = env.reset(seed=0)
    path = [info["position"].tolist()]
    rng = np.random.default_rng(0)
    while True:
        act = agent.act(obs[None], 0.0, rng)[0]
        obs, _, term, trunc, info = env.step(act)
        path.append(info["position"].tolist())
        if term or trunc:
            break
    return {
        "path": path,
        "path_length": round(float(info["path_length"]), 4),
        "steps": int(info["steps"]),
        "reached_goal": info["outcome"] == "success",
        "outcome": info["outcome"],
    }


def train_plane(
    algo: str,
    scenario: str,
    episodes: int,
    seed: int = 0,
    preset: str = "paper",
    out: str | Path = "runs/paper/plane",
    progress: bool = False,
    overrides: dict | None = None,
    env_kwargs: dict | None = None,
    on_episode: Callable[[int], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> PlaneRun:
    """Train ``algo`` ("td3" | "ddpg") for ``episodes`` episodes in ``scenario`` and roll out
    the greedy actor. ``out`` receives the Trainer's ``metrics.csv``, ``config.json``, plots and
    ``checkpoints/last.pt``; ``on_episode(n)``, if given, is told each finished episode count;
    ``stop()``, if given, is asked after every step, and True ends the training there (with its
    checkpoint; the run is then ``interrupted``).
    Returns a :class:`PlaneRun` whose ``rows`` are the episodes (episode, reward, steps,
    outcome, wall_s, travelled)."""
    import torch

    from ugv_stack.policy.train import Trainer

    torch.set_num_threads(1)
    spec = plane_spec(algo, scenario, episodes, seed, preset, out, overrides, env_kwargs)
    fn = functools.partial(make_plane_env, **spec.env_kwargs)
    tr = Trainer(spec, env_fns=[fn], progress=progress)
    seen = [0]

    def on_step(trainer, wall_s: float) -> bool:
        if on_episode is not None and trainer.episode != seen[0]:
            seen[0] = trainer.episode
            on_episode(trainer.episode)
        return stop is not None and stop()

    t0 = time.monotonic()
    ck = tr.run(on_step=on_step)
    wall = time.monotonic() - t0
    last = Path(ck).with_name("last.pt")
    if Path(ck) != last and last.is_file():
        Path(ck).unlink()  # the same state as last.pt; one copy is enough
    rows = [
        {
            "episode": int(r["episode"]),
            "reward": float(r["reward"]),
            "steps": int(r["steps"]),
            "outcome": r["outcome"],
            "wall_s": float(r["wall_s"]),
            "travelled": float(r["travelled_m"]),
        }
        for r in tr.rows
    ]
    greedy = greedy_rollout(tr.agent, fn())
    return PlaneRun(
        algo=algo,
        scenario=scenario,
        seed=seed,
        preset=preset,
        rows=rows,
        greedy=greedy,
        training_time_s=round(float(rows[-1]["wall_s"]) if rows else wall, 2),
        env_steps=tr.env_steps,
        updates=int(tr.agent.n_updates),
        out=str(out),
        interrupted=tr.episode < episodes,
    )


def trailing_mean(x: Sequence[float], window: int = WINDOW) -> np.ndarray:
    """Mean of the last ``window`` values at each index (NaN until the window is full)."""
    out = trailing_sum(x, window) / window
    out[: window - 1] = np.nan
    return out


def _first(mask: np.ndarray, episodes: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(episodes[idx[0]]) if len(idx) else None


def plane_metrics(
    rows: Sequence[dict],
    greedy: dict | None = None,
    training_time_s: float | None = None,
    window: int = WINDOW,
    reward_above: float = REWARD_ABOVE,
    steps_below: float = STEPS_BELOW,
    start_success: float = START_SUCCESS,
) -> dict:
    """The paper's table rows for one run (definitions in the module docstring)."""
    ep = np.array([int(r["episode"]) for r in rows], dtype=int)
    rew = np.array([float(r["reward"]) for r in rows])
    steps = np.array([int(r["steps"]) for r in rows])
    succ = np.array([r["outcome"] == "success" for r in rows], dtype=float)
    mr, ms, sr = (
        trailing_mean(rew, window),
        trailing_mean(steps, window),
        trailing_mean(succ, window),
    )
    with np.errstate(invalid="ignore"):
        converged = _first((mr > reward_above) & (ms < steps_below), ep)
        start = _first(sr >= start_success, ep)
    stability = n_below = n_after = None
    if start is not None:
        after = ep > start
        n_after = int(after.sum())
        n_below = int((steps[after] < steps_below).sum())
        stability = n_below / n_after if n_after else None
    t_conv = None
    if converged is not None:
        t_conv = float(rows[int(np.flatnonzero(ep == converged)[0])].get("wall_s", math.nan))
    g = greedy or {}
    last = slice(max(0, len(rows) - window), len(rows))
    return {
        "episodes": len(rows),
        "convergence_start_episode": start,
        "converged_episode": converged,
        "stability": None if stability is None else round(stability, 4),
        "stability_counts": None if n_after is None else [n_below, n_after],
        "training_time_s": None if training_time_s is None else round(training_time_s, 2),
        "time_to_converge_s": t_conv,
        "path_length": g.get("path_length") if g.get("reached_goal") else None,
        "greedy_path_length": g.get("path_length"),
        "reached_goal": g.get("reached_goal"),
        "greedy_steps": g.get("steps"),
        "final_success_rate": round(float(succ[last].mean()), 4) if len(rows) else None,
        "final_mean_reward": round(float(rew[last].mean()), 3) if len(rows) else None,
        "final_mean_steps": round(float(steps[last].mean()), 2) if len(rows) else None,
    }


TABLE_KEYS = (
    "convergence_start_episode",
    "converged_episode",
    "path_length",
    "stability",
    "training_time_s",
    "time_to_converge_s",
    "reached_goal",
    "final_success_rate",
)


def aggregate(per_seed: Sequence[dict], keys: Sequence[str] = TABLE_KEYS) -> dict:
    """Per key: the values of every seed (None kept), their mean over the seeds that have one,
    ``n`` (seeds with a value) and ``none`` (seeds without: e.g. never converged)."""
    out = {}
    for k in keys:
        vals = [m.get(k) for m in per_seed]
        have = [float(v) for v in vals if v is not None]
        out[k] = {
            "values": vals,
            "mean": round(float(np.mean(have)), 4) if have else None,
            "n": len(have),
            "none": len(vals) - len(have),
        }
    return out


ALGO_COLOURS = {"td3": "tab:blue", "ddpg": "tab:orange"}


def plot_scenario(
    scenario: str,
    runs: dict[str, list[dict]],
    out_dir: str | Path,
    env_kwargs: dict | None = None,
) -> list[Path]:
    """The paper's three figures for one scenario, from ``runs`` (algo -> PlaneRun dicts, one
    per seed): ``rewards_<scenario>.png`` (trailing-100 mean reward vs episode; the mean over
    seeds, with the seeds' range shaded), ``steps_<scenario>.png`` (steps per episode, faint,
    and their trailing-100 mean) and ``paths_<scenario>.png`` (the layout with each algorithm's
    greedy paths, one per seed); ``env_kwargs`` as given to the runs. Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.plane import FarmPlaneEnv, plot_layout

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for kind, ylabel in (("rewards", "reward (trailing 100 mean)"), ("steps", "steps")):
        fig, ax = plt.subplots(figsize=(7, 4))
        for algo, seeds in runs.items():
            c = ALGO_COLOURS.get(algo)
            key = "reward" if kind == "rewards" else "steps"
            n = min(len(r["rows"]) for r in seeds)
            if n == 0:
                continue
            vals = np.array([[row[key] for row in r["rows"][:n]] for r in seeds], dtype=float)
            ep = np.arange(1, n + 1)
            if kind == "steps":
                ax.plot(ep, vals.mean(0), lw=0.4, alpha=0.35, color=c)
            trail = np.array([trailing_mean(v) for v in vals])
            ax.plot(
                ep,
                trail.mean(0),
                lw=2,
                color=c,
                label=f"{algo.upper()} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})",
            )
            if len(seeds) > 1:
                ax.fill_between(ep, trail.min(0), trail.max(0), color=c, alpha=0.2, lw=0)
        if kind == "rewards":
            ax.axhline(REWARD_ABOVE, color="grey", ls="--", lw=1, label="criterion -5")
        else:
            ax.axhline(STEPS_BELOW, color="grey", ls="--", lw=1, label="criterion 30")
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{kind.capitalize()} vs episode, {scenario}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out_dir / f"{kind}_{scenario}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    fig, ax = plt.subplots(figsize=(6, 6))
    env = FarmPlaneEnv(**{"scenario": scenario, **(env_kwargs or {})})
    plot_layout(ax, env, f"Greedy paths, {scenario}")
    for algo, seeds in runs.items():
        for k, r in enumerate(seeds):
            path = np.asarray(r["greedy"].get("path", []), dtype=float)
            if len(path):
                label = f"{algo.upper()}" if k == 0 else None
                ax.plot(*path.T, "-o", ms=2, lw=1.2, color=ALGO_COLOURS.get(algo), label=label)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    p = out_dir / f"paths_{scenario}.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    return written

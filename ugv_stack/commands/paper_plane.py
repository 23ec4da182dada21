"""``ugv-stack paper plane``: DDPG against TD3 in the paper's 2-D plane, three scenarios.

Trains every (algorithm, scenario, seed) job of the request (:func:`ugv_stack.experiments.
plane_run.train_plane`; one environment per job, as the paper's), ``--workers`` of them at once
in separate processes (the learner is the bottleneck; the plane steps in microseconds), and
reports the paper's table ``tab:performance_comparison_scenarios`` per scenario: convergence
starts, completely converged, greedy path length, stability measure and training time, the mean
over seeds with the seeds that lack a figure counted (definitions in :mod:`ugv_stack.experiments.
plane_run`). Writes into ``--out``: ``summary.json``, ``rewards_<scenario>.png``,
``steps_<scenario>.png``, ``paths_<scenario>.png`` and one folder per job
(``<scenario>/<algo>/seed<k>/``: the Trainer's ``metrics.csv``, ``config.json``, plots and
``checkpoints/last.pt``).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import threading
import time
from pathlib import Path

from ugv_stack.commands.argtypes import SEED_MAX, positive_int, seed
from ugv_stack.errors import UserError

SCENARIOS = ("simple", "moderate", "complex")
ALGOS = ("td3", "ddpg")
PAPER_SCENARIO = {"simple": 1, "moderate": 2, "complex": 3}
# The paper's table tab:performance_comparison_scenarios (means of five trials; None = "-").
PAPER_TABLE = {
    "simple": {
        "td3": {"start": 1200, "converged": 1327, "path": 20.02, "stab": 0.9505, "min": 18},
        "ddpg": {"start": 800, "converged": 1994, "path": 24.23, "stab": 0.8508, "min": 25},
    },
    "moderate": {
        "td3": {"start": 780, "converged": 3962, "path": 21.60, "stab": 0.9665, "min": 15},
        "ddpg": {"start": 340, "converged": 4659, "path": 24.91, "stab": 0.7503, "min": 20},
    },
    "complex": {
        "td3": {"start": 3660, "converged": None, "path": 22.41, "stab": 0.9624, "min": 30},
        "ddpg": {"start": 1880, "converged": 5500, "path": 25.05, "stab": 0.8011, "min": 22},
    },
}
DEFAULT_EPISODES = 1500
PROGRESS_EVERY = 10  # episodes between a worker's progress reports


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plane",
        help="DDPG vs TD3 in the paper's 2-D continuous plane (three scenarios)",
        description="DDPG against TD3 in the paper's 2-D continuous plane, three scenarios: "
        "the paper's table, figures and summary.json.",
    )
    p.add_argument(
        "--scenario",
        choices=[*SCENARIOS, "all"],
        default="all",
        help="simple, moderate, complex (the paper's Scenarios 1-3) or all (default)",
    )
    p.add_argument("--algos", default="td3,ddpg", help="comma-separated: td3,ddpg (default)")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=DEFAULT_EPISODES,
        help=f"training episodes per run (default {DEFAULT_EPISODES})",
    )
    p.add_argument("--seed", type=seed, default=0, help="first seed, 0..2**32-1 (default 0)")
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=1,
        help="runs per algorithm and scenario, seeds SEED..SEED+K-1 (the paper averages 5)",
    )
    p.add_argument(
        "--preset",
        choices=["paper", "fast"],
        default="paper",
        help="hyperparameters (default paper)",
    )
    p.add_argument(
        "--workers", type=positive_int, default=2, help="jobs trained at once (default 2)"
    )
    p.add_argument(
        "--collision",
        choices=["block", "pass"],
        default="block",
        help="a move into an obstacle is refused (block, default) or goes through with the -2 "
        "penalty only (pass, as the authors' code)",
    )
    p.add_argument(
        "--normalise-obs",
        action="store_true",
        help="observe position / 10 - 1 in [-1, 1] instead of the paper's raw (x, y) in [0, 20]",
    )
    p.add_argument("--out", default="runs/paper/plane", help="output folder")
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a hyperparameter of both algorithms (JSON value), e.g. hidden=[64,64]",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


# -- jobs -------------------------------------------------------------------------------------
_QUEUE = None  # a worker process's progress queue (set by _init_worker)


def _init_worker(queue) -> None:
    global _QUEUE
    _QUEUE = queue


def _job(job: dict) -> dict | None:
    """One (algo, scenario, seed) run in a worker process; reports progress on the queue.
    Returns None without training when the main process has already asked the jobs to stop,
    and ends the training early (with its checkpoint) when it asks during the run."""
    from ugv_stack.experiments.jobs import stop_requested
    from ugv_stack.experiments.plane_run import train_plane

    if stop_requested():
        return None
    idx = job.pop("idx")

    def tell(n: int) -> None:
        if _QUEUE is not None and (n % PROGRESS_EVERY == 0 or n == job["episodes"]):
            _QUEUE.put((idx, n))

    return train_plane(**job, on_episode=tell, stop=stop_requested).to_dict()


def _parse_algos(text: str) -> list[str]:
    algos = []
    for a in (x.strip().lower() for x in text.split(",")):
        if a not in ALGOS:
            raise UserError(f"--algos: unknown algorithm {a!r}; expected td3, ddpg or td3,ddpg")
        if a not in algos:
            algos.append(a)
    return algos


def _run_jobs(jobs: list[dict], workers: int, bar) -> list[dict]:
    """Run ``jobs`` inline (one worker or one job) or in ``workers`` spawned processes."""
    done = [0] * len(jobs)

    def advance(i: int, n: int) -> None:
        if bar is not None and n > done[i]:
            bar.update(n - done[i])
        done[i] = max(done[i], n)

    if workers == 1 or len(jobs) == 1:
        from ugv_stack.experiments.plane_run import train_plane

        results = []
        for i, job in enumerate(jobs):
            kw = {k: v for k, v in job.items() if k != "idx"}
            run = train_plane(**kw, on_episode=lambda n, i=i: advance(i, n))
            if run.interrupted:  # the Trainer kept its checkpoint; stop the remaining jobs
                raise KeyboardInterrupt
            results.append(run.to_dict())
        return results

    import multiprocessing as mp

    from ugv_stack.experiments.jobs import run_jobs

    queue = mp.get_context("spawn").Queue()

    def drain() -> None:
        while True:
            msg = queue.get()
            if msg is None:
                return
            advance(*msg)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:  # Ctrl-C or a failed job: the running jobs stop early, no further job starts
        results = run_jobs(_job, jobs, workers, initializer=_init_worker, initargs=(queue,))
    finally:
        queue.put(None)
        reader.join(timeout=5)
    if any(r is None or r["interrupted"] for r in results):
        raise KeyboardInterrupt
    return results


# -- report -----------------------------------------------------------------------------------
def _fmt(agg: dict, key: str, scale: float = 1.0, digits: int = 0, pct: bool = False) -> str:
    a = agg[key]
    if a["mean"] is None:
        return "-" if a["none"] <= 1 else f"- ({a['none']} none)"
    v = a["mean"] * scale
    s = f"{v:.{digits}%}" if pct else f"{v:.{digits}f}"
    if a["none"]:
        s += f" ({a['none']}/{a['n'] + a['none']} none)"
    return s


def _paper(scenario: str, algo: str, key: str) -> str:
    v = PAPER_TABLE[scenario][algo][key]
    if v is None:
        return "-"
    return f"{v:.2%}" if key == "stab" else (f"{v:.2f}" if key == "path" else str(v))


def _table(summary: dict) -> str:
    lines = []
    algos = summary["algos"]
    for scen, res in summary["scenarios"].items():
        lines.append(
            f"Scenario {PAPER_SCENARIO[scen]} ({scen}): start {tuple(res['start'])} -> goal "
            f"{tuple(res['goal'])}, {summary['episodes']} episodes, preset {summary['preset']}, "
            f"collision {summary['env_kwargs']['collision']}, "
            f"seeds {summary['seeds'][0]}..{summary['seeds'][-1]}"
        )
        head = f"{'metric':28s}" + "".join(f"{a.upper():>18s}" for a in algos)
        head += "".join(f"{'paper ' + a.upper():>13s}" for a in algos)
        lines.append(head)
        rows = [
            ("convergence starts", "convergence_start_episode", {}, "start"),
            ("completely converged", "converged_episode", {}, "converged"),
            ("path length to goal (greedy)", "path_length", {"digits": 2}, "path"),
            ("stability measure", "stability", {"digits": 2, "pct": True}, "stab"),
            ("training time (min)", "training_time_s", {"scale": 1 / 60, "digits": 1}, "min"),
            ("time to converge (min)", "time_to_converge_s", {"scale": 1 / 60, "digits": 1}, None),
            ("greedy reaches goal", "reached_goal", {"digits": 0, "pct": True}, None),
            ("final success (last 100)", "final_success_rate", {"digits": 0, "pct": True}, None),
        ]
        for label, key, fmt, pkey in rows:
            line = f"{label:28s}" + "".join(
                f"{_fmt(res['algos'][a]['mean'], key, **fmt):>18s}" for a in algos
            )
            if pkey:
                line += "".join(f"{_paper(scen, a, pkey):>13s}" for a in algos)
            lines.append(line)
        lines.append("")
    lines.append(
        f"wall time {summary['wall_s']:.0f} s for {summary['runs']} runs on {summary['workers']} "
        f"worker(s); figures and summary.json in {summary['out']}"
    )
    return "\n".join(lines)


def _speed(run: dict) -> dict:
    t = max(run["training_time_s"], 1e-9)
    return {
        "episodes_per_s": round(len(run["rows"]) / t, 3),
        "env_steps_per_s": round(run["env_steps"] / t, 1),
        "updates_per_s": round(run["updates"] / t, 1),
        "env_steps": run["env_steps"],
        "updates": run["updates"],
    }


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.experiments.plane_run import (
        aggregate,
        plane_metrics,
        plane_spec,
        plot_scenario,
    )
    from ugv_stack.policy.train import parse_overrides

    algos = _parse_algos(a.algos)
    if a.seed + a.seeds - 1 > SEED_MAX:
        raise UserError(
            f"--seeds: the last seed, {a.seed} + {a.seeds} - 1, is above {SEED_MAX} (2**32 - 1)"
        )
    scenarios = list(SCENARIOS) if a.scenario == "all" else [a.scenario]
    overrides = parse_overrides(a.set)
    out = Path(a.out)
    for algo in algos:  # a bad --set is one line here, not a worker's traceback
        plane_spec(algo, scenarios[0], a.episodes, a.seed, a.preset, out, overrides)
    seeds = list(range(a.seed, a.seed + a.seeds))
    env_kwargs = {"collision": a.collision, "normalise": a.normalise_obs}
    jobs = [
        {
            "idx": i,
            "algo": algo,
            "scenario": scen,
            "episodes": a.episodes,
            "seed": seed,
            "preset": a.preset,
            "out": str(out / scen / algo / f"seed{seed}"),
            "overrides": overrides,
            "env_kwargs": env_kwargs,
        }
        for i, (scen, algo, seed) in enumerate(
            (s, al, sd) for s in scenarios for al in algos for sd in seeds
        )
    ]
    out.mkdir(parents=True, exist_ok=True)
    bar = None
    if not (a.json or a.no_progress):
        from tqdm import tqdm

        total = a.episodes * len(jobs)
        bar = tqdm(total=total, unit="ep", file=sys.stderr, dynamic_ncols=True, desc="episodes")
    t0 = time.monotonic()
    try:
        results = _run_jobs(jobs, a.workers, bar)
    finally:
        if bar is not None:
            bar.close()
    wall = time.monotonic() - t0

    from sim.plane import FarmPlaneEnv

    summary: dict = {
        "experiment": "paper plane",
        "preset": a.preset,
        "algos": algos,
        "episodes": a.episodes,
        "seeds": seeds,
        "overrides": overrides,
        "env_kwargs": env_kwargs,
        "workers": a.workers,
        "runs": len(jobs),
        "wall_s": round(wall, 1),
        "out": str(out),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "scenarios": {},
        "paper": PAPER_TABLE,
        "figures": [],
    }
    for scen in scenarios:
        env = FarmPlaneEnv(scen, **env_kwargs)
        block: dict = {"start": env.start.tolist(), "goal": env.goal.tolist(), "algos": {}}
        by_algo: dict[str, list[dict]] = {}
        for algo in algos:
            runs = [r for r in results if r["scenario"] == scen and r["algo"] == algo]
            by_algo[algo] = runs
            per_seed = []
            for r in runs:
                m = plane_metrics(r["rows"], r["greedy"], r["training_time_s"])
                m.update(seed=r["seed"], out=r["out"], speed=_speed(r), greedy=r["greedy"])
                per_seed.append(m)
            block["algos"][algo] = {"mean": aggregate(per_seed), "per_seed": per_seed}
        summary["scenarios"][scen] = block
        figures = plot_scenario(scen, by_algo, out, env_kwargs)
        summary["figures"] += [str(p) for p in figures]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if a.json:
        print(json.dumps(summary))
    else:
        print(_table(summary))
    return 0

"""``ugv-stack paper grid``: DQN, Double DQN and Dueling DQN against A* and Dijkstra on the
paper's crop-field grids (section "Experimentation - Discrete Action Spaces").

Each learner trains with the paper's hyperparameter table (``DQNConfig.preset("paper")``) for
``--episodes`` episodes in ``ugv/FarmGrid-v0`` (FrozenLake-v1 semantics, 200-move time limit
unless ``--max-steps``), then its greedy policy is played ``--eval-episodes`` times and scored
exactly by dynamic programming. The planners plan once on the map (their planning time is the
median of ``PLAN_REPEATS`` runs) and their plan is played open loop. With ``--slippery`` the
table adds the closed-loop A* baseline (replan from the current cell at every step) and the
exact optimum (finite-horizon DP over the transition model), the ceiling for every method.

Writes into ``--out``: ``summary.json`` (what ``--json`` prints), ``metrics_<algo>.csv``
(per-episode rows for the learners, the path for the planners), ``trailing_reward.png``
(trailing-100 reward vs episode, the paper's figure), ``moves.png`` (moves per episode, raw and
smoothed by 0.99 as the paper's) and ``paths.png`` (the map with each method's greedy path).

``--workers 2`` trains the learners in parallel processes (spawn); each then shares the CPU
with the others, so its training time is not comparable with a ``--workers 1`` run. The
default, 1, trains them one after another.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import time
from pathlib import Path

from ugv_stack.commands.argtypes import int_between, positive_int, seed

LEARNERS = ("dqn", "double", "dueling")
PLANNERS = ("astar", "dijkstra")
ALGOS = LEARNERS + PLANNERS
MAPS = ("8x8", "10x10")
LABELS = {
    "dqn": "DQN",
    "double": "D2QN",
    "dueling": "D3QN",
    "astar": "A*",
    "dijkstra": "Dijkstra",
    "replan": "A*-replan",
    "optimum": "DP optimum",
}
MAX_STEPS_CAP = 50_000  # --max-steps at most this: the authors' own episode cap [moves]
PLAN_REPEATS = 101  # planner runs timed; the median is reported
SMOOTHING = 0.99  # moves.png smoothing factor (the paper's)


def _algos(text: str) -> list[str]:
    """``--algos``: comma-separated names from ALGOS, in the order given, duplicates dropped."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected at least one algorithm")
    for n in names:
        if n not in ALGOS:
            raise argparse.ArgumentTypeError(
                f"unknown algorithm {n!r}; expected some of {','.join(ALGOS)}"
            )
    return list(dict.fromkeys(names))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "grid",
        help="DQN, Double DQN, Dueling DQN vs A* and Dijkstra on the paper's crop grids",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--map", choices=MAPS, default="8x8", help="the paper's map (default 8x8)")
    p.add_argument(
        "--algos",
        type=_algos,
        default=list(ALGOS),
        help=f"comma-separated, from {','.join(ALGOS)} (default all)",
    )
    p.add_argument(
        "--episodes", type=positive_int, default=10_000, help="training episodes (default 10000)"
    )
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0..2**32-1 (default 0)")
    p.add_argument(
        "--slippery", action="store_true", help="FrozenLake's is_slippery (1/3 intended move)"
    )
    p.add_argument(
        "--eval-episodes",
        type=positive_int,
        default=100,
        help="greedy evaluation episodes per method (default 100)",
    )
    p.add_argument(
        "--max-steps",
        type=int_between(1, MAX_STEPS_CAP),
        default=200,
        help="moves before an episode is truncated (default 200, FrozenLake's 8x8 limit; at "
        f"most {MAX_STEPS_CAP}, the authors' cap)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="processes training the learners in parallel (default 1: one after another)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default runs/paper/grid_<map>, with _slippery when slippery)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.set_defaults(func=_run)


# -- the work ---------------------------------------------------------------------------------
def _train_one(job: dict) -> dict:
    """Train and evaluate one learner (top-level so a spawned worker can run it). In a worker
    it stops (KeyboardInterrupt) before its next episode once the main process asks."""
    from ugv_stack.experiments.grid_run import eval_greedy, grid_metrics, train_grid
    from ugv_stack.experiments.jobs import stop_requested

    res = train_grid(
        job["variant"],
        map_name=None,
        desc=job["desc"],
        episodes=job["episodes"],
        seed=job["seed"],
        slippery=job["slippery"],
        progress=job["progress"],
        max_steps=job["max_steps"],
        progress_position=job["position"],
        stop=stop_requested,
    )
    ev = eval_greedy(res, episodes=job["eval_episodes"])
    return {
        "kind": "learner",
        "label": LABELS[job["variant"]],
        "metrics": grid_metrics(res.rows),
        "total_steps": res.total_steps,
        "steps_per_s": round(res.steps_per_s, 1),
        "eval": ev,
        "rows": res.rows,
    }


def _plan_one(name: str, desc: list[str], slippery: bool, max_steps: int, eval_eps: int, seed):
    from ugv_stack.experiments import grid_planners as gp
    from ugv_stack.experiments.grid_run import rollout

    fn = gp.astar if name == "astar" else gp.dijkstra
    times = []
    for _ in range(PLAN_REPEATS):
        t0 = time.perf_counter()
        plan = fn(desc)
        times.append(time.perf_counter() - t0)
    actions = gp.plan_actions(desc, plan.path)
    table = gp.open_loop_policy(desc, actions)
    ev = rollout(desc, table, slippery, max_steps, eval_eps, seed + 12_345)
    # the episode ends after max_steps moves: only that much of the plan can be played
    ev["exact_success"] = gp.success_probability(desc, table[:max_steps], slippery)
    return {
        "kind": "planner",
        "label": LABELS[name],
        "path_moves": plan.moves,
        "expanded": plan.expanded,
        "plan_time_us": round(1e6 * statistics.median(times), 1),
        "path": [list(c) for c in plan.path],
        "actions": actions,
        "eval": ev,
    }


def _references(desc: list[str], slippery: bool, max_steps: int, eval_eps: int, seed) -> dict:
    """The closed-loop A* baseline and the exact DP optimum (both exact; replan also played)."""
    from ugv_stack.experiments import grid_planners as gp
    from ugv_stack.experiments.grid_run import rollout

    rp = gp.replan_policy(desc)
    ev = rollout(desc, rp, slippery, max_steps, eval_eps, seed + 12_345)
    ev["exact_success"] = gp.success_probability(desc, rp, slippery, max_steps)
    ev["policy"] = rp.tolist()
    opt = gp.optimal_success(desc, slippery, max_steps)
    ev_opt = rollout(desc, opt.policy, slippery, max_steps, eval_eps, seed + 12_345)
    ev_opt["exact_success"] = opt.success
    return {
        "replan": {"kind": "reference", "label": LABELS["replan"], "eval": ev},
        "optimum": {
            "kind": "reference",
            "label": LABELS["optimum"],
            "eval": ev_opt,
            "_policy": opt.policy,
        },
    }


def _run(a: argparse.Namespace) -> int:
    from sim.grid import paper_map

    desc = paper_map(a.map)
    out = Path(a.out or f"runs/paper/grid_{a.map}{'_slippery' if a.slippery else ''}")
    out.mkdir(parents=True, exist_ok=True)
    progress = not (a.json or a.no_progress)
    t_start = time.perf_counter()

    results: dict[str, dict] = {}
    learners = [x for x in a.algos if x in LEARNERS]
    jobs = [
        {
            "variant": v,
            "desc": desc,
            "episodes": a.episodes,
            "seed": a.seed,
            "slippery": a.slippery,
            "max_steps": a.max_steps,
            "eval_episodes": a.eval_episodes,
            "progress": progress,
            "position": i if a.workers > 1 else 0,
        }
        for i, v in enumerate(learners)
    ]
    if a.workers > 1 and len(jobs) > 1:
        from ugv_stack.experiments.jobs import run_jobs

        # Ctrl-C: the running learners stop before their next episode, no further one starts
        for v, r in zip(learners, run_jobs(_train_one, jobs, a.workers), strict=True):
            results[v] = r
    else:
        for v, job in zip(learners, jobs, strict=True):
            results[v] = _train_one(job)
    for name in (x for x in a.algos if x in PLANNERS):
        results[name] = _plan_one(name, desc, a.slippery, a.max_steps, a.eval_episodes, a.seed)
    refs = _references(desc, a.slippery, a.max_steps, a.eval_episodes, a.seed)

    files = _write_outputs(out, desc, a, results, refs)
    summary = _summary(a, desc, results, refs, out, files, time.perf_counter() - t_start)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    if a.json:
        print(json.dumps(summary))
    else:
        print(_table(summary, a.slippery))
        print(f"wrote {', '.join(files + ['summary.json'])} in {out}")
    return 0


# -- outputs ----------------------------------------------------------------------------------
def _summary(a, desc, results, refs, out: Path, files: list[str], wall_s: float) -> dict:
    from ugv_stack.experiments.dqn import DQNConfig

    cfg = DQNConfig.preset("paper").to_dict()
    cfg.pop("variant")
    cfg["episodes"] = a.episodes
    res = {}
    for name, r in results.items():
        r = {k: v for k, v in r.items() if k != "rows"}
        res[name] = r
    ref = {k: {kk: vv for kk, vv in v.items() if not kk.startswith("_")} for k, v in refs.items()}
    return {
        "map": a.map,
        "map_rows": len(desc),
        "map_cols": len(desc[0]),
        "desc": desc,
        "slippery": a.slippery,
        "max_steps": a.max_steps,
        "episodes": a.episodes,
        "seed": a.seed,
        "eval_episodes": a.eval_episodes,
        "workers": a.workers,
        "config": cfg,
        "results": res,
        "reference": ref,
        "wall_s": round(wall_s, 2),
        "out": str(out),
        "files": files + ["summary.json"],
    }


def _write_outputs(out: Path, desc, a, results: dict, refs: dict) -> list[str]:
    files = []
    for name, r in results.items():
        path = out / f"metrics_{name}.csv"
        with path.open("w", newline="") as f:
            if r["kind"] == "learner":
                w = csv.DictWriter(
                    f, fieldnames=["episode", "reward", "steps", "outcome", "epsilon", "wall_s"]
                )
                w.writeheader()
                w.writerows(r["rows"])
            else:
                w = csv.writer(f)
                w.writerow(["step", "row", "col", "action"])
                acts = r["actions"] + [""]
                for i, (cell, act) in enumerate(zip(r["path"], acts, strict=True)):
                    w.writerow([i, cell[0], cell[1], act])
        files.append(path.name)
    files += _plots(out, desc, a, results, refs)
    return files


def _fmt_time(s) -> str:
    if s is None:
        return "-"
    m, sec = divmod(float(s), 60)
    return f"{int(m)}:{sec:04.1f}"


def _cell(v, fmt="{}") -> str:
    return "-" if v is None else fmt.format(v)


def _table(summary: dict, slippery: bool) -> str:
    res = dict(summary["results"])
    if slippery:
        res.update(summary["reference"])
    names = list(res)
    n_eval = summary["eval_episodes"]

    def learner(key, fmt="{}"):
        return [
            _cell(res[n]["metrics"][key], fmt) if res[n]["kind"] == "learner" else "-"
            for n in names
        ]

    def planner(key, fmt="{}"):
        return [_cell(res[n].get(key), fmt) if res[n]["kind"] == "planner" else "-" for n in names]

    def ev(key, fmt="{}"):
        return [_cell(res[n]["eval"].get(key), fmt) for n in names]

    rows = [
        ("Convergence starts [episode]", learner("convergence_start_episode")),
        ("Converged: 100 in a row [episode]", learner("converged_episode")),
        (
            f"Trailing reward, last 100 of {summary['episodes']}",
            learner("trailing_reward_final", "{:.0f}"),
        ),
        ("Maximum exploration [moves]", learner("max_moves")),
        (
            "Training time [m:s]",
            [
                _fmt_time(res[n]["metrics"]["training_time_s"])
                if res[n]["kind"] == "learner"
                else "-"
                for n in names
            ],
        ),
        (
            "Training steps/s",
            [_cell(res[n].get("steps_per_s"), "{:.0f}") for n in names],
        ),
        (f"Greedy success ({n_eval} episodes)", ev("success_rate", "{:.2f}")),
        ("Greedy success, exact (DP)", ev("exact_success", "{:.3f}")),
        ("Greedy success, last 10 checkpoints", ev("checkpoint_success", "{:.3f}")),
        ("Greedy moves (successful)", ev("mean_moves_success", "{:.1f}")),
        ("Path moves", planner("path_moves")),
        ("Expanded nodes", planner("expanded")),
        ("Planning time [us]", planner("plan_time_us", "{:.1f}")),
    ]
    head = ["Performance metric"] + [res[n]["label"] for n in names]
    w0 = max(len(r[0]) for r in rows)
    w = [max(len(head[i + 1]), *(len(r[1][i]) for r in rows)) for i in range(len(names))]
    title = (
        f"paper grid {summary['map']} ({summary['map_rows']}x{summary['map_cols']} cells), "
        f"{'slippery' if slippery else 'deterministic'}, seed {summary['seed']}, "
        f"max {summary['max_steps']} moves"
    )
    lines = [
        title,
        "  ".join([head[0].ljust(w0)] + [h.rjust(x) for h, x in zip(head[1:], w, strict=True)]),
    ]
    for label, vals in rows:
        lines.append(
            "  ".join([label.ljust(w0)] + [v.rjust(x) for v, x in zip(vals, w, strict=True)])
        )
    return "\n".join(lines)


def _smooth(x, weight: float = SMOOTHING):
    """Exponential moving average with TensorBoard's debiasing (its 'smoothing' slider)."""
    import numpy as np

    out = np.empty(len(x))
    last, norm = 0.0, 0.0
    for i, v in enumerate(x):
        last = weight * last + (1 - weight) * float(v)
        norm = weight * norm + (1 - weight)
        out[i] = last / norm
    return out


def _plots(out: Path, desc, a, results: dict, refs: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ugv_stack.experiments import grid_planners as gp
    from ugv_stack.experiments.grid_run import trace, trailing_successes

    files = []
    learners = [n for n, r in results.items() if r["kind"] == "learner"]
    kind = "slippery" if a.slippery else "deterministic"
    opt = refs["optimum"]["eval"]["exact_success"]
    astar_moves = gp.astar(desc).moves
    if learners:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for n in learners:
            rows = results[n]["rows"]
            ax.plot([r["episode"] for r in rows], trailing_successes(rows), lw=1.5, label=LABELS[n])
        ax.axhline(100 * opt, color="k", ls="--", lw=1, label=f"DP optimum x 100 ({100 * opt:.1f})")
        ax.set_xlabel("episode")
        ax.set_ylabel("trailing 100 reward (successes)")
        ax.set_ylim(-2, 102)
        ax.set_title(f"DQN vs D2QN vs D3QN: trailing rewards, {a.map} {kind}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "trailing_reward.png", dpi=110)
        plt.close(fig)
        files.append("trailing_reward.png")

        fig, ax = plt.subplots(figsize=(8, 4.5))
        for i, n in enumerate(learners):
            rows = results[n]["rows"]
            ep = [r["episode"] for r in rows]
            moves = [r["steps"] for r in rows]
            c = f"C{i}"
            ax.plot(ep, moves, lw=0.4, alpha=0.3, color=c)
            ax.plot(
                ep, _smooth(moves), lw=1.8, color=c, label=f"{LABELS[n]} (smoothed {SMOOTHING})"
            )
        ax.axhline(astar_moves, color="k", ls="--", lw=1, label=f"A* optimum ({astar_moves})")
        ax.set_xlabel("episode")
        ax.set_ylabel("moves per episode")
        ax.set_title(f"Moves per episode (raw and smoothed), {a.map} {kind}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "moves.png", dpi=110)
        plt.close(fig)
        files.append("moves.png")

    # (title, cells, outcome, arrow policy (n,) or None): deterministic maps draw each policy's path;
    # slippery ones draw one played episode with slips (the first success of a few seeded tries)
    panels = []
    seed = a.seed + 999

    def played(pol) -> tuple[list, str]:
        if a.slippery:
            return trace(desc, pol, True, a.max_steps, seed)
        cells = gp.nominal_path(desc, pol, a.max_steps)
        end = desc[cells[-1][0]][cells[-1][1]]
        return cells, {"G": "success", "H": "crop_contact"}.get(end, "loops")

    for n, r in results.items():
        if r["kind"] == "learner":
            pol = np.asarray(r["eval"]["policy"])
            panels.append((LABELS[n], *played(pol), pol))
        else:
            plan = [tuple(c) for c in r["path"]], "success"
            if a.slippery:
                plan = played(gp.open_loop_policy(desc, r["actions"]))
            elif len(r["actions"]) > a.max_steps:  # the episode ends before the plan does
                plan = plan[0][: a.max_steps + 1], "timeout"
            panels.append((LABELS[n], *plan, None))
    if a.slippery:
        rp = np.asarray(refs["replan"]["eval"]["policy"])
        panels.append((LABELS["replan"], *played(rp), rp))
        op = refs["optimum"]["_policy"]
        panels.append((LABELS["optimum"], *played(op), op[0]))
    if panels:
        _paths_png(out / "paths.png", desc, panels, a, plt)
        files.append("paths.png")
    return files


def _paths_png(path: Path, desc, panels, a, plt) -> None:
    import numpy as np
    from matplotlib.colors import ListedColormap

    nrow, ncol = len(desc), len(desc[0])
    codes = np.array([["FHSG".index(ch) for ch in row] for row in desc])
    cmap = ListedColormap(["#e9dcc0", "#3a7d2c", "#4f7fd1", "#e0b000"])
    k = len(panels)
    cols = min(k, 3)
    rows = (k + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows * nrow / ncol + 0.4))
    axes = np.atleast_1d(axes).ravel()
    du = np.array([-1, 0, 1, 0])  # LEFT, DOWN, RIGHT, UP in (x = col, y = row down)
    dv = np.array([0, 1, 0, -1])
    for ax, (title, cells, outcome, pol) in zip(axes, panels, strict=False):
        ax.imshow(codes, cmap=cmap, vmin=-0.5, vmax=3.5, origin="upper")
        for (r, c), ch in np.ndenumerate(np.array([list(row) for row in desc])):
            if ch in "SG":
                ax.text(c, r, ch, ha="center", va="center", fontsize=9, weight="bold")
        if pol is not None:
            pol = np.asarray(pol).reshape(nrow, ncol)
            rr, cc = np.nonzero(np.isin(codes, (0, 2)))
            ax.quiver(
                cc,
                rr,
                0.35 * du[pol[rr, cc]],
                0.35 * dv[pol[rr, cc]],
                angles="xy",
                scale_units="xy",
                scale=1,
                color="0.35",
                width=0.006,
            )
        if cells:
            ys, xs = zip(*cells, strict=True)
            ax.plot(xs, ys, "-o", color="tab:red", lw=2 if len(cells) < 40 else 1, ms=3, alpha=0.8)
        end = "" if outcome == "success" else f", {outcome}"
        ax.set_title(f"{title} ({len(cells) - 1} moves{end})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes[k:]:
        ax.axis("off")
    fig.suptitle(
        f"Greedy paths, {a.map}"
        + (" slippery: one played episode each (first success of 20 tries)" if a.slippery else ""),
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

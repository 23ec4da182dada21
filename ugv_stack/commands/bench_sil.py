"""``ugv-stack bench sil``: the onboard stack through the SIL path, supervisor on and off.

Episode ``i`` of a run with seed ``S`` draws, from ``EVAL_EPISODE_SEED_OFFSET + S * 100_000 + i``,
a generated field from ``EVAL_FIELD_SEEDS`` (never used in training), a task
(``sim.goals.sample_task``: start pose and spray point) and a world seed (people's walks). The
runtime drives the simulated robot through messages to that one goal
(``sim.sil.run_mission(..., stop_on_contact=True)``) once per condition, on the same episodes.
Success means the runtime reported ``sprayed`` AND the true final error is <= 0.20 m. Episodes
are split over spawned worker processes; each builds its own policy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

from ugv_stack.commands.argtypes import add_scan_range_arg, nonneg_int
from ugv_stack.commands.onboard import check_scan_range, runtime_config
from ugv_stack.errors import UserError
from ugv_stack.stats import wilson_interval

SUCCESS_RADIUS_M = 0.20  # true final distance to the spray point for a success [m]
ON_LINE_M = 0.455  # a start this close to a walking line has the robot in people's way: person
# radius 0.25 + footprint 0.105 + 0.1 [m] ...
EARLY_S = 10.0  # ... and a person contact within this of such a start is an "early walk-in" [s]
CATEGORIES = (
    "success",
    "sprayed_off_target",
    "person_contact",
    "crop_contact",
    "collision",
    "time_limit",
    "other_failure",
)
CONDITIONS = {"on": ("on",), "off": ("off",), "both": ("on", "off")}
LIDARS = ("lds01", "lds02")  # the simulated robot's LiDAR (see lidar_config)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sil", help="SIL missions with the safety supervisor on and off")
    p.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    p.add_argument("--policy", choices=["onnx", "heuristic"], default="onnx")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--mode", choices=["static", "dynamic"], default="dynamic")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--supervisor", choices=sorted(CONDITIONS), default="both")
    p.add_argument(
        "--no-evade",
        action="store_true",
        help="no evasion: the supervisor's person rule only stops (runtime and supervisor)",
    )
    p.add_argument(
        "--no-localise",
        action="store_true",
        help="no scan-to-map localisation: the runtime's pose is odometry and IMU only",
    )
    p.add_argument(
        "--oracle",
        action="store_true",
        help="also check each episode with an omniscient space-time search (sim.oracle): "
        "could any robot at 0.22 m/s, keeping 0.5 m from people while moving, have succeeded?",
    )
    p.add_argument(
        "--oracle-clearance",
        type=float,
        default=None,
        metavar="M",
        help="with --oracle: the footprint-to-person distance [m] the oracle keeps while "
        "moving (default 0.5; 0.8 = the supervisor's 0.5 plus its 0.3 m uncertainty cap)",
    )
    p.add_argument(
        "--only",
        default=None,
        metavar="I,J,...",
        help="run just these episodes of the seed (e.g. the failures of a full run); with "
        "--out, each one's report.json and trajectory.png go to OUT/episode_<i>_<condition>/",
    )
    p.add_argument(
        "--lidar",
        choices=LIDARS,
        default="lds01",
        help="the simulated robot's LiDAR: lds01 (360 beams, 0.12-3.5 m; default) or lds02 "
        "(380-460 beams per scan, 0.16-8 m)",
    )
    add_scan_range_arg(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--out", default=None, help="write OUT/sil.json and OUT/sil.png")
    p.set_defaults(func=_run)


# -- episodes ----------------------------------------------------------------------------------
def episode_seed(seed: int, index: int) -> int:
    from ugv_stack.policy.splits import EVAL_EPISODE_SEED_OFFSET

    return EVAL_EPISODE_SEED_OFFSET + seed * 100_000 + index


def episode_setup(seed: int, index: int):
    """Deterministic (field, task, field_seed, world_seed) for episode ``index`` of run ``seed``."""
    import numpy as np

    from sim.goals import sample_task
    from ugv_stack.fieldgen import generate_field
    from ugv_stack.planning import build_grid
    from ugv_stack.policy.splits import EVAL_FIELD_SEEDS

    rng = np.random.default_rng(episode_seed(seed, index))
    field_seed = EVAL_FIELD_SEEDS[int(rng.integers(len(EVAL_FIELD_SEEDS)))]
    fm = generate_field(field_seed)
    task = sample_task(fm, build_grid(fm), rng)
    world_seed = int(rng.integers(2**31 - 1))
    return fm, task, field_seed, world_seed


def make_policy(kind: str, model: str | None):
    if kind == "heuristic":
        from ugv_stack.policy.heuristic import HeadingPolicy

        return HeadingPolicy()
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    return OnnxPolicy(model or DEFAULT_MODEL)


def category(outcome: str, final_error_m: float) -> str:
    """One of CATEGORIES for a goal's outcome."""
    if outcome == "sprayed":
        return "success" if final_error_m <= SUCCESS_RADIUS_M else "sprayed_off_target"
    if outcome in ("person_contact", "crop_contact", "collision"):
        return outcome
    if outcome == "failed:time_limit":
        return "time_limit"
    return "other_failure"


def _p95(values) -> float | None:
    """95th percentile of the non-None ``values`` (None when there are none)."""
    import numpy as np

    v = [x for x in values if x is not None]
    return round(float(np.percentile(v, 95)), 4) if v else None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run_episode(
    index: int,
    seed: int,
    mode: str,
    policy,
    conditions: tuple[str, ...],
    evade: bool = True,
    localise: bool = True,
    oracle: bool = False,
    picture_dir: str | None = None,
    oracle_clearance: float | None = None,
    lidar: str = "lds01",
    scan_range_m: float | None = None,
) -> list:
    """One episode per condition, on the same field, task and world seed; one record each
    (with ``oracle``, each also says whether any robot could have succeeded; with
    ``picture_dir``, each condition's ``report.json`` and ``trajectory.png`` go to
    ``picture_dir/episode_<index>_<condition>/``)."""
    from sim.sil import run_mission
    from ugv_stack.messages import Goal

    fm, task, field_seed, world_seed = episode_setup(seed, index)
    goal = Goal(f"ep{index}", task.goal[0], task.goal[1], crop_id=task.crop_id)
    lidar_cfg = lidar_config(lidar, world_seed)
    start_line = _start_line_m(fm, task.start)
    feasible, oracle_s = (
        _oracle(fm, task, world_seed, mode, policy, oracle_clearance) if oracle else (None, None)
    )
    records = []
    for cond in conditions:
        res = run_mission(
            fm,
            [goal],
            policy,
            start=task.start,
            seed=world_seed,
            mode=mode,
            supervisor=cond == "on",
            config=runtime_config(scan_range_m, evade=evade, localise=localise),
            stop_on_contact=True,
            lidar=lidar_cfg,
        )
        if picture_dir is not None:
            from ugv_stack.commands.onboard import write_report

            write_report(
                Path(picture_dir) / f"episode_{index}_{cond}",
                fm,
                res,
                supervisor=cond == "on",
                mode=mode,
                seed=world_seed,
                goals=[(goal.x, goal.y, goal.crop_id)],
            )
        g = res.goals[0]
        kinds = Counter((c["kind"], bool(c["moving"])) for c in res.contacts)
        records.append(
            {
                "episode": index,
                "episode_seed": episode_seed(seed, index),
                "field_seed": int(field_seed),
                "world_seed": world_seed,
                "condition": cond,
                "outcome": g.outcome,
                "category": category(g.outcome, g.final_error_m),
                "sprayed": g.outcome == "sprayed",
                "final_error_m": round(g.final_error_m, 4),
                "time_s": round(g.time_s, 2),
                "path_m": round(g.path_m, 3),
                "shortest_path_m": round(task.path_length_m, 3),
                "start_walkway_m": start_line,
                "oracle_feasible": feasible,
                "oracle_time_s": oracle_s,
                "person_contacts_moving": kinds[("person", True)],
                "person_contacts": kinds[("person", True)] + kinds[("person", False)],
                "plant_contacts": kinds[("plant", True)] + kinds[("plant", False)],
                "other_contacts": sum(
                    v for (k, _), v in kinds.items() if k not in ("person", "plant")
                ),
                "interventions": dict(Counter(e["rule"] for e in res.interventions)),
                "rule_ticks": {k: v for k, v in res.rule_ticks.items() if v},
                "min_person_dist_moving_m": _finite(res.min_person_dist_moving_m),
                "min_person_dist_m": _finite(res.min_person_dist_m),
                "pose_error_max_m": (
                    round(float(res.pose_error_m.max()), 4) if len(res.pose_error_m) else None
                ),
                "ticks": res.ticks,
                "wall_s": round(res.wall_s, 3),
            }
        )
    return records


def _oracle(
    fm, task, world_seed: int, mode: str, policy, clearance: float | None = None
) -> tuple[bool, float | None]:
    """:func:`sim.oracle.reachable` on this episode: the walkers as the SIL world draws them
    for ``world_seed``, from the goal's start (after the SIL warm-up) for the runtime's time
    limit on the path it plans, keeping ``clearance`` [m] from people while moving (None: the
    oracle's default). Returns (feasible, earliest arrival [s] or None)."""
    from sim.oracle import OracleConfig, reachable
    from sim.sil import WARMUP_S
    from ugv_stack.bridge.sim import SimRobot
    from ugv_stack.messages import Goal
    from ugv_stack.planning import path_length
    from ugv_stack.runtime import Runtime, RuntimeConfig

    robot = SimRobot(fm, seed=world_seed, mode=mode)
    try:
        robot.reset(task.start)
        walkers = robot.world.walkers
    finally:
        robot.world.close()
    rt = Runtime(policy, fm, RuntimeConfig(localise=False))  # planning only: no map matcher
    path = rt.goal_path(task.start, Goal("oracle", task.goal[0], task.goal[1]))
    length = path_length(path) if path is not None else task.path_length_m
    cfg = OracleConfig(moving_clear_m=_oracle_clearance(clearance))
    res = reachable(
        fm, (task.start.x, task.start.y), task.goal, walkers, rt.time_limit_s(length), WARMUP_S, cfg
    )
    return res.feasible, res.time_s


def _oracle_clearance(clearance: float | None) -> float:
    """The oracle's moving clearance [m]: ``clearance``, or its default when None."""
    from sim.oracle import OracleConfig

    return OracleConfig().moving_clear_m if clearance is None else float(clearance)


def _below(x: float | None, limit: float) -> bool:
    return x is not None and x < limit


def _start_line_m(fm, start) -> float | None:
    """Distance [m] from the start to the nearest of the map's walking lines (None: none)."""
    import numpy as np

    from ugv_stack.safety.walkways import Walkways

    d = float(Walkways(fm.people).distance(np.array([[start.x, start.y]]))[0])
    return round(d, 3) if math.isfinite(d) else None


_POLICY = None


def lidar_config(name: str, world_seed: int):
    """The simulated robot's LiDAR: ``lds01`` (HLS-LFCD, 360 beams, 3.5 m) or ``lds02`` (LD08,
    380-460 beams drawn per scan, 8 m), as ``sim.lidar.LidarConfig``."""
    import numpy as np

    from sim.lidar import LDS01, LidarConfig

    if name == "lds01":
        return LDS01
    if name == "lds02":
        return LidarConfig.lds02(np.random.default_rng(world_seed))
    raise UserError(f"--lidar: unknown LiDAR {name!r}; expected one of {', '.join(LIDARS)}")


def _init_worker(kind: str, model: str | None) -> None:
    global _POLICY
    _POLICY = make_policy(kind, model)


def _worker(job: tuple) -> list:
    return _run_job(job, _POLICY)


def _run_job(job: tuple, pol) -> list:
    """:func:`run_episode` for one of :func:`run_bench`'s jobs, with policy ``pol``."""
    index, seed, mode, conditions, evade, localise, oracle, pictures, clearance, lidar, rng_m = job
    return run_episode(
        index,
        seed,
        mode,
        pol,
        conditions,
        evade,
        localise,
        oracle,
        pictures,
        clearance,
        lidar,
        rng_m,
    )


# -- summaries ---------------------------------------------------------------------------------
def summarise(records: list[dict]) -> dict:
    """Figures for one condition's per-episode records."""
    n = len(records)
    if n == 0:
        raise ValueError("no records")
    cats = Counter(r["category"] for r in records)
    succ = [r for r in records if r["category"] == "success"]
    pm = sum(r["person_contacts_moving"] > 0 for r in records)
    pc = sum(r["plant_contacts"] > 0 for r in records)
    rules: Counter[str] = Counter()
    ticks: Counter[str] = Counter()
    for r in records:
        rules.update(r["interventions"])
        ticks.update(r["rule_ticks"])
    n_ticks = sum(r["ticks"] for r in records)
    other = Counter(r["outcome"] for r in records if r["category"] == "other_failure")
    dists = [
        r["min_person_dist_moving_m"] for r in records if r["min_person_dist_moving_m"] is not None
    ]
    on_line = [r for r in records if _below(r.get("start_walkway_m"), ON_LINE_M)]
    early = [r for r in on_line if r["category"] == "person_contact" and r["time_s"] <= EARLY_S]
    return {
        "episodes": n,
        "success": cats["success"],
        "success_rate": cats["success"] / n,
        "success_ci95": [round(x, 4) for x in wilson_interval(cats["success"], n)],
        "sprayed_rate": sum(r["sprayed"] for r in records) / n,
        "outcomes": {c: cats[c] for c in CATEGORIES},
        "outcome_rates": {c: cats[c] / n for c in CATEGORIES},
        "person_contact_while_moving": pm,
        "person_contact_while_moving_rate": pm / n,
        "person_contact_total": sum(r["person_contacts"] > 0 for r in records),
        "starts_on_walkway": len(on_line),
        "early_walk_ins_from_walkway_starts": len(early),
        **_oracle_summary(records),
        "plant_contact": pc,
        "plant_contact_rate": pc / n,
        "collision": cats["collision"],
        "time_limit_failures": cats["time_limit"],
        "other_failures": dict(sorted(other.items())),
        "mean_time_to_goal_s": sum(r["time_s"] for r in succ) / len(succ) if succ else None,
        "mean_final_error_m": sum(r["final_error_m"] for r in succ) / len(succ) if succ else None,
        "interventions_per_episode": {k: v / n for k, v in sorted(rules.items())},
        "interventions_total": sum(rules.values()),
        "tick_share_by_rule": {k: v / n_ticks for k, v in sorted(ticks.items()) if n_ticks},
        "min_person_dist_moving_m": min(dists) if dists else None,
        "pose_error_max_p95_m": _p95([r.get("pose_error_max_m") for r in records]),
    }


def _oracle_summary(records: list[dict]) -> dict:
    """Feasible episodes (by the oracle) and the success rate among them; {} without it."""
    judged = [r for r in records if r.get("oracle_feasible") is not None]
    if not judged:
        return {}
    ok = [r for r in judged if r["oracle_feasible"]]
    won = sum(r["category"] == "success" for r in ok)
    return {
        "oracle_feasible": len(ok),
        "oracle_infeasible": len(judged) - len(ok),
        "success_rate_of_feasible": won / len(ok) if ok else None,
        "successes_the_oracle_calls_infeasible": sum(
            r["category"] == "success" for r in judged if not r["oracle_feasible"]
        ),
    }


def compare(on: list[dict], off: list[dict]) -> dict:
    """Cost (success lost, time added) and saving (contacts avoided) of the supervisor, paired
    by episode."""
    s_on, s_off = summarise(on), summarise(off)
    by_off = {r["episode"]: r for r in off}
    pairs = [(r, by_off[r["episode"]]) for r in on if r["episode"] in by_off]
    both = [(a, b) for a, b in pairs if a["category"] == b["category"] == "success"]
    added = [a["time_s"] - b["time_s"] for a, b in both]
    return {
        "cost": {
            "success_lost": s_off["success_rate"] - s_on["success_rate"],
            "episodes_lost": sum(
                a["category"] != "success" and b["category"] == "success" for a, b in pairs
            ),
            "episodes_gained": sum(
                a["category"] == "success" and b["category"] != "success" for a, b in pairs
            ),
            "time_added_s": sum(added) / len(added) if added else None,
            "time_added_paired_episodes": len(added),
        },
        "saving": {
            "person_contacts_while_moving_avoided": s_off["person_contact_while_moving"]
            - s_on["person_contact_while_moving"],
            "person_contacts_avoided": s_off["person_contact_total"] - s_on["person_contact_total"],
            "plant_contacts_avoided": s_off["plant_contact"] - s_on["plant_contact"],
            "collisions_avoided": s_off["collision"] - s_on["collision"],
        },
    }


def plot(summary: dict, path: Path) -> None:
    """Grouped bars: outcome rates per condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conds = list(summary["conditions"])
    x = np.arange(len(CATEGORIES))
    width = 0.8 / max(1, len(conds))
    fig, ax = plt.subplots(figsize=(9, 4))
    for k, c in enumerate(conds):
        rates = [summary["conditions"][c]["outcome_rates"][o] for o in CATEGORIES]
        bars = ax.bar(x + (k - (len(conds) - 1) / 2) * width, rates, width, label=f"supervisor {c}")
        ax.bar_label(bars, labels=[f"{r:.1%}" if r else "" for r in rates], fontsize=7)
    ax.set_xticks(x, [c.replace("_", "\n") for c in CATEGORIES], fontsize=8)
    ax.set_ylabel("fraction of episodes")
    ax.set_ylim(0, 1.08)
    ax.set_title(
        f"SIL {summary['mode']}, {summary['episodes']} episodes, policy {summary['policy']}"
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_table(summary: dict) -> str:
    conds = list(summary["conditions"])
    rows = [
        ("episodes", "episodes", "{}"),
        ("success (sprayed, err <= 0.2 m)", "success_rate", "{:.1%}"),
        ("  95 % interval (Wilson)", "success_ci95", "{0[0]:.1%}-{0[1]:.1%}"),
        ("sprayed (runtime says)", "sprayed_rate", "{:.1%}"),
        ("person contact while moving", "person_contact_while_moving", "{}"),
        ("person contact (any)", "person_contact_total", "{}"),
        ("  of them early, start on a walkway", "early_walk_ins_from_walkway_starts", "{}"),
        ("starts on a walkway", "starts_on_walkway", "{}"),
        ("plant contact", "plant_contact", "{}"),
        ("collision", "collision", "{}"),
        ("time limit", "time_limit_failures", "{}"),
        ("mean time to goal [s]", "mean_time_to_goal_s", "{:.1f}"),
        ("min person dist moving [m]", "min_person_dist_moving_m", "{:.2f}"),
        ("pose error, p95 of episode max [m]", "pose_error_max_p95_m", "{:.3f}"),
        ("interventions", "interventions_total", "{}"),
    ]
    if all("oracle_feasible" in summary["conditions"][c] for c in conds):
        rows += [
            ("oracle: feasible episodes", "oracle_feasible", "{}"),
            ("success among feasible", "success_rate_of_feasible", "{:.1%}"),
            ("successes called infeasible", "successes_the_oracle_calls_infeasible", "{}"),
        ]
    lines = [f"{'supervisor':<34}" + "".join(f"{c:>10}" for c in conds)]
    for label, key, fmt in rows:
        vals = [summary["conditions"][c][key] for c in conds]
        cells = ["-" if v is None else fmt.format(v) for v in vals]
        lines.append(f"{label:<34}" + "".join(f"{c:>10}" for c in cells))
    for c in conds:
        other = summary["conditions"][c]["other_failures"]
        if other:
            lines.append(
                f"other failures ({c}): " + ", ".join(f"{k} {v}" for k, v in other.items())
            )
        ipe = summary["conditions"][c]["interventions_per_episode"]
        if ipe:
            lines.append(
                f"interventions/episode ({c}): " + ", ".join(f"{k} {v:.2f}" for k, v in ipe.items())
            )
    cmp_ = summary.get("comparison")
    if cmp_:
        cost, sav = cmp_["cost"], cmp_["saving"]
        t = cost["time_added_s"]
        lines.append(
            f"cost: success lost {cost['success_lost']:+.1%}, time added "
            f"{'-' if t is None else f'{t:+.1f} s'} (over {cost['time_added_paired_episodes']} "
            "episodes both succeeded)"
        )
        lines.append(
            "saving: person contacts while moving avoided "
            f"{sav['person_contacts_while_moving_avoided']}, plant contacts avoided "
            f"{sav['plant_contacts_avoided']}, collisions avoided {sav['collisions_avoided']}"
        )
    return "\n".join(lines)


# -- command -----------------------------------------------------------------------------------
def run_bench(
    *,
    policy: str = "onnx",
    model: str | None = None,
    episodes: int = 300,
    mode: str = "dynamic",
    seed: int = 0,
    workers: int = 2,
    supervisor: str = "both",
    progress: bool = True,
    evade: bool = True,
    localise: bool = True,
    oracle: bool = False,
    only: list[int] | None = None,
    picture_dir: str | None = None,
    oracle_clearance: float | None = None,
    lidar: str = "lds01",
    scan_range_m: float | None = None,
) -> tuple[dict, list[dict]]:
    """Run the benchmark; returns (summary, per-episode records). ``only``: just these
    episode indices of the run (``episodes`` is then their count)."""
    if only is not None:
        if not only:
            raise UserError("--only: no episode indices given (e.g. --only 3,17)")
        if any(i < 0 for i in only):
            raise UserError(f"--only: episode indices must be >= 0, got {only}")
        episodes = len(only)
    if episodes <= 0:
        raise UserError(f"--episodes: must be > 0, got {episodes}")
    if workers <= 0:
        raise UserError(f"--workers: must be > 0, got {workers}")
    if oracle_clearance is not None:
        if not oracle:
            raise UserError("--oracle-clearance: only with --oracle")
        if not (math.isfinite(oracle_clearance) and 0.0 <= oracle_clearance <= 5.0):
            raise UserError(
                f"--oracle-clearance: must be between 0 and 5 m, got {oracle_clearance}"
            )
    lidar_config(lidar, 0)  # an unknown name fails here, before any worker starts
    if policy == "heuristic" and model:
        raise UserError("--model: not used with --policy heuristic; give one or the other")
    pol = make_policy(policy, model)  # fail fast on a bad model, before starting workers
    config = runtime_config(scan_range_m, evade=evade, localise=localise)
    check_scan_range(pol, config, hint="--lidar lds02 --scan-range-m 8")
    conditions = CONDITIONS[supervisor]
    indices = list(only) if only is not None else list(range(episodes))
    jobs = [
        (
            i,
            seed,
            mode,
            conditions,
            evade,
            localise,
            oracle,
            picture_dir,
            oracle_clearance,
            lidar,
            scan_range_m,
        )
        for i in indices
    ]
    records: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="ep", file=sys.stderr, dynamic_ncols=True)

    def done(recs: list[dict]) -> None:
        records.extend(recs)
        if bar is not None:
            bar.update(1)
            post = {}
            for c in conditions:
                rs = [r for r in records if r["condition"] == c]
                post[c] = f"{sum(r['category'] == 'success' for r in rs) / len(rs):.0%}"
            bar.set_postfix(post)

    try:
        if workers == 1 or episodes == 1:
            for job in jobs:
                done(_run_job(job, pol))
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, episodes), _init_worker, (policy, model)) as pool:
                for recs in pool.imap_unordered(_worker, jobs):
                    done(recs)
    finally:
        if bar is not None:
            bar.close()
    records.sort(key=lambda r: (r["episode"], conditions.index(r["condition"])))
    by_cond = {c: [r for r in records if r["condition"] == c] for c in conditions}
    summary = {
        "bench": "sil",
        "policy": policy if policy == "heuristic" else str(model or "shipped td3_farm.onnx"),
        "mode": mode,
        "seed": seed,
        "episodes": episodes,
        "workers": workers,
        "success_radius_m": SUCCESS_RADIUS_M,
        "evade": evade,
        "localise": localise,
        "lidar": lidar,
        "scan_range_m": config.scan_max_range_m,
        "oracle_moving_clear_m": None if not oracle else _oracle_clearance(oracle_clearance),
        "conditions": {c: summarise(rs) for c, rs in by_cond.items()},
    }
    if len(conditions) == 2:
        summary["comparison"] = compare(by_cond["on"], by_cond["off"])
    return summary, records


def _parse_only(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--only: expected comma-separated episode indices, got {text!r}") from None


def _run(a: argparse.Namespace) -> int:
    if a.out:  # before the work: an unwritable folder is an error now, not after an hour
        Path(a.out).mkdir(parents=True, exist_ok=True)
    summary, records = run_bench(
        policy=a.policy,
        model=a.model,
        episodes=a.episodes,
        mode=a.mode,
        seed=a.seed,
        workers=a.workers,
        supervisor=a.supervisor,
        progress=not a.json,
        evade=not a.no_evade,
        localise=not a.no_localise,
        oracle=a.oracle,
        oracle_clearance=a.oracle_clearance,
        lidar=a.lidar,
        scan_range_m=a.scan_range_m,
        only=_parse_only(a.only),
        picture_dir=a.out if a.only is not None and a.out else None,
    )
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sil.json").write_text(json.dumps(dict(summary, records=records), indent=2))
        plot(summary, out / "sil.png")
        summary["files"] = [str(out / "sil.json"), str(out / "sil.png")]
    if a.json:
        print(json.dumps(summary))
    else:
        print(format_table(summary))
        for f in summary.get("files", []):
            print(f"wrote {f}")
    return 0

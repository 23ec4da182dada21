"""``ugv-stack bench runtime``: per-tick latency of the onboard loop, stage by stage.

Runs the runtime in the loop with the simulated robot on the demo field (dynamic mode, the
demo's goals) and times every tick: scan cleaning + sectors + people tracker (``scan_us``, on
ticks where a 360-beam scan arrived), EKF updates (``odom_imu_us``), estimate, observation,
ONNX inference (``policy_us``), supervisor (``shield_us``) and the whole tick (``tick_us``).
Only the runtime's own work is timed, not the simulator's. ``--runs N`` repeats the same
mission (the same ticks; only the timing differs) and reports medians over the runs, with each
run's tick p50 / p99 / max under ``runs``: on a machine whose speed drifts, one run's p99 moves
by 10-50 % (seen on the 2-core development machine).
"""

from __future__ import annotations

import argparse
import json

from ugv_stack.commands.argtypes import nonneg_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runtime", help="per-tick latency of the onboard loop")
    p.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    p.add_argument("--policy", choices=["onnx", "heuristic"], default="onnx")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument(
        "--runs",
        type=int,
        default=1,
        help="repeat the mission this many times; figures are medians over runs (default 1)",
    )
    p.add_argument(
        "--goals", type=int, default=None, help="only the first N demo goals (default: all)"
    )
    p.add_argument("--out", default=None, help="write OUT/runtime.json and OUT/latency.png")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


GOAL_P99_US = 2000.0  # the budget for the tick's p99 [us]


def plot(out: dict, ticks_us: list, path) -> None:
    """Left: each run's tick-latency distribution (the share of ticks at or under a time), with
    the p50, p99 and the 2 ms goal; right: each stage's p50 and p99 (medians over runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    for i, t in enumerate(ticks_us):
        t = np.sort(np.asarray(t, dtype=float))
        a.plot(t, np.arange(1, len(t) + 1) / len(t), lw=1, label=f"run {i + 1}" if i < 8 else None)
    a.axvline(out["tick_p50_us"], color="0.5", ls=":", lw=1)
    a.axvline(
        out["tick_p99_us"], color="tab:red", ls="--", lw=1, label=f"p99 {out['tick_p99_us']:.0f} us"
    )
    a.axvline(GOAL_P99_US, color="k", lw=1, label="goal: p99 <= 2 ms")
    a.axhline(0.99, color="0.7", lw=0.8)
    a.set_xscale("log")
    a.set_xlabel("tick time [us] (log)")
    a.set_ylabel("share of ticks at or under it")
    a.set_ylim(0, 1.01)
    a.legend(fontsize=7, loc="lower right")
    a.set_title(f"{out['ticks']} ticks per run, {len(ticks_us)} run(s), {out['goals']} goal(s)")
    rows = {**out["stages"], "scan_us (scan ticks)": out["scan_ticks"]}
    names = list(rows)
    y = np.arange(len(names))
    p50 = [rows[k]["p50_us"] or 0 for k in names]
    p99 = [rows[k]["p99_us"] or 0 for k in names]
    b.barh(y + 0.2, p50, 0.4, label="p50")
    b.barh(y - 0.2, p99, 0.4, label="p99")
    b.set_yticks(y, [k.replace("_us", "") for k in names], fontsize=8)
    b.set_xlabel("stage time [us]")
    b.legend(fontsize=7)
    b.set_title("per stage (medians over runs)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(v, q):
    import numpy as np

    return round(float(np.percentile(v, q)), 1) if len(v) else None


def _one_run(stage_us: dict, ticks: int) -> dict:
    """One mission's figures [us] from its per-tick stage times."""
    import numpy as np

    scan_ticks = [x for x in stage_us.get("scan_us", []) if x > 0]
    return {
        "ticks": ticks,
        "tick_p50_us": _pct(stage_us["tick_us"], 50),
        "tick_p99_us": _pct(stage_us["tick_us"], 99),
        "tick_max_us": round(float(np.max(stage_us["tick_us"])), 1),
        "stages": {
            k: {"p50_us": _pct(v, 50), "p99_us": _pct(v, 99), "n": len(v)}
            for k, v in sorted(stage_us.items())
            if k not in ("tick_us", "scan_us")
        },
        "scan_ticks": {
            "n": len(scan_ticks),
            "p50_us": _pct(scan_ticks, 50),
            "p99_us": _pct(scan_ticks, 99),
        },
    }


def _median_of(runs: list[dict]) -> dict:
    """The runs' figures, each the median over runs (counts from the first run)."""
    import statistics

    def med(get):
        vals = [get(r) for r in runs]
        vals = [v for v in vals if v is not None]
        return round(statistics.median(vals), 1) if vals else None

    first = runs[0]
    return {
        "ticks": first["ticks"],
        "tick_p50_us": med(lambda r: r["tick_p50_us"]),
        "tick_p99_us": med(lambda r: r["tick_p99_us"]),
        "tick_max_us": med(lambda r: r["tick_max_us"]),
        "stages": {
            k: {
                "p50_us": med(lambda r, k=k: r["stages"][k]["p50_us"]),
                "p99_us": med(lambda r, k=k: r["stages"][k]["p99_us"]),
                "n": v["n"],
            }
            for k, v in first["stages"].items()
        },
        "scan_ticks": {
            "n": first["scan_ticks"]["n"],
            "p50_us": med(lambda r: r["scan_ticks"]["p50_us"]),
            "p99_us": med(lambda r: r["scan_ticks"]["p99_us"]),
        },
    }


def _run(a: argparse.Namespace) -> int:
    import platform

    from ugv_stack.commands.demo import DEMO_START, load_demo_goals
    from ugv_stack.errors import UserError
    from ugv_stack.field import DEMO_FIELD, load_field

    if a.runs < 1:
        raise UserError(f"bench runtime: --runs must be at least 1, got {a.runs}")
    fm = load_field(DEMO_FIELD)
    goals = load_demo_goals(fm)
    if a.goals is not None:
        if not 1 <= a.goals <= len(goals):
            raise UserError(
                f"bench runtime: --goals must be between 1 and {len(goals)}, got {a.goals}"
            )
        goals = goals[: a.goals]
    if a.policy == "heuristic" and a.model:
        raise UserError("--model: not used with --policy heuristic; give one or the other")
    if a.policy == "heuristic":
        from ugv_stack.policy.heuristic import HeadingPolicy

        policy = HeadingPolicy()
    else:
        from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

        policy = OnnxPolicy(a.model or DEFAULT_MODEL)
    from sim.sil import run_mission
    from ugv_stack.commands.machine import reference_line, reference_ms

    if a.out:  # before the work: an unwritable folder is an error now, not after the runs
        from pathlib import Path

        Path(a.out).mkdir(parents=True, exist_ok=True)
    ref_before = reference_ms()
    runs, ticks_us = [], []
    bar = None
    if not a.json:  # goals ended over all runs; updated between ticks, outside their timing
        import sys

        from tqdm import tqdm

        bar = tqdm(total=a.runs * len(goals), unit="goal", file=sys.stderr, dynamic_ncols=True)

    def on_tick(out, _info) -> None:
        if bar is not None:
            bar.update(
                sum(
                    st.state in ("sprayed", "failed", "cancelled", "expired") for st in out.statuses
                )
            )

    for _ in range(a.runs):
        res = run_mission(
            fm, goals, policy, start=DEMO_START, seed=a.seed, record_stages=True, on_tick=on_tick
        )
        runs.append(_one_run(res.stage_us, res.ticks))
        ticks_us.append(res.stage_us["tick_us"])
    if bar is not None:
        bar.close()
    out = {
        **_median_of(runs),
        "runs": [{k: r[k] for k in ("tick_p50_us", "tick_p99_us", "tick_max_us")} for r in runs],
        "goals": len(goals),
        "policy": a.policy,
        "beams": 360,
        "python": platform.python_version(),
        "reference_ms": {"before": ref_before, "after": reference_ms()},
    }
    if a.out:
        from pathlib import Path

        d = Path(a.out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "runtime.json").write_text(json.dumps(out, indent=1))
        plot(out, ticks_us, d / "latency.png")
        out["files"] = [str(d / "runtime.json"), str(d / "latency.png")]
    if a.json:
        print(json.dumps(out))
    else:
        what = f"median of {a.runs} runs, " if a.runs > 1 else ""
        print(
            f"ticks {out['ticks']} ({what}{len(goals)} goal{'s' if len(goals) != 1 else ''}): tick p50 {out['tick_p50_us']} us, "
            f"p99 {out['tick_p99_us']} us"
        )
        if a.runs > 1:
            print("  runs p99: " + ", ".join(f"{r['tick_p99_us']}" for r in out["runs"]) + " us")
        print(
            f"  scan (clean + sectors + tracker): p50 {out['scan_ticks']['p50_us']} us, "
            f"p99 {out['scan_ticks']['p99_us']} us"
        )
        for k, v in out["stages"].items():
            print(f"  {k:<14} p50 {v['p50_us']} us  p99 {v['p99_us']} us")
        print(reference_line(out["reference_ms"]))
        if a.out:
            print("wrote " + " and ".join(out["files"]))
    return 0

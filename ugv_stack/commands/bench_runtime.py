"""``ugv-stack bench runtime``: per-tick latency of the onboard loop, stage by stage.

Runs the runtime in the loop with the simulated robot on the demo field (dynamic mode, the
demo's goals) and times every tick: scan cleaning + sectors + people tracker (``scan_us``, on
ticks where a 360-beam scan arrived), EKF updates (``odom_imu_us``), estimate, observation,
ONNX inference (``policy_us``), supervisor (``shield_us``) and the whole tick (``tick_us``).
Only the runtime's own work is timed, not the simulator's.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runtime", help="per-tick latency of the onboard loop")
    p.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    p.add_argument("--policy", choices=["onnx", "heuristic"], default="onnx")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


def _pct(v, q):
    import numpy as np

    return round(float(np.percentile(v, q)), 1) if len(v) else None


def _run(a: argparse.Namespace) -> int:
    import platform

    import numpy as np

    from ugv_stack.commands.demo import DEMO_START, load_demo_goals
    from ugv_stack.field import DEMO_FIELD, load_field

    fm = load_field(DEMO_FIELD)
    goals = load_demo_goals(fm)
    if a.policy == "heuristic":
        from ugv_stack.policy.heuristic import HeadingPolicy

        policy = HeadingPolicy()
    else:
        from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

        policy = OnnxPolicy(a.model or DEFAULT_MODEL)
    from sim.sil import run_mission

    res = run_mission(fm, goals, policy, start=DEMO_START, seed=a.seed, record_stages=True)
    st = res.stage_us
    scan_ticks = [x for x in st.get("scan_us", []) if x > 0]
    out = {
        "ticks": res.ticks,
        "tick_p50_us": _pct(st["tick_us"], 50),
        "tick_p99_us": _pct(st["tick_us"], 99),
        "tick_max_us": round(float(np.max(st["tick_us"])), 1),
        "stages": {
            k: {"p50_us": _pct(v, 50), "p99_us": _pct(v, 99), "n": len(v)}
            for k, v in sorted(st.items())
            if k not in ("tick_us", "scan_us")
        },
        "scan_ticks": {
            "n": len(scan_ticks),
            "p50_us": _pct(scan_ticks, 50),
            "p99_us": _pct(scan_ticks, 99),
        },
        "policy": a.policy,
        "beams": 360,
        "python": platform.python_version(),
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(
            f"ticks {out['ticks']}: tick p50 {out['tick_p50_us']} us, p99 {out['tick_p99_us']} us"
        )
        print(
            f"  scan (clean + sectors + tracker): p50 {out['scan_ticks']['p50_us']} us, p99 {out['scan_ticks']['p99_us']} us"
        )
        for k, v in out["stages"].items():
            print(f"  {k:<14} p50 {v['p50_us']} us  p99 {v['p99_us']} us")
    return 0

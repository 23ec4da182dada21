"""Evaluate an exported ONNX policy in the simulator: deterministic, no exploration noise.

Episode ``i`` of a run with seed ``S`` resets the environment with seed
``EVAL_EPISODE_SEED_OFFSET + S * 100_000 + i``; generated fields come from ``EVAL_FIELD_SEEDS``,
disjoint from the training pool. Episodes are split across worker processes (``workers``).
"""

from __future__ import annotations

import math
import multiprocessing as mp
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ugv_stack.errors import UserError
from ugv_stack.policy.card import check_layout, runtime_layout
from ugv_stack.policy.splits import EVAL_EPISODE_SEED_OFFSET, EVAL_FIELD_SEEDS
from ugv_stack.stats import wilson_interval

OUTCOMES = ("success", "collision", "crop_contact", "person_contact", "timeout")
STANDING_STEPS = 10  # a person contact counts as "standing" when the last 1 s of commands ...
STANDING_V_MPS = 0.01  # ... all asked for less than this forward speed [m/s]


@dataclass
class EvalSpec:
    model: str
    mode: str = "dynamic"
    field: str | None = None
    episodes: int = 100
    seed: int = 0
    workers: int = 2
    env_kwargs: dict | None = None


def env_kwargs(spec: EvalSpec) -> dict[str, Any]:
    kw: dict[str, Any] = {"mode": spec.mode}
    if spec.field:
        kw["field"] = spec.field
    else:
        kw["field_seeds"] = EVAL_FIELD_SEEDS
    kw.update(spec.env_kwargs or {})
    return kw


def run_episodes(model: str, kw: dict, seeds: list[int], trajectories: bool = False) -> list[dict]:
    """Run one episode per seed with the ONNX policy; returns per-episode records."""
    from sim.env import FarmNavEnv
    from ugv_stack.policy.onnx_runner import OnnxPolicy

    policy = OnnxPolicy(model, expected_layout=None)
    if "layout" not in kw:  # the environment builds what the runtime would for this card
        kw = {**kw, "layout": runtime_layout(policy.layout, str(model))}
    env = FarmNavEnv(**kw)
    check_layout(policy.card, env.layout, model)
    lay = env.layout
    out = []
    for s in seeds:
        obs, info = env.reset(seed=int(s))
        traj = [tuple(info["pose"][:2])] if trajectories else None
        steps = gate_stops = 0
        cmd_v: deque[float] = deque(maxlen=STANDING_STEPS)
        while True:
            v, w = policy(obs)
            a = np.array([2.0 * v / lay.v_max - 1.0, w / lay.w_max], np.float32)
            obs, _, term, trunc, info = env.step(np.clip(a, -1, 1))
            steps += 1
            gate_stops += bool(info.get("gate_stopped", False))
            cmd_v.append(abs(float(info["cmd"][0])))
            if traj is not None:
                traj.append(tuple(info["pose"][:2]))
            if term or trunc:
                break
        person = info["outcome"] == "person_contact"
        rec = {
            "seed": int(s),
            "outcome": info["outcome"],
            "steps": steps,
            "time_s": steps * 0.1,
            "path_length_m": float(info["travelled_m"]),
            "shortest_path_m": float(info["path_length_m"]),
            "min_person_dist_m": float(info.get("min_person_dist_m", math.inf)),
            "gate_stop_steps": gate_stops,
            # A person contact with the robot standing (given v < 0.01 m/s over the last second)
            # and whether its centre was in a walkway then; None for other outcomes.
            "standing": max(cmd_v) < STANDING_V_MPS if person else None,
            "in_walkway": env.in_walkway(*info["pose"][:2]) if person else None,
        }
        if traj is not None:
            rec["trajectory"] = traj
        out.append(rec)
    env.close()
    return out


def _chunk(args):
    return run_episodes(*args)


def evaluate(spec: EvalSpec, progress: bool = True) -> dict:
    if not Path(spec.model).is_file():
        raise UserError(f"--model: {spec.model}: model file not found")
    if spec.episodes <= 0:
        raise UserError(f"--episodes: must be > 0, got {spec.episodes}")
    if spec.field and not Path(spec.field).is_file():
        raise UserError(f"--field: {spec.field}: file not found")
    # Fail fast in this process on a bad model, card or field map, before starting workers.
    from ugv_stack.policy.onnx_runner import OnnxPolicy

    policy = OnnxPolicy(spec.model)
    kw = env_kwargs(spec)
    seeds = [EVAL_EPISODE_SEED_OFFSET + spec.seed * 100_000 + i for i in range(spec.episodes)]
    from sim.env import check_env

    check_env({**kw, "layout": runtime_layout(policy.layout, str(spec.model))}, seeds[0])
    chunks = [
        list(c) for c in np.array_split(seeds, max(1, min(spec.workers, len(seeds)) * 8)) if len(c)
    ]
    records: list[dict] = []
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=len(seeds), unit="ep", file=sys.stderr, dynamic_ncols=True)
    if spec.workers <= 1:
        for c in chunks:
            records += run_episodes(spec.model, kw, c)
            if bar:
                bar.update(len(c))
    else:
        with mp.get_context("spawn").Pool(spec.workers) as pool:
            for recs in pool.imap(_chunk, [(spec.model, kw, c) for c in chunks]):
                records += recs
                if bar:
                    bar.update(len(recs))
                    bar.set_postfix(
                        success=f"{np.mean([r['outcome'] == 'success' for r in records]):.1%}"
                    )
    if bar:
        bar.close()
    return summarise(records, spec)


def _env_id(global_plan: str) -> str:
    """The environment's id and version the episodes ran in (v1 = the shortest-path plan)."""
    from sim import ENV_ID

    return ENV_ID if global_plan == "runtime" else ENV_ID.rsplit("-v", 1)[0] + "-v1"


def _finite_or_none(v: float) -> float | None:
    """JSON has no Infinity: no person seen (static mode) is None."""
    return float(v) if math.isfinite(v) else None


def summarise(records: list[dict], spec: EvalSpec | None = None) -> dict:
    """Rates over ``records`` (one per episode); means over successes (None without any)."""
    n = len(records)
    if n == 0:
        raise ValueError("summarise: no episode records")
    rate = {o: sum(r["outcome"] == o for r in records) / n for o in OUTCOMES}
    succ = [r for r in records if r["outcome"] == "success"]
    ratios = [r["path_length_m"] / r["shortest_path_m"] for r in succ if r["shortest_path_m"] > 0]
    res = {
        "episodes": n,
        "success_rate": rate["success"],
        "success_ci95": [round(x, 4) for x in wilson_interval(len(succ), n)],
        "collision_rate": rate["collision"],
        "crop_contact_rate": rate["crop_contact"],
        "person_contact_rate": rate["person_contact"],
        "timeout_rate": rate["timeout"],
        "mean_path_length_m": float(np.mean([r["path_length_m"] for r in succ])) if succ else None,
        "mean_time_to_goal_s": float(np.mean([r["time_s"] for r in succ])) if succ else None,
        "path_ratio": float(np.mean(ratios)) if ratios else None,
        "gate_stop_share": sum(r.get("gate_stop_steps", 0) for r in records)
        / max(1, sum(r.get("steps", 0) for r in records)),
        "min_person_dist_m": _finite_or_none(min(r["min_person_dist_m"] for r in records)),
        "person_contact_standing_rate": sum(bool(r.get("standing")) for r in records) / n,
        "person_contact_in_walkway_rate": sum(bool(r.get("in_walkway")) for r in records) / n,
    }
    if spec is not None:
        res.update(
            {
                "model": spec.model,
                "mode": spec.mode,
                "field": spec.field or "generated (eval pool)",
                "seed": spec.seed,
                "shield": bool((spec.env_kwargs or {}).get("shield", False)),
                "gate": gate.to_dict() if (gate := (spec.env_kwargs or {}).get("gate")) else None,
                "environment": _env_id((spec.env_kwargs or {}).get("global_plan", "runtime")),
                "people_estimates": (spec.env_kwargs or {}).get("people_estimates", "model"),
            }
        )
    return res


def format_table(res: dict) -> str:
    def f(v, pct=False):
        if v is None:
            return "-"
        return f"{v:.1%}" if pct else f"{v:.2f}"

    lines = [
        f"model {res.get('model')}  mode {res.get('mode')}  field {res.get('field')}",
        *(
            [f"gate {res['gate']}, stopped {res['gate_stop_share']:.1%} of steps"]
            if res.get("gate")
            else []
        ),
        f"{'episodes':<22}{res['episodes']}",
        f"{'success':<22}{f(res['success_rate'], True)}",
    ]
    if res.get("success_ci95"):
        lo, hi = res["success_ci95"]
        lines.append(f"{'  95 % interval':<22}{lo:.1%}-{hi:.1%} (Wilson)")
    lines += [
        f"{'collision':<22}{f(res['collision_rate'], True)}",
        f"{'crop contact':<22}{f(res['crop_contact_rate'], True)}",
        f"{'person contact':<22}{f(res['person_contact_rate'], True)}",
        f"{'  robot standing':<22}{f(res.get('person_contact_standing_rate'), True)}",
        f"{'  in a walkway':<22}{f(res.get('person_contact_in_walkway_rate'), True)}",
        f"{'timeout':<22}{f(res['timeout_rate'], True)}",
        f"{'mean path length [m]':<22}{f(res['mean_path_length_m'])}",
        f"{'mean time to goal [s]':<22}{f(res['mean_time_to_goal_s'])}",
        f"{'path ratio':<22}{f(res['path_ratio'])}",
    ]
    return "\n".join(lines)

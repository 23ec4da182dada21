"""``ugv-stack bench tracker``: the onboard people tracker against the truth, in SIL.

See ``sim.tracker_accuracy``. The figures set the bar for the training environment's people
noise model (``sim.env.PEOPLE_*``), printed next to them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg_int
from ugv_stack.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tracker", help="the people tracker's misses and errors in SIL")
    p.add_argument("--model", default=None, help="ONNX model driving (default: the shipped one)")
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--seed", type=nonneg_int, default=0, help="bench sil's episode seed")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", metavar="DIR", help="write tracker.json and tracker.png here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


_POLICY = None


def _init_worker(model: str | None) -> None:
    global _POLICY
    from ugv_stack.commands.bench_sil import make_policy

    _POLICY = make_policy("onnx", model)


def _job(args: tuple):
    from sim.tracker_accuracy import ASSOC_M, RANGE_M, run_episode

    index, seed = args
    return run_episode(index, seed, _POLICY, RANGE_M, ASSOC_M)


def measure(model: str | None, episodes: int, seed: int, workers: int, progress: bool) -> dict:
    """Run the episodes and summarise them (with the environment's noise model beside)."""
    import sim.env as env
    from sim.tracker_accuracy import ASSOC_M, RANGE_M, Samples, summarise

    if episodes < 1:
        raise UserError(f"--episodes: must be >= 1, got {episodes}")
    if workers < 1:
        raise UserError(f"--workers: must be >= 1, got {workers}")
    if model is not None and not Path(model).is_file():
        raise UserError(f"--model: {model}: model file not found")
    _init_worker(model)  # a bad model fails here, before any worker starts
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="ep", file=sys.stderr, dynamic_ncols=True)
    total = Samples()
    jobs = [(i, seed) for i in range(episodes)]
    pool = None
    try:
        if workers == 1 or episodes == 1:
            parts = map(_job, jobs)
        else:
            import multiprocessing as mp

            pool = mp.get_context("spawn").Pool(min(workers, episodes), _init_worker, (model,))
            parts = pool.imap_unordered(_job, jobs)
        for part in parts:
            total.extend(part)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    try:
        res = summarise(total)
    except ValueError as e:
        raise UserError(f"bench tracker: {e}; run more --episodes") from None
    return {
        "bench": "tracker",
        "model": str(model or "shipped td3_farm.onnx"),
        "episodes": episodes,
        "seed": seed,
        "range_m": RANGE_M,
        "assoc_m": ASSOC_M,
        **res,
        "model_noise": {
            "pos_sigma_m": env.PEOPLE_POS_SIGMA_M,
            "vel_sigma_mps": env.PEOPLE_VEL_SIGMA_MPS,
            "miss_p": env.PEOPLE_MISS_P,
            "independent_each_step": True,
        },
    }


def _run(a: argparse.Namespace) -> int:
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
    res = measure(a.model, a.episodes, a.seed, a.workers, not (a.no_progress or a.json))
    if a.out:
        from sim.tracker_accuracy import plot

        out = Path(a.out)
        (out / "tracker.json").write_text(json.dumps(res, indent=2))
        plot({**res, "model": {"miss_p": res["model_noise"]["miss_p"]}}, out / "tracker.png")
        res["files"] = [str(out / "tracker.json"), str(out / "tracker.png")]
    if a.json:
        print(json.dumps(res))
        return 0
    pe, ve, mn = res["position_error_m"], res["velocity_error_mps"], res["model_noise"]
    print(
        f"{res['samples']} walker-ticks within {res['range_m']} m over {res['episodes']} episodes"
    )
    print(f"missed {res['miss_rate']:.1%} (noise model: {mn['miss_p']:.0%} independent per step)")
    for b in res["miss_rate_by_range"]:
        rate = "-" if b["miss_rate"] is None else f"{b['miss_rate']:.1%}"
        print(f"  {b['from_m']:g}-{b['to_m']:g} m: {rate} of {b['samples']}")
    print("missed by LiDAR beams reaching the walker past the crops (0: hidden):")
    for b in res["miss_rate_by_beams"]:
        rate = "-" if b["miss_rate"] is None else f"{b['miss_rate']:.1%}"
        hi = "+" if b["beams_to"] >= 10_000 else f"-{b['beams_to']}"
        print(
            f"  {b['beams_from']}{hi if b['beams_to'] != b['beams_from'] else ''} beams: {rate} of {b['share']:.1%} of the ticks"
        )
    print(f"position error rms {pe['rms']} m, std x/y {pe['std_xy']} (model {mn['pos_sigma_m']})")
    print(
        f"velocity error rms {ve['rms']} m/s, std x/y {ve['std_xy']} (model {mn['vel_sigma_mps']})"
    )
    print(f"velocity error autocorrelation by lag [ticks]: {res['velocity_error_autocorr']}")
    print(f"false tracks per tick: {res['false_tracks_per_tick']}")
    return 0

"""``ugv-stack bench sim``: control steps per second of the FarmNav env, and LiDAR scans per second.

One process, one core: random actions in ``ugv/FarmNav-v2`` (a new generated field per episode,
the full 360-beam LDS-01 scan at 5 Hz, 0.1 s control steps), static and dynamic mode; the time
includes episode resets (field generation, planning, world rebuild), as training sees it.
Without ``--json`` a progress bar on stderr counts the steps and scans (updated every
BAR_EVERY of them: its cost is far below the timings' run-to-run spread).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

from ugv_stack.commands.argtypes import nonneg_int, positive_int

BAR_EVERY = 500  # steps or scans between progress-bar updates


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="simulator control steps per second (static and dynamic)")
    p.add_argument(
        "--steps", type=positive_int, default=5000, help="control steps per mode (default 5000)"
    )
    p.add_argument(
        "--scans", type=positive_int, default=3000, help="LiDAR scans to time (default 3000)"
    )
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_bench)


def _tick(bar, i: int) -> None:
    """Advance ``bar`` (or nothing) by BAR_EVERY after every BAR_EVERY-th unit of work."""
    if bar is not None and (i + 1) % BAR_EVERY == 0:
        bar.update(BAR_EVERY)


def _env_rate(mode: str, steps: int, seed: int, bar=None) -> dict:
    import numpy as np

    from sim.env import FarmNavEnv

    env = FarmNavEnv(mode=mode)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    episodes, reset_s = 0, 0.0
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        _tick(bar, i)
        if terminated or truncated:
            t1 = time.perf_counter()
            env.reset()
            reset_s += time.perf_counter() - t1
            episodes += 1
    total = time.perf_counter() - t0
    env.close()
    return {
        "steps_per_s": round(steps / total, 1),
        "steps_per_s_without_resets": round(steps / max(total - reset_s, 1e-9), 1),
        "steps": steps,
        "episodes_ended": episodes,
        "mean_reset_ms": round(1e3 * reset_s / max(episodes, 1), 2),
    }


def _lidar_rate(scans: int, seed: int, bar=None) -> float:
    import numpy as np

    from sim.lidar import LDS01, Lidar
    from ugv_stack.field import DEMO_FIELD, load_field

    fm = load_field(DEMO_FIELD)
    c, r = fm.static_circles()
    lidar, rng = Lidar(LDS01), np.random.default_rng(seed)
    poses = np.column_stack(
        [
            rng.uniform(0.5, fm.width - 0.5, 64),
            rng.uniform(0.5, fm.height - 0.5, 64),
            rng.uniform(-3, 3, 64),
        ]
    )
    t0 = time.perf_counter()
    for i in range(scans):
        lidar.scan(tuple(poses[i % 64]), c, r, fm.size, 0.0, rng=rng)
        _tick(bar, i)
    return round(scans / (time.perf_counter() - t0), 1)


def _bench(a: argparse.Namespace) -> int:
    from sim.lidar import LDS01
    from sim.world import PHYSICS_DT
    from ugv_stack.commands.machine import reference_line, reference_ms

    bar = None
    if not a.json:
        import sys

        from tqdm import tqdm

        total = 2 * (a.steps // BAR_EVERY) * BAR_EVERY + (a.scans // BAR_EVERY) * BAR_EVERY
        bar = tqdm(total=total, unit="step", file=sys.stderr, dynamic_ncols=True)
    ref_before = reference_ms()
    res = {
        "static": _env_rate("static", a.steps, a.seed, bar),
        "dynamic": _env_rate("dynamic", a.steps, a.seed, bar),
        "lidar_scans_per_s": _lidar_rate(a.scans, a.seed, bar),
        "beams": LDS01.beams,
        "control_dt_s": 0.1,
        "physics_dt_s": PHYSICS_DT,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "reference_ms": {"before": ref_before, "after": reference_ms()},
    }
    if bar is not None:
        bar.close()
    if a.json:
        print(json.dumps(res))
    else:
        for mode in ("static", "dynamic"):
            m = res[mode]
            print(
                f"{mode:8s} {m['steps_per_s']:8.1f} control steps/s "
                f"({m['steps_per_s_without_resets']:.1f} without resets; "
                f"{m['episodes_ended']} episodes, reset {m['mean_reset_ms']} ms)"
            )
        print(f"lidar    {res['lidar_scans_per_s']:8.1f} scans/s ({res['beams']} beams)")
        print(reference_line(res["reference_ms"]))
    return 0

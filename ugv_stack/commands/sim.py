"""``ugv-stack sim episode``: run one simulator episode and draw it.

Writes ``OUT/episode.png`` (top-down: field, people paths and tracks, trajectory, goal, contact
markers), optionally ``OUT/episode.gif``, and prints a summary (``--json`` for JSON).
Needs the ``sim`` extra (pybullet, gymnasium, matplotlib), imported inside the handler.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg_int
from ugv_stack.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run the farm simulator")
    ssub = p.add_subparsers(dest="sim_cmd", metavar="ACTION", required=True)
    e = ssub.add_parser("episode", help="run one episode and write a top-down picture")
    src = e.add_mutually_exclusive_group()
    src.add_argument("--field", help="field YAML file (default: deploy/fields/demo_field.yaml)")
    src.add_argument("--generated", action="store_true", help="use the procedural field of --seed")
    e.add_argument("--seed", type=nonneg_int, default=0, help="episode (and generated field) seed")
    e.add_argument("--mode", choices=["static", "dynamic"], default="dynamic")
    e.add_argument("--policy", choices=["random", "scripted"], default="scripted")
    e.add_argument("--randomize", action="store_true", help="switch on domain randomisation")
    e.add_argument("--out", default="runs/sim", help="output folder (default runs/sim)")
    e.add_argument("--gif", action="store_true", help="also write an animated episode.gif")
    e.add_argument("--json", action="store_true", help="print the summary as JSON")
    e.set_defaults(func=_episode)


def _episode(a: argparse.Namespace) -> int:
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.fieldgen import generate_field

    if a.generated:
        fm = generate_field(a.seed)
    else:
        fm = load_field(a.field or DEMO_FIELD)
    try:
        from sim.env import FarmNavEnv
        from sim.episode import run_episode
        from sim.randomization import DomainRandomization
        from sim.render import episode_gif, top_down_png
    except ModuleNotFoundError as e:
        raise UserError(f"the simulator needs the 'sim' extra ({e.name} is missing)") from None
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    env = FarmNavEnv(
        mode=a.mode, field=fm, randomize=DomainRandomization() if a.randomize else None
    )
    try:
        res = run_episode(env, a.policy, seed=a.seed)
    except RuntimeError as e:
        raise UserError(str(e)) from None
    finally:
        env.close()
    title = f"{fm.name} | {a.mode} | {a.policy} | seed {a.seed} | {res.outcome}"
    png = top_down_png(
        out / "episode.png",
        fm,
        res.trajectory,
        res.people_tracks,
        res.goal,
        res.global_path,
        res.events,
        title,
    )
    summary = {"field": fm.name, "mode": a.mode, "policy": a.policy, "seed": a.seed}
    summary.update(res.summary())
    summary["png"] = str(png)
    if a.gif:
        summary["gif"] = str(
            episode_gif(
                out / "episode.gif",
                fm,
                res.trajectory,
                res.people_tracks,
                res.goal,
                res.global_path,
            )
        )
    (out / "episode.json").write_text(json.dumps(summary, indent=2) + "\n")
    if a.json:
        print(json.dumps(summary))
    else:
        mp = summary["min_person_dist_m"]
        print(
            f"{fm.name} {a.mode} {a.policy} seed {a.seed}: {res.outcome} after {res.steps} steps "
            f"({res.time_s:.1f} s), path {res.path_length_m:.2f} m, travelled "
            f"{res.travelled_m:.2f} m, min person distance "
            f"{'n/a' if mp is None else f'{mp:.2f} m'}, return {res.episode_return:.1f}; "
            f"wrote {png}"
        )
    return 0

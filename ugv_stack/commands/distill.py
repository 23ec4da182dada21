"""``ugv-stack distill --teacher model.onnx --out runs/NAME``: DAgger into one network."""

from __future__ import annotations

import argparse
import json

from ugv_stack.commands.argtypes import hidden_sizes, nonneg_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "distill",
        help="distil a policy and the conflict gate into one network (DAgger)",
        description="The teacher: an exported policy with the outside-walkway stop rule of "
        "`eval --gate-m`, computed from the observation. The student sees the teacher's "
        "observation plus walkway and walkway-aware conflict entries (layout 5). Writes "
        "OUT/student.pt (export it with `ugv-stack export`), OUT/rounds.csv and OUT/rounds.png. "
        "With --motions the teacher picks, where the path ahead is not clear, the clearest of a "
        "fixed set of motions, and the student also sees the motion entries (layout 6).",
    )
    p.add_argument(
        "--teacher",
        default=None,
        help="ONNX policy without conflict entries (default: the shipped TD3 model, td3_farm.onnx)",
    )
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--gate-m", type=float, default=0.3, help="the rule's stop threshold [m]")
    p.add_argument(
        "--motions",
        action="store_true",
        help="the motion teacher and layout 6 (default: the stop rule and layout 5)",
    )
    p.add_argument(
        "--cap-m",
        type=float,
        default=0.5,
        help="with --motions: clearance [m] beyond which motions count as equally clear",
    )
    p.add_argument(
        "--hidden",
        type=hidden_sizes,
        default=(128, 128),
        help="the student's hidden layer widths, e.g. 256,256 (at least the teacher's)",
    )
    p.add_argument(
        "--stop-weight",
        type=float,
        default=5.0,
        help="loss weight of the steps where the teacher overrides the policy",
    )
    p.add_argument("--episodes", type=int, default=300, help="episodes per round")
    p.add_argument("--rounds", type=int, default=4, help="rounds with the student driving")
    p.add_argument("--epochs", type=int, default=20, help="passes over the data per round")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--field", metavar="FILE", help="one field map (default: generated fields)")
    p.add_argument(
        "--check-command",
        action="store_true",
        help="with --motions: the teacher also acts where the policy's own command, held, is "
        "predicted to come too close to someone (eval --gate-check-command)",
    )
    p.add_argument(
        "--latest-contact",
        action="store_true",
        help="with --check-command: where every motion is predicted to touch someone, the "
        "teacher takes the one that touches latest (eval --gate-latest-contact); the student "
        "sees signed motion entries and their contact times (layout 7)",
    )
    p.add_argument(
        "--people-estimates",
        choices=["model", "tracker"],
        default="model",
        help="the observation's people: 'model' (true walkers with noise) or 'tracker' (the "
        "onboard people tracker on the simulated scans, as on the robot)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(a: argparse.Namespace) -> int:
    import shlex
    import sys
    from pathlib import Path

    from ugv_stack.policy.distill import TEACHER_MODEL, DistillConfig, distill

    cfg = DistillConfig(
        teacher=a.teacher or str(TEACHER_MODEL),
        gate_m=a.gate_m,
        motions=a.motions,
        cap_m=a.cap_m,
        episodes=a.episodes,
        rounds=a.rounds,
        epochs=a.epochs,
        hidden=a.hidden,
        stop_weight=a.stop_weight,
        seed=a.seed,
        workers=a.workers,
        field=a.field,
        people_estimates=a.people_estimates,
        check_command=a.check_command,
        latest_contact=a.latest_contact,
    )
    command = "ugv-stack " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    res = distill(cfg, Path(a.out), command, progress=not (a.no_progress or a.json))
    if a.json:
        print(json.dumps(res))
    else:
        for r in res["rounds"]:
            print(
                f"round {r['round']} ({r['driver']}): success {r['success_rate']:.1%}, person "
                f"contacts {r['person_contact_rate']:.1%}, {r['samples']} samples, loss "
                f"{r['loss']:.4f}"
            )
        print(f"wrote {res['checkpoint']} in {res['wall_s']:.0f} s")
    return 0

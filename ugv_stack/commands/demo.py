"""``ugv-stack demo``: the robot sprays the demo field's diseased plants, in the simulator.

Headless pybullet field (``deploy/fields/demo_field.yaml``) with people walking; the shipped
TD3 policy (ONNX) behind the safety supervisor; the diseased-plant goals of
``deploy/fields/demo_goals.geojson`` (what the ground station sends) visited by priority. The
onboard :class:`~ugv_stack.runtime.Runtime` drives the simulated robot only through
LaserScan / Odometry / Imu / Twist messages (software in the loop); ground truth only scores.

By default the demo runs as the real system does: an onboard process (``ugv-stack run --sim``:
goal queue in SQLite, zenoh link, runtime, simulated robot) and this process as the ground
station, which signs and sends the goals over zenoh (loopback, peer mode, no multicast) and shows
their status and the robot's telemetry as it works. ``--in-process`` runs the runtime here
without the link.

Prints a live progress line and a final table; writes ``OUT/report.json`` and
``OUT/trajectory.png`` (field, path, people's tracks, where the supervisor intervened).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg_int, positive
from ugv_stack.errors import UserError
from ugv_stack.messages import Goal, Pose2D

DEMO_GOALS = Path(__file__).resolve().parents[2] / "deploy" / "fields" / "demo_goals.geojson"
DEMO_START = Pose2D(1.1, 2.0, 0.0)  # the dock: west headland, facing the first lane


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the robot sprays the demo field's diseased plants (simulator, SIL)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--field", help="field YAML (default deploy/fields/demo_field.yaml)")
    p.add_argument("--goals", help="goals JSON/GeoJSON (default deploy/fields/demo_goals.geojson)")
    p.add_argument("--model", help="ONNX policy (default: the shipped td3_farm.onnx)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="simulation seed")
    p.add_argument("--mode", choices=["static", "dynamic"], default="dynamic")
    p.add_argument("--no-supervisor", action="store_true", help="run the raw policy (unsafe)")
    p.add_argument(
        "--gui",
        action="store_true",
        help="show the pybullet window (needs a display; implies --in-process)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--in-process", action="store_true", help="run the runtime in this process, no zenoh link"
    )
    p.add_argument(
        "--timeout",
        type=positive,
        default=600.0,
        help="give up after this many seconds (linked mode; in-process runs to the end)",
    )
    p.set_defaults(func=_run)


def load_goals_file(path: str | Path, fm, now: float | None = None) -> list[Goal]:
    """Validate a goals file against the field: whatever ``ugv-stack ground send --file``
    sends (one goal, a list, {"goals": [...]}, or GeoJSON), with the same defaults."""
    from ugv_stack.commands.ground import load_goal_file
    from ugv_stack.goals.reasons import Reject
    from ugv_stack.goals.schema import GOAL_SCHEMA, goal_items, validate_goal

    p = Path(path)
    doc = load_goal_file(p)  # a one-line UserError for a missing, non-JSON or odd file
    body = doc if isinstance(doc, dict) else {"schema": GOAL_SCHEMA, "goals": doc}
    now = time.time() if now is None else now
    goals = []
    try:
        items = goal_items(body)
    except Reject as r:
        raise UserError(f"{p}: {r}") from None
    for i, it in enumerate(items):
        if isinstance(it, Reject):
            raise UserError(f"{p}: goal {i}: {it}")
        try:
            goals.append(validate_goal(it, fm, now)[0])
        except Reject as r:
            raise UserError(f"{p}: goal {i}: {r}") from None
        first = next(j for j, g in enumerate(goals) if g.goal_id == goals[-1].goal_id)
        if first != len(goals) - 1:  # goal_id is the idempotency key: each goal once
            raise UserError(f"{p}: goal {i}: goal_id {goals[-1].goal_id} repeats goal {first}")
    if not goals:
        raise UserError(f"{p}: no goals")
    # Priority first (higher first), then age, as the onboard queue orders them.
    return sorted(goals, key=lambda g: (-g.priority, g.created_at))


def load_demo_goals(fm) -> list[Goal]:
    return load_goals_file(DEMO_GOALS, fm)


def _progress_line(state: dict) -> str:
    return (
        f"\r[{state['wall']:5.1f}s] goal {state['k']}/{state['n']} {state['crop']:<8} "
        f"sim {state['t']:6.1f}s  to go {state['d']:4.1f} m  safety {state['rule']:<16} "
        f"person {state['pd']:4.1f} m"
    )


def _run(a: argparse.Namespace) -> int:
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    fm = load_field(a.field or DEMO_FIELD)
    goals = load_goals_file(a.goals or DEMO_GOALS, fm)
    OnnxPolicy(a.model or DEFAULT_MODEL)  # a bad model fails here, in one line
    if a.gui and not a.in_process:  # the window belongs to the simulator's process
        print("--gui: running in one process (no zenoh link) to show the window", file=sys.stderr)
        a.in_process = True
    if a.in_process:
        return _run_in_process(a, fm, goals)
    from ugv_stack.commands.demo_link import run_linked

    return run_linked(a, fm, goals)


def _run_in_process(a: argparse.Namespace, fm, goals) -> int:
    from ugv_stack.field import PERSON_RADIUS_M
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    policy = OnnxPolicy(a.model or DEFAULT_MODEL)
    from sim.sil import ROBOT_RADIUS_M, run_mission

    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    index = {g.goal_id: i for i, g in enumerate(goals)}
    tty = sys.stderr.isatty()
    last = [0.0]

    def on_tick(out, ctx):
        truth = ctx["truth"]
        if truth["time"] - last[0] < (0.5 if tty else 10.0):
            return
        last[0] = truth["time"]
        g, pose = ctx["goal"], truth["pose"]
        ppl = truth["people"]
        pd = min(
            (
                math.hypot(px - pose.x, py - pose.y) - PERSON_RADIUS_M - ROBOT_RADIUS_M
                for px, py in ppl
            ),
            default=math.inf,
        )
        line = _progress_line(
            {
                "wall": time.perf_counter() - t0,
                "k": index[g.goal_id] + 1,
                "n": len(goals),
                "crop": g.crop_id,
                "t": truth["time"],
                "d": math.hypot(g.x - pose.x, g.y - pose.y),
                "rule": out.decision.rule if out.decision is not None else "off",
                "pd": pd,
            }
        )
        print(line, end="" if tty else "\n", file=sys.stderr, flush=True)

    res = run_mission(
        fm,
        goals,
        policy,
        start=DEMO_START,
        seed=a.seed,
        mode=a.mode,
        supervisor=not a.no_supervisor,
        on_tick=on_tick,
        gui=a.gui,
    )
    if tty:
        print(file=sys.stderr)
    from ugv_stack.commands.onboard import write_report

    report = write_report(
        out_dir,
        fm,
        res,
        supervisor=not a.no_supervisor,
        mode=a.mode,
        seed=a.seed,
        goals=[(g.x, g.y, g.crop_id) for g in goals],
    )
    report["model"] = str(a.model or DEFAULT_MODEL)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return print_report(report, out_dir, a.json)


def demo_status(report: dict) -> int:
    """The demo's exit status: 1 if it gave up before the goals ended, or touched a plant, or
    touched a person while moving; else 0 (goals that failed with a reason are reported, not
    errors)."""
    unsafe = report["plant_contacts"] or report["person_contacts_while_moving"]
    return 1 if report.get("gave_up") or unsafe else 0


def print_report(report: dict, out_dir: Path, as_json: bool) -> int:
    """The final table of a demo run; returns :func:`demo_status`."""
    if as_json:
        print(json.dumps(report))
        return demo_status(report)
    print(f"{'#':<3}{'crop':<9}{'outcome':<22}{'time [s]':>9}{'path [m]':>10}{'error [m]':>10}")
    for i, g in enumerate(report["goals"], 1):
        print(
            f"{i:<3}{g['crop_id']:<9}{g['outcome']:<22}{g['time_s']:>9.1f}{g['path_m']:>10.2f}{g['final_error_m']:>10.3f}"
        )
    pdm = report["min_person_distance_moving_m"]
    print(
        f"sprayed {report['sprayed']}/{len(report['goals'])}; safety interventions "
        f"{report['safety_interventions']} {report['interventions_by_rule']}; min distance to a "
        f"person while moving {'-' if pdm is None else f'{pdm:.2f} m'}; plant contacts "
        f"{report['plant_contacts']}; person contacts while moving "
        f"{report['person_contacts_while_moving']}; sim {report['sim_time_s']:.0f} s"
        + (f" in {report['wall_s']:.0f} s" if "wall_s" in report else "")
    )
    pe = report.get("pose_error_m")
    if pe:
        print(
            f"position estimate vs truth: mean {pe['mean']:.3f} m, p95 {pe['p95']:.3f} m, "
            f"max {pe['max']:.3f} m"
        )
    print(f"wrote {out_dir / 'report.json'} and {out_dir / 'trajectory.png'}")
    if report.get("gave_up"):
        print("the demo gave up before every goal had ended (--timeout)")
    return demo_status(report)

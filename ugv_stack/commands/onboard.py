"""``ugv-stack run``: the onboard service — goal queue and ground link, runtime, robot bridge.

Goals arrive over zenoh (``ugv_stack.bridge.ground_link``) into the durable SQLite queue; the
service takes them one at a time (priority, then age), drives the robot with the runtime and
writes every status change back to the queue, which the link publishes. A goal that was active
when the process died is resumed at start. A cancel from the ground station stops the goal.

Robot bridges: ``--sim`` (the pybullet farm, software in the loop). The ROS 2 bridge (rmw_zenoh
wire format to turtlebot3_node) is a later issue; without ``--sim`` the command says so.
SIGINT / SIGTERM stop it cleanly; ``--out DIR`` then writes ``report.json`` and
``trajectory.png`` of what the robot did.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg_int
from ugv_stack.errors import UserError
from ugv_stack.messages import Pose2D


def register(sub: argparse._SubParsersAction) -> None:
    from ugv_stack.bridge.zenoh_session import DEFAULT_ENDPOINT, add_session_args

    p = sub.add_parser(
        "run",
        help="the onboard service: ground link, goal queue, runtime, robot bridge",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--robot", default="ugv1", help="robot name (default ugv1)")
    p.add_argument("--field", default=None, help="field map YAML (default: the demo field)")
    p.add_argument("--db", required=True, help="SQLite goal queue file (created if missing)")
    p.add_argument(
        "--key", default=None, help="key file (default ~/.config/ugv-stack/keys/ROBOT.key)"
    )
    p.add_argument("--model", default=None, help="ONNX policy (default: the shipped td3_farm.onnx)")
    p.add_argument("--sim", action="store_true", help="drive the simulated robot (SIL)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="simulation seed")
    p.add_argument("--sim-mode", choices=["static", "dynamic"], default="dynamic")
    p.add_argument("--start", default="1.1,2.0,0.0", help="start pose x,y,yaw [m, m, rad]")
    p.add_argument("--no-supervisor", action="store_true", help="raw policy (benchmarks only)")
    p.add_argument(
        "--realtime", action="store_true", help="pace the simulation at wall-clock speed"
    )
    p.add_argument("--out", default=None, help="write report.json and trajectory.png here on exit")
    p.add_argument(
        "--preempt", action="store_true", help="higher priority pre-empts the active goal"
    )
    add_session_args(p, listen=[DEFAULT_ENDPOINT])
    p.set_defaults(func=_run)


def _parse_start(text: str) -> Pose2D:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--start: expected x,y,yaw, got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise UserError(f"--start: values must be finite, got {text!r}")
    return Pose2D(x, y, yaw)


def _run(a: argparse.Namespace) -> int:
    if not a.sim:
        raise UserError(
            "no robot bridge: the ROS 2 (rmw_zenoh) bridge is not built yet; use --sim to drive "
            "the simulated robot"
        )
    from ugv_stack.bridge.zenoh_session import config_from_args
    from ugv_stack.commands.onboard_link import open_onboard_link
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.goals.signing import default_key_path
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    fm = load_field(a.field or DEMO_FIELD)
    start = _parse_start(a.start)
    if not fm.inside(start.x, start.y):
        raise UserError(f"--start: ({start.x}, {start.y}) lies outside the field")
    from ugv_stack.goals.reasons import Reject
    from ugv_stack.goals.schema import check_reachable
    from ugv_stack.safety.geometry import BURGER_RADIUS_M

    try:  # the robot must fit where it starts: not on a plant, a stone or the fence
        check_reachable(fm, start.x, start.y, BURGER_RADIUS_M)
    except Reject as r:
        raise UserError(f"--start: {r}") from None
    if a.out:  # now, not at shutdown: an unwritable folder must not cost the mission's report
        Path(a.out).mkdir(parents=True, exist_ok=True)
    policy = OnnxPolicy(a.model or DEFAULT_MODEL)
    from sim.sil import SilSession

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = SilSession(
        fm, policy, start=start, seed=a.seed, mode=a.sim_mode, supervisor=not a.no_supervisor
    )
    telemetry = {"pose": None, "speed": 0.0, "goal": None, "safety": "idle"}
    handle = open_onboard_link(
        robot=a.robot,
        field=fm,
        db=a.db,
        key=a.key or default_key_path(a.robot),
        conf=config_from_args(a),
        preempt=a.preempt,
        telemetry_source=lambda: dict(telemetry),
    )
    queue = handle.queue
    print(
        json.dumps({"event": "ready", "robot": a.robot, "base": handle.link.keys.base}), flush=True
    )
    resumed = queue.active()
    try:
        if resumed is not None:
            print(json.dumps({"event": "resume", "goal_id": resumed.goal_id}), flush=True)
            _start_goal(session, queue, resumed)
        while not stop.is_set():
            t_tick = time.perf_counter()
            g = session.goal
            if g is None:
                nxt = queue.next_goal(time.time())
                if nxt is not None:
                    _start_goal(session, queue, nxt)
            else:
                rec = queue.get(g.goal_id)
                if rec is not None and rec.state == "cancelled":
                    session.cancel()
            out, statuses, _ = session.step()
            for st in statuses:
                if st.state != "active":
                    queue.set_state(st.goal_id, st.state, st.reason)
            truth = session.last_truth
            p = out.pose
            telemetry.update(
                pose=None
                if p is None
                else {"x": round(p.x, 3), "y": round(p.y, 3), "yaw": round(p.yaw, 3)},
                speed=round(float(truth["twist"][0]), 3),
                goal=None if session.goal is None else session.goal.goal_id,
                safety="off" if out.decision is None else out.decision.rule,
                sim_time_s=round(truth["time"], 1),
            )
            idle = session.goal is None
            if a.realtime or idle:
                stop.wait(max(0.0, 0.1 - (time.perf_counter() - t_tick)))
    finally:
        counters = handle.link.counters()
        res = session.result()
        points = list(session.goal_points)
        session.close()
        handle.close()
        if a.out:
            write_report(
                Path(a.out),
                fm,
                res,
                supervisor=not a.no_supervisor,
                mode=a.sim_mode,
                seed=a.seed,
                goals=points,
            )
        print(
            json.dumps({"event": "stopped", "goals": len(res.goals), **counters}, default=str),
            flush=True,
        )
        sys.stdout.flush()
    return 0


def _start_goal(session, queue, goal) -> None:
    for st in session.set_goal(goal):
        if st.state == "failed":
            queue.set_state(st.goal_id, "failed", st.reason)


def mission_report(fm, res, *, supervisor: bool, mode: str, seed: int) -> dict:
    """The demo / service report: per goal and overall safety figures."""
    plant = [c for c in res.contacts if c["kind"] == "plant"]
    person_moving = [c for c in res.contacts if c["kind"] == "person" and c["moving"]]
    rules: dict[str, int] = {}
    for e in res.interventions:
        rules[e["rule"]] = rules.get(e["rule"], 0) + 1

    def m(v):
        return None if math.isinf(v) else round(v, 3)

    return {
        "field": fm.name,
        "mode": mode,
        "seed": seed,
        "supervisor": supervisor,
        "goals": [
            {
                "goal_id": g.goal_id,
                "crop_id": g.crop_id,
                "outcome": g.outcome,
                "time_s": round(g.time_s, 1),
                "path_m": round(g.path_m, 2),
                "final_error_m": round(g.final_error_m, 3),
            }
            for g in res.goals
        ],
        "sprayed": sum(g.outcome == "sprayed" for g in res.goals),
        "safety_interventions": len(res.interventions),
        "interventions_by_rule": rules,
        "min_person_distance_moving_m": m(res.min_person_dist_moving_m),
        "min_person_distance_m": m(res.min_person_dist_m),
        "pose_error_m": _error_stats(res.pose_error_m),
        "plant_contacts": len(plant),
        "person_contacts_while_moving": len(person_moving),
        "contacts": res.contacts,
        "sim_time_s": round(res.sim_time_s, 1),
        "wall_s": round(res.wall_s, 1),
    }


def _error_stats(err) -> dict | None:
    """Mean, p95 and max of the runtime's position error against the simulator's truth [m]."""
    import numpy as np

    if err is None or not len(err):
        return None
    return {
        "mean": round(float(np.mean(err)), 4),
        "p95": round(float(np.percentile(err, 95)), 4),
        "max": round(float(np.max(err)), 4),
    }


def write_report(
    out_dir: Path, fm, res, *, supervisor: bool, mode: str, seed: int, goals=None
) -> dict:
    from sim.render import top_down_png

    out_dir.mkdir(parents=True, exist_ok=True)
    report = mission_report(fm, res, supervisor=supervisor, mode=mode, seed=seed)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    markers: dict[str, list] = {}
    for e in res.interventions:
        markers.setdefault(e["rule"], []).append((e["x"], e["y"]))
    events = [(c["x"], c["y"], f"contact:{c['kind']}") for c in res.contacts]
    top_down_png(
        out_dir / "trajectory.png",
        fm,
        trajectory=res.trajectory,
        people_tracks=res.people_tracks if res.people_tracks.size else None,
        events=events,
        markers=markers,
        goals=goals,
        title=f"{fm.name}: {report['sprayed']}/{len(res.goals)} sprayed, "
        f"{len(res.interventions)} safety interventions",
    )
    return report

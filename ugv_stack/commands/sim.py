"""``ugv-stack sim episode``: run one simulator episode and draw it; ``ugv-stack sim ros-robot``:
the simulated TurtleBot3 as a ROS 2 robot on rmw_zenoh (for ``ugv-stack run --ros`` without a
robot).

``sim episode`` writes ``OUT/episode.png`` (top-down: field, people paths and tracks, trajectory, goal, contact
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
    r = ssub.add_parser(
        "ros-robot",
        help="the simulated TurtleBot3 as a ROS 2 robot on rmw_zenoh (for run --ros)",
        description="Runs the pybullet robot in real time and speaks what a Jazzy TurtleBot3 "
        "with rmw_zenoh_cpp speaks: /scan, /odom, /imu out, /cmd_vel in, over zenoh. Stop with "
        "Ctrl-C; prints where the robot really ended.",
    )
    r.add_argument("--field", default=None, help="field YAML (default: the demo field)")
    r.add_argument("--start", default="1.1,2.0,0.0", help="start pose x,y,yaw [m, m, rad]")
    r.add_argument("--mode", choices=["static", "dynamic"], default="static")
    r.add_argument("--seed", type=nonneg_int, default=0)
    r.add_argument("--domain", type=nonneg_int, default=0, help="ROS domain id (default 0)")
    r.add_argument("--cmd-type", choices=["stamped", "plain"], default="stamped")
    r.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, as the robot's router does (default tcp/127.0.0.1:7447)",
    )
    r.set_defaults(func=_ros_robot)


def _ros_robot(a: argparse.Namespace) -> int:
    import signal
    import threading

    from ugv_stack.bridge.rmw_zenoh import CMD_TYPES
    from ugv_stack.bridge.zenoh_session import make_config, open_session
    from ugv_stack.commands.onboard import field_and_start

    fm, start = field_and_start(a)
    from sim.ros_robot import SimRosRobot

    listen = a.listen or ["tcp/127.0.0.1:7447"]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(make_config(mode="peer", listen=listen))
    cmd = CMD_TYPES[a.cmd_type]
    robot = SimRosRobot(
        session, fm, start=start, seed=a.seed, mode=a.mode, domain=a.domain, cmd_type=cmd
    )
    robot.start()
    print(json.dumps({"event": "ready", "listen": listen, "domain": a.domain}), flush=True)
    try:
        while not stop.wait(0.5):
            if robot.error is not None:
                raise UserError(f"the simulated robot stopped: {robot.error}")
    finally:
        truth = robot.truth()
        robot.stop()
        session.close()
        p = truth["pose"]
        print(
            json.dumps(
                {
                    "event": "stopped",
                    "pose": {"x": round(p.x, 3), "y": round(p.y, 3), "yaw": round(p.yaw, 3)},
                    "sim_time_s": round(truth["time"], 1),
                    "commands": robot.commands,
                    "last_command": robot.last_command,
                    "bad_commands": robot.bad_commands,
                    "contacts": [c.kind for c in truth["contacts"]],
                }
            ),
            flush=True,
        )
    return 0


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

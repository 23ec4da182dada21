"""``ugv-stack run``: the onboard service — goal queue and ground link, runtime, robot bridge.

Goals arrive over zenoh (``ugv_stack.bridge.ground_link``) into the durable SQLite queue; the
service takes them one at a time (priority, then age), drives the robot with the runtime and
writes every status change back to the queue, which the link publishes. A goal that was active
when the process died is resumed at start. A cancel from the ground station stops the goal.

Robot bridges: ``--sim`` (the pybullet farm, software in the loop) or ``--ros`` (a ROS 2 Jazzy
robot that runs rmw_zenoh_cpp, reached through its zenoh router with
:mod:`ugv_stack.bridge.rmw_zenoh`: no ROS installation needed on this side). With ``--ros`` the
loop runs in wall-clock time at 10 Hz, publishes a command every tick and a stop when it ends;
``--start`` is the robot's field pose when the service starts (its odometry is anchored there).
SIGINT / SIGTERM stop it cleanly; ``--out DIR`` then writes ``report.json`` (and, with ``--sim``,
``trajectory.png``) of what the robot did.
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

from ugv_stack.commands.argtypes import add_scan_range_arg, nonneg_int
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
    p.add_argument(
        "--ros", action="store_true", help="drive a ROS 2 robot over rmw_zenoh (its zenoh router)"
    )
    g = p.add_argument_group("ROS 2 robot (--ros)")
    g.add_argument(
        "--ros-connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"the robot's zenoh router, repeatable (default {ROS_ROUTER})",
    )
    g.add_argument(
        "--domain",
        type=nonneg_int,
        default=None,
        help="ROS domain id (default: $ROS_DOMAIN_ID, else 0)",
    )
    g.add_argument("--namespace", default="", help="the robot's ROS namespace (default none)")
    g.add_argument(
        "--ros-config",
        default=None,
        metavar="FILE",
        help="zenoh JSON5 config for the robot's session (TLS, access control); "
        "--ros-connect endpoints override its own",
    )
    g.add_argument(
        "--record",
        default=None,
        metavar="BAG",
        help="record what the robot sent and received into a new rosbag2 folder (MCAP)",
    )
    g.add_argument(
        "--cmd-type",
        choices=["stamped", "plain"],
        default="stamped",
        help="/cmd_vel as TwistStamped (Jazzy's turtlebot3 bringup, default) or Twist",
    )
    p.add_argument("--seed", type=nonneg_int, default=0, help="simulation seed")
    p.add_argument("--sim-mode", choices=["static", "dynamic"], default="dynamic")
    p.add_argument(
        "--start",
        default="1.1,2.0,0.0",
        help="start pose x,y,yaw [m, m, rad]; with --ros, 'resume' takes back the anchor the "
        "service saved in --db before it stopped (a restart under a running robot)",
    )
    p.add_argument("--no-supervisor", action="store_true", help="raw policy (benchmarks only)")
    add_scan_range_arg(p)
    p.add_argument(
        "--realtime", action="store_true", help="pace the simulation at wall-clock speed"
    )
    p.add_argument("--out", default=None, help="write report.json and trajectory.png here on exit")
    p.add_argument(
        "--preempt", action="store_true", help="higher priority pre-empts the active goal"
    )
    add_session_args(p, listen=[DEFAULT_ENDPOINT])
    p.set_defaults(func=_run)


ROS_ROUTER = "tcp/127.0.0.1:7447"  # rmw_zenohd's default listener on the robot
ROUTER_RETRY_S = 1.0  # between attempts to reach the robot's router [s]
NOT_READY_WARN_S = 5.0  # say why goals wait once the robot has not been ready this long [s]
MAX_STAMP_LAG_S = 0.2  # a larger lag between the robot's stamps and this clock gets a warning
CONTROL_PERIOD_S = 0.1  # the runtime's tick [s]
ANCHOR_SAVE_S = 1.0  # map -> odom is saved in the queue this often (for --start resume) [s]


def field_and_start(a: argparse.Namespace):
    """(field map, start pose) from ``--field`` and ``--start``: one-line errors for a start
    outside the field or where the robot does not fit (on a plant, a stone or the fence)."""
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.goals.reasons import Reject
    from ugv_stack.goals.schema import check_reachable
    from ugv_stack.safety.geometry import BURGER_RADIUS_M

    fm = load_field(a.field or DEMO_FIELD)
    start = _parse_start(a.start)
    if not fm.inside(start.x, start.y):
        raise UserError(f"--start: ({start.x}, {start.y}) lies outside the field")
    try:
        check_reachable(fm, start.x, start.y, BURGER_RADIUS_M)
    except Reject as r:
        raise UserError(f"--start: {r}") from None
    return fm, start


def runtime_config(scan_range_m: float | None = None, **settings):
    """``RuntimeConfig(**settings)`` with ``--scan-range-m`` applied (None: the default range);
    shared by ``run`` and ``bench sil``."""
    from ugv_stack.runtime import RuntimeConfig

    if scan_range_m is not None:
        settings["scan_max_range_m"] = float(scan_range_m)
    return RuntimeConfig(**settings)


def check_scan_range(policy, config, hint: str = "--scan-range-m 8") -> None:
    """The runtime's refusal of a model that sees people beyond ``config``'s scan range, as a
    one-line error naming ``--scan-range-m``, before anything opens."""
    from ugv_stack.policy.observation import DEFAULT_LAYOUT
    from ugv_stack.runtime import scan_range_problem

    problem = scan_range_problem(getattr(policy, "layout", DEFAULT_LAYOUT), config.scan_max_range_m)
    if problem:
        raise UserError(f"--scan-range-m: {problem} (an LDS-02 reaches 8 m: {hint})")


def _parse_start(text: str) -> Pose2D:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--start: expected x,y,yaw, got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise UserError(f"--start: values must be finite, got {text!r}")
    return Pose2D(x, y, yaw)


_LOCAL = {"127.0.0.1", "localhost", "0.0.0.0", "[::]", "[::1]", "::1", "::"}


def _host_port(endpoint: str) -> tuple[str, str] | None:
    """(host, port) of ``tcp/HOST:PORT[?meta]``; any local or wildcard address is "local"."""
    addr = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
    if ":" not in addr:
        return None
    host, port = addr.rsplit(":", 1)
    return ("local" if host in _LOCAL else host, port)


def _ros_endpoints(a: argparse.Namespace) -> list[str]:
    """The ROS router endpoints; refuses a ground-link listener on the router's address."""
    ros = a.ros_connect or [ROS_ROUTER]
    listen = a.listen if a.listen is not None else a._default_listen
    mine = {_host_port(e) for e in listen} - {None}
    for e in ros:
        hp = _host_port(e)
        if hp is not None and (hp in mine or (hp[0] == "local" and ("local", hp[1]) in mine)):
            raise UserError(
                f"the ground link would listen on port {hp[1]}, the ROS router's (--ros-connect "
                f"{e}); give it another, e.g. --listen tcp/0.0.0.0:7448"
            )
    return ros


def namespace_arg(namespace: str) -> str:
    """``--namespace`` checked (ROS name rules): a one-line error before anything opens."""
    from ugv_stack.bridge.rmw_zenoh import check_namespace

    try:
        return check_namespace(namespace)
    except ValueError as e:
        raise UserError(f"--namespace: {e}") from None


def ros_domain(domain: int | None) -> int:
    """``--domain``, else ``$ROS_DOMAIN_ID``, else 0."""
    import os

    if domain is not None:
        return domain
    env = os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    if not env.isdigit():
        raise UserError(f"ROS_DOMAIN_ID: expected a number, got {env!r}")
    return int(env)


def connect_router(a: argparse.Namespace, endpoints: list[str], stop: threading.Event):
    """A client session to the robot's zenoh router (``--ros-config`` if given, its endpoints
    overridden by ``--ros-connect``), waiting for the router while it is not up yet (boot
    order) and saying so once; None when ``stop`` is set first. A bad config file is an error
    at once, not a wait for a router that never answers."""
    from ugv_stack.bridge.zenoh_session import make_config, open_session

    def conf():
        if a.ros_config is not None:
            return make_config(config_file=a.ros_config, connect=a.ros_connect or ())
        return make_config(mode="client", connect=endpoints, listen=[])

    conf()
    waited = False
    while True:
        try:
            session = open_session(conf())
            break
        except UserError as e:
            if stop.is_set():
                return None
            if not waited:
                waited = True
                print(
                    f"ugv-stack: waiting for the robot's router: {e}", file=sys.stderr, flush=True
                )
            stop.wait(ROUTER_RETRY_S)
    if waited:
        print("ugv-stack: connected to the robot's router", file=sys.stderr, flush=True)
    return session


GRAPH_CHECK_S = 2.0  # the ROS graph is looked at this often [s] ...
GRAPH_WAIT_S = 30.0  # ... and "nobody subscribes" is said once it lasted this long [s]


def check_cmd_subscribers_later(
    session, domain: int, topic: str, msgtype: str, stop: threading.Event, report=None
) -> None:
    """On a thread: warn on stderr (and through ``report``, as a ``warning`` JSON line) when
    no base subscribes to ``topic`` as ``msgtype`` in the ROS graph, the commands going to
    nobody: at once when the base subscribes with another type (a wrong --cmd-type), after
    GRAPH_WAIT_S when nobody subscribes (the base not up, a wrong --namespace or --domain).
    It keeps looking every GRAPH_CHECK_S and says so (a ``note``) once the base reads it."""
    from ugv_stack.bridge.rmw_zenoh import cmd_subscription_problem

    def say(kind: str, text: str) -> None:
        if stop.is_set():  # nothing after the process's last words
            return
        if report is not None:
            report(kind, reason=text)
        try:
            print(f"ugv-stack: {kind}: {text}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass

    def check() -> None:
        waited, said = 0.0, ""
        while not stop.wait(GRAPH_CHECK_S):
            waited += GRAPH_CHECK_S
            try:
                problem = cmd_subscription_problem(session, domain, topic, msgtype)
            except Exception:  # noqa: BLE001 - a closing session: nothing to say
                return
            if not problem:
                if said:  # the base came up (or was fixed) after the warning
                    say("note", f"{topic} is now read as {msgtype}")
                return
            if problem.startswith("no subscriber") and waited < GRAPH_WAIT_S:
                continue
            if problem != said:
                said = problem
                say("warning", problem)

    threading.Thread(target=check, name="ros-graph-check", daemon=True).start()


def _open_ros(a: argparse.Namespace, stop: threading.Event):
    """(zenoh session, bridge) to the ROS 2 robot, once its router answers; (None, None) when
    ``stop`` is set before it does."""

    from ugv_stack.bridge.rmw_zenoh import CMD_TYPES, RmwZenohBridge, TopicSpec

    domain = ros_domain(a.domain)
    cmd_type = CMD_TYPES[a.cmd_type]
    # The port check reads --ros-connect; a --ros-config file names its own endpoints.
    session = connect_router(a, _ros_endpoints(a) if a.ros_config is None else [], stop)
    if session is None:
        return None, None
    recorder = None
    try:
        if a.record:  # after the session opened: a failed start leaves no half-written bag
            from ugv_stack.bridge.rosbag import BagRecorder

            recorder = BagRecorder(a.record)
        bridge = RmwZenohBridge(
            session,
            domain=domain,
            namespace=a.namespace,
            cmd=TopicSpec("/cmd_vel", cmd_type),
            tap=recorder,
        )
    except BaseException:
        session.close()
        if recorder is not None:
            recorder.close()
        raise
    bridge.recorder = recorder
    if recorder is not None:  # each topic's QoS, as rosbag2 records it (before the first poll)
        from ugv_stack.bridge.rmw_zenoh import EVENT_TOPIC, QOS_DEFAULT_10, qos_profile

        for spec in (*bridge.topics, bridge.cmd):
            recorder.qos[spec.name] = qos_profile(spec.qos)
        recorder.qos[EVENT_TOPIC] = qos_profile(QOS_DEFAULT_10)
    return session, bridge


def _run(a: argparse.Namespace) -> int:
    if a.sim == a.ros:
        raise UserError(
            "choose the robot: --sim (the simulated robot) or --ros (a ROS 2 robot over "
            "rmw_zenoh)" + ("" if not a.sim else "; not both")
        )
    if a.sim:
        given = [
            flag
            for flag, v in (
                ("--ros-connect", a.ros_connect),
                ("--domain", a.domain is not None),  # 0 is a domain too
                ("--namespace", a.namespace),
                ("--ros-config", a.ros_config),
                ("--record", a.record),
                ("--cmd-type", a.cmd_type != "stamped"),
            )
            if v
        ]
        if given:
            raise UserError(f"{', '.join(given)}: only with --ros (this run drives --sim)")
    from ugv_stack.bridge.zenoh_session import config_from_args
    from ugv_stack.commands.onboard_link import open_onboard_link
    from ugv_stack.field import DEMO_FIELD
    from ugv_stack.goals.signing import default_key_path
    from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy

    resume = a.start == "resume"
    if resume and not a.ros:
        raise UserError("--start resume: only with --ros (the simulated robot starts anew)")
    if resume:  # the saved anchor decides, once the queue is open
        from ugv_stack.field import load_field

        fm, start = load_field(a.field or DEMO_FIELD), None
    else:
        fm, start = field_and_start(a)
    if a.out:  # now, not at shutdown: an unwritable folder must not cost the mission's report
        Path(a.out).mkdir(parents=True, exist_ok=True)
    policy = OnnxPolicy(a.model or DEFAULT_MODEL)
    config = runtime_config(a.scan_range_m)
    check_scan_range(policy, config)
    if a.ros:  # before anything opens: these are one-line errors, with no work started
        if a.ros_config is None:
            _ros_endpoints(a)
        namespace_arg(a.namespace)
        if a.record and Path(a.record).exists():
            raise UserError(f"--record: {a.record}: already exists (a rosbag2 needs a new folder)")

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    telemetry = {"pose": None, "speed": 0.0, "goal": None, "safety": "idle"}
    # The goal link first: goals are accepted and stored while the robot is not there yet.
    handle = open_onboard_link(
        robot=a.robot,
        field=fm,
        db=a.db,
        key=a.key or default_key_path(a.robot),
        conf=config_from_args(a),
        preempt=a.preempt,
        telemetry_source=lambda: dict(telemetry),
    )
    resume_anchor = None
    anchors = None
    if a.ros:
        from ugv_stack.bridge.resume import AnchorStore, field_fingerprint

        anchors = AnchorStore(a.db)  # its own connection and thread: the loop never waits on it
        fingerprint = field_fingerprint(fm)
    if resume:
        from ugv_stack.perception.localise import compose

        saved = anchors.load()
        why = ""
        if saved is None:
            why = f"{a.db} holds no saved anchor (no service has driven a ROS robot from it)"
        elif (saved.robot, saved.namespace, saved.field) != (a.robot, a.namespace, fingerprint):
            why = (
                f"the anchor in {a.db} was saved for robot {saved.robot!r}"
                + (f" in namespace {saved.namespace!r}" if saved.namespace else "")
                + (" on another field map" if saved.field != fingerprint else "")
            )
        if not why:
            start = compose(saved.map_from_odom, saved.odom)  # where it puts the robot
            if not fm.inside(start.x, start.y):
                why = f"the saved anchor puts the robot outside the field ({start.x:.2f}, {start.y:.2f})"
        if why:
            anchors.close()
            handle.close()
            raise UserError(f"--start resume: {why}; give --start x,y,yaw")
        resume_anchor = saved
    print(
        json.dumps({"event": "ready", "robot": a.robot, "base": handle.link.keys.base}), flush=True
    )
    ros_session = bridge = None
    try:
        if a.ros:
            from ugv_stack.bridge.ros_robot import RosSession

            ros_session, bridge = _open_ros(a, stop)
            if bridge is None:  # stopped while waiting for the robot
                counters = handle.link.counters()
                anchors.close()
                handle.close()
                print(json.dumps({"event": "stopped", "goals": 0, **counters}), flush=True)
                return 0
            session = RosSession(
                fm,
                policy,
                bridge,
                start=start,
                supervisor=not a.no_supervisor,
                resume=resume_anchor,
                config=config,
            )
            session.note_session(a.field or DEMO_FIELD, a.model or DEFAULT_MODEL)
        else:
            from sim.sil import SilSession

            session = SilSession(
                fm,
                policy,
                start=start,
                seed=a.seed,
                mode=a.sim_mode,
                supervisor=not a.no_supervisor,
                config=config,
            )
    except BaseException:
        if bridge is not None:
            _close_robot(None, bridge, ros_session)  # the recording too
        if anchors is not None:
            anchors.close()
        handle.close()
        raise
    queue = handle.queue
    resumed = queue.active()
    warned_lag = warned_tap = warned_wait = graph_checked = warned_anchor = False
    anchor_saved_at = -math.inf
    waiting_since: float | None = None
    try:
        while not stop.is_set():
            t_tick = time.perf_counter()
            g = session.goal
            # A goal starts only once the robot's state is known (on ROS: the first odometry
            # has anchored the map, and odometry is fresh); until then it stays as it is in the
            # queue: active (to resume) or queued.
            if not session.ready():
                if waiting_since is None:
                    waiting_since = time.monotonic()
                elif not warned_wait and time.monotonic() - waiting_since > NOT_READY_WARN_S:
                    warned_wait = True
                    print(
                        f"ugv-stack: goals wait: {session.not_ready_reason()}",
                        file=sys.stderr,
                        flush=True,
                    )
            else:
                waiting_since = None
            if resumed is not None and session.ready():
                rec = queue.get(resumed.goal_id)  # cancelled while the robot was not ready?
                if rec is not None and rec.state == "active":
                    print(json.dumps({"event": "resume", "goal_id": resumed.goal_id}), flush=True)
                    _start_goal(session, queue, resumed)
                resumed = None
            elif g is None and resumed is None and session.ready():
                nxt = queue.next_goal(time.time())
                if nxt is not None:
                    _start_goal(session, queue, nxt)
            elif g is not None:
                rec = queue.get(g.goal_id)
                if rec is not None and rec.state == "cancelled":
                    session.cancel()
            out, statuses, _ = session.step()
            for st in statuses:
                if st.state != "active":
                    queue.set_state(st.goal_id, st.state, st.reason)
            p = out.pose
            telemetry.update(
                pose=None
                if p is None
                else {"x": round(p.x, 3), "y": round(p.y, 3), "yaw": round(p.yaw, 3)},
                goal=None if session.goal is None else session.goal.goal_id,
                safety="off" if out.decision is None else out.decision.rule,
            )
            if a.ros:
                if time.monotonic() - anchor_saved_at >= ANCHOR_SAVE_S:  # for --start resume
                    anchor_saved_at = time.monotonic()
                    _offer_anchor(anchors, session, bridge, a, fingerprint)
                if anchors.error and not warned_anchor:
                    warned_anchor = True
                    print(
                        f"ugv-stack: error: the anchor for --start resume is not saved "
                        f"({anchors.error}); the robot goes on",
                        file=sys.stderr,
                        flush=True,
                    )
                up = session.anchored or session.resume_refused  # the robot is up (odometry):
                if up and not graph_checked:  # is /cmd_vel read?
                    graph_checked = True
                    c = bridge.cmd
                    check_cmd_subscribers_later(
                        bridge.session, bridge.domain, c.name, c.msgtype, stop
                    )
                st = session.runtime.last_state
                telemetry["speed"] = None if st is None else round(st.v, 3)
                if bridge.tap_error and not warned_tap:
                    warned_tap = True
                    print(
                        f"ugv-stack: error: recording stopped ({bridge.tap_error}); the robot "
                        "goes on",
                        file=sys.stderr,
                        flush=True,
                    )
                lag = bridge.stamp_lag_s()
                if lag is not None and abs(lag) > MAX_STAMP_LAG_S and not warned_lag:
                    warned_lag = True
                    print(
                        f"ugv-stack: warning: the robot's stamps arrive {lag:+.2f} s from this "
                        "clock; sync the clocks (chrony) or run on the robot's computer: the "
                        "watchdogs stop the robot when odometry looks older than 0.3 s",
                        file=sys.stderr,
                        flush=True,
                    )
            else:
                truth = session.last_truth
                telemetry["speed"] = round(float(truth["twist"][0]), 3)
                telemetry["sim_time_s"] = round(truth["time"], 1)
            idle = session.goal is None
            if a.ros or a.realtime or idle:
                stop.wait(max(0.0, CONTROL_PERIOD_S - (time.perf_counter() - t_tick)))
    finally:
        if bridge is not None:
            _stop_ros(session, bridge)  # first: whatever went wrong, the robot gets its stops
        counters = handle.link.counters()
        res = session.result()
        points = list(session.goal_points)
        if anchors is not None:  # the last anchor, then the store
            if bridge is not None:
                _offer_anchor(anchors, session, bridge, a, fingerprint)
            anchors.close()
        _close_robot(session, bridge, ros_session)
        extra = {}
        if bridge is not None:
            extra["ros"] = _ros_counters(bridge)
            lag = bridge.stamp_lag_s()
            extra["ros"]["stamp_lag_s"] = None if lag is None else round(lag, 4)
            if bridge.recorder is not None:
                extra["ros"]["recorded"] = {
                    "bag": str(a.record),
                    "samples": bridge.recorder.written,
                    "dropped": bridge.recorder.dropped,
                }
        try:  # the report before the link closes: a link that hangs on close costs no report
            if a.out and a.ros:
                write_ros_report(Path(a.out), fm, res, extra["ros"], supervisor=not a.no_supervisor)
            elif a.out:
                write_report(
                    Path(a.out),
                    fm,
                    res,
                    supervisor=not a.no_supervisor,
                    mode=a.sim_mode,
                    seed=a.seed,
                    goals=points,
                )
        finally:
            handle.close()
        print(
            json.dumps(
                {"event": "stopped", "goals": len(res.goals), **counters, **extra}, default=str
            ),
            flush=True,
        )
        sys.stdout.flush()
    return 0


def _ros_counters(bridge) -> dict:
    c = bridge.counters
    out = {
        "received": dict(c.received),
        "malformed": dict(c.malformed),
        "lost": dict(c.lost),
        "dropped": c.dropped,
        "published": c.published,
    }
    if c.tap_errors:
        out["recording_error"] = bridge.tap_error
    return out


def _stop_ros(session, bridge) -> None:
    """Stop a ROS robot: the end mark in the recording (the tap never raises), then three stop
    commands (a base may hold the last /cmd_vel it got), each tried on its own; never raises."""
    from ugv_stack.messages import Twist

    try:
        session.shutdown()
    except Exception:  # noqa: BLE001 - the recording's end mark is not worth a stop command
        pass
    for _ in range(3):
        try:
            bridge.send(Twist(0.0, 0.0, time.time()))
        except Exception as e:  # noqa: BLE001 - keep trying the others
            print(f"ugv-stack: error: stop command not sent: {e}", file=sys.stderr, flush=True)


def _offer_anchor(anchors, session, bridge, a: argparse.Namespace, fingerprint: str) -> None:
    """Hand the current ``map -> odom`` to the anchor store, once the session is ready (the
    scans matched the map there: an anchor that never matched is not worth resuming) and the
    /odom publisher is known."""
    from ugv_stack.bridge.resume import SavedAnchor

    odom_pose, pub = session.runtime.ekf.pose(), bridge.publisher("nav_msgs/msg/Odometry")
    if not session.ready() or odom_pose is None or pub is None:
        return
    anchors.offer(
        SavedAnchor(
            session.runtime.map_from_odom,
            odom_pose,
            pub[0],
            pub[1],
            a.robot,
            a.namespace,
            fingerprint,
            time.time(),
        )
    )


def _close_robot(session, bridge, ros_session) -> None:
    """Let go of the robot: the simulator, or the bridge, its zenoh session and the recording
    (what arrived after the last tick is flushed into it first)."""
    if bridge is None:
        session.close()
        return
    try:
        bridge.close()
        ros_session.close()
        bridge.poll()
    finally:
        if bridge.recorder is not None:
            try:
                bridge.recorder.close()
            except Exception as e:  # noqa: BLE001 - a full disk: say so, keep shutting down
                print(f"ugv-stack: error: the recording did not close: {e}", file=sys.stderr)


def write_ros_report(out_dir: Path, fm, res, ros: dict, *, supervisor: bool) -> dict:
    """``report.json`` of a ROS session: per goal and overall, from the robot's own estimates
    (no ground truth: no contact or true-distance figures)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {
        "field": fm.name,
        "robot": "ros",
        "supervisor": supervisor,
        **_goals_and_interventions(res),
        "estimated_path": [[round(x, 3), round(y, 3)] for x, y in res.trajectory[::10]],
        "ticks": res.ticks,
        "wall_s": round(res.wall_s, 1),
        "ros": ros,
    }
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def _start_goal(session, queue, goal) -> None:
    for st in session.set_goal(goal):
        if st.state == "failed":
            queue.set_state(st.goal_id, "failed", st.reason)


def _goals_and_interventions(res) -> dict:
    """Per-goal rows, sprayed count and interventions by rule, for either report."""
    rules: dict[str, int] = {}
    for e in res.interventions:
        rules[e["rule"]] = rules.get(e["rule"], 0) + 1
    return {
        "goals": [
            {
                "goal_id": g.goal_id,
                "crop_id": g.crop_id,
                "outcome": g.outcome,
                "time_s": round(g.time_s, 1),
                "path_m": round(g.path_m, 2),
                "final_error_m": None if math.isnan(g.final_error_m) else round(g.final_error_m, 3),
            }
            for g in res.goals
        ],
        "sprayed": sum(g.outcome == "sprayed" for g in res.goals),
        "safety_interventions": len(res.interventions),
        "interventions_by_rule": rules,
    }


def mission_report(fm, res, *, supervisor: bool, mode: str, seed: int) -> dict:
    """The demo / service report: per goal and overall safety figures."""
    plant = [c for c in res.contacts if c["kind"] == "plant"]
    person_moving = [c for c in res.contacts if c["kind"] == "person" and c["moving"]]

    def m(v):
        return None if math.isinf(v) else round(v, 3)

    return {
        "field": fm.name,
        "mode": mode,
        "seed": seed,
        "supervisor": supervisor,
        **_goals_and_interventions(res),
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

"""Replay a session recorded by ``ugv-stack run --ros --record BAG`` through the runtime, tick for tick.

The recording (:class:`~ugv_stack.bridge.rosbag.BagRecorder` behind the rmw_zenoh bridge's tap)
holds, in the control loop's order: the samples each tick took in (CDR as received), the command
each tick sent (TwistStamped, stamped with the tick's time), and the session's events on
``/ugv_stack/events`` (the field, model and runtime configuration with their SHA-256, the
``map -> odom`` anchor, every change of goal with the time used, the shutdown). :func:`replay_bag` feeds the same messages to a fresh runtime in the same grouping and
ticks it at the recorded times, so the same code and model must give the same commands: a
recording from the robot becomes a regression test (hardware-in-the-loop replay). A different
model or configuration gives the commands it would have sent, next to the recorded ones.

Exact only for TwistStamped commands (a plain Twist carries no tick time: the send time is used,
a few milliseconds late), and as long as no tick overran the supervisor's loop budget on either
side (its watchdog reads the measured loop time).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from ugv_stack.bridge.rmw_zenoh import EVENT_TOPIC, RosCodec
from ugv_stack.errors import UserError
from ugv_stack.field import FieldMap
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.runtime import Runtime, RuntimeConfig

CMD_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist")
SENSOR_TYPES = ("sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry", "sensor_msgs/msg/Imu")


@dataclass
class ReplayResult:
    """Recorded and replayed command of every tick, and how far apart they are."""

    ticks: int = 0
    recorded: list[tuple[float, float, float]] = field(default_factory=list)  # (t, v, w)
    replayed: list[tuple[float, float, float]] = field(default_factory=list)
    statuses: list[tuple[str, str, str]] = field(default_factory=list)  # (goal_id, state, reason)
    skipped: int = 0  # samples that did not decode
    max_dv: float = 0.0  # [m/s]
    max_dw: float = 0.0  # [rad/s]
    differing_ticks: int = 0  # |dv| or |dw| above 1e-9
    mismatch: list[str] = field(default_factory=list)  # "field" / "model": not the recorded one


def _config_from(recorded: dict) -> RuntimeConfig:
    """The RuntimeConfig a session recorded (JSON lists back to tuples; unknown keys dropped)."""
    defaults = RuntimeConfig()
    kw = {}
    if "recovery_creep_mps" not in recorded:  # recorded before the creep phase existed
        kw["recovery_creep_mps"] = 0.0
    for f in fields(RuntimeConfig):
        if f.name in recorded:
            v = recorded[f.name]
            kw[f.name] = tuple(v) if isinstance(getattr(defaults, f.name), tuple) else v
    return RuntimeConfig(**kw)


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def session_event(field_path, model_path, start: Pose2D, config: RuntimeConfig) -> dict:
    """The ``session`` event a recording starts with: what :func:`replay_bag` needs to run the
    session again (the field and the model, with their SHA-256, the start and the runtime's
    configuration)."""
    return {
        "event": "session",
        "field": str(field_path),
        "field_sha256": _sha256(field_path),
        "model": str(model_path),
        "model_sha256": _sha256(model_path),
        "start": [start.x, start.y, start.yaw],
        "config": asdict(config),
    }


def _rows(statuses) -> list[tuple[str, str, str]]:
    return [(s.goal_id, s.state, s.reason or "") for s in statuses]


def replay_bag(
    path: str | Path,
    fm: FieldMap,
    policy,
    *,
    config: RuntimeConfig | None = None,
    cmd_topic: str | None = None,
    field_path: str | Path | None = None,
    model_path: str | Path | None = None,
) -> ReplayResult:
    """Run the recording at ``path`` through a new runtime (``policy``, ``fm``).

    The runtime's configuration is the one the session recorded (its ``session`` event), unless
    ``config`` is given. ``field_path`` / ``model_path``: the files ``fm`` and ``policy`` came
    from, compared with the recorded ones (``ReplayResult.mismatch`` says which differ)."""
    from rosbags.highlevel import AnyReader

    from ugv_stack.bridge.rosbag import _detail, _typestore

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: recording not found")
    codec = RosCodec()
    rt: Runtime | None = None
    res = ReplayResult()

    def runtime() -> Runtime:
        nonlocal rt
        if rt is None:
            rt = Runtime(policy, fm, config or RuntimeConfig())
        return rt

    pending: list = []  # the samples of the tick in progress
    done = False
    try:
        with AnyReader([p], default_typestore=_typestore("jazzy")) as reader:
            cmds = [c for c in reader.connections if c.msgtype in CMD_TYPES]
            if cmd_topic is not None:
                cmds = [c for c in cmds if c.topic == cmd_topic]
            if len(cmds) != 1:
                raise UserError(
                    f"{p}: expected one command topic, found "
                    f"{sorted(c.topic for c in cmds) or 'none'} (give --cmd-topic)"
                )
            cmd_conn = cmds[0]
            if not any(c.topic == EVENT_TOPIC for c in reader.connections):
                raise UserError(
                    f"{p}: no {EVENT_TOPIC} topic: not a recording of `ugv-stack run --record`"
                )
            for conn, t_ns, raw in reader.messages():
                if done:
                    break
                if conn.topic == EVENT_TOPIC:
                    ev = json.loads(reader.deserialize(raw, conn.msgtype).data)
                    if ev.get("event") == "session" and rt is None:
                        if config is None:
                            rt = Runtime(policy, fm, _config_from(ev.get("config", {})))
                        for what, given in (("field", field_path), ("model", model_path)):
                            if given is not None and _sha256(given) != ev.get(f"{what}_sha256"):
                                res.mismatch.append(what)
                        continue
                    done = _apply_event(runtime(), ev, res)
                elif conn.id == cmd_conn.id:
                    # TwistStamped: the tick's time is its stamp; Twist: the send time.
                    cmd = codec.decode(conn.msgtype, bytes(raw), t_ns * 1e-9)
                    now = cmd.stamp
                    r = runtime()
                    for msg in pending:
                        r.handle(msg)
                    pending.clear()
                    out = r.tick(now)
                    res.ticks += 1
                    res.recorded.append((now, cmd.v, cmd.w))
                    res.replayed.append((now, out.cmd.v, out.cmd.w))
                    res.statuses += _rows(out.statuses)
                elif conn.msgtype in SENSOR_TYPES:
                    try:
                        pending.append(codec.decode(conn.msgtype, bytes(raw), t_ns * 1e-9))
                    except Exception:  # noqa: BLE001 - counted as the live bridge counts it
                        res.skipped += 1
    except UserError:
        raise
    except Exception as e:  # noqa: BLE001 - rosbags raises several types for bad bags
        raise UserError(f"{p}: not a readable recording ({_detail(e)})") from None
    for (_, v0, w0), (_, v1, w1) in zip(res.recorded, res.replayed, strict=True):
        dv, dw = abs(v1 - v0), abs(w1 - w0)
        res.max_dv, res.max_dw = max(res.max_dv, dv), max(res.max_dw, dw)
        res.differing_ticks += dv > 1e-9 or dw > 1e-9
    return res


def _apply_event(rt: Runtime, ev: dict, res: ReplayResult) -> bool:
    """Apply one session event to ``rt``; True at the shutdown (what follows are stop commands)."""
    kind = ev.get("event")
    if kind == "anchor":
        x, y, yaw = (float(v) for v in ev["map_from_odom"])
        rt.map_from_odom = Pose2D(x, y, yaw)
    elif kind == "goal":
        g = ev.get("goal")
        res.statuses += _rows(rt.set_goal(None if g is None else Goal(**g), float(ev["now"])))
    elif kind == "cancel":
        res.statuses += _rows(rt.cancel(str(ev["goal_id"]), float(ev["now"])))
    elif kind == "shutdown":
        return True
    return False


def summary(res: ReplayResult) -> dict:
    """The figures of a replay, for ``--json`` and the tests."""
    return {
        "ticks": res.ticks,
        "differing_ticks": res.differing_ticks,
        "max_dv_mps": res.max_dv,
        "max_dw_radps": res.max_dw,
        "skipped_samples": res.skipped,
        "statuses": [list(s) for s in res.statuses if s[1] != "active"],
        "identical": res.differing_ticks == 0 and res.ticks > 0,
        "not_as_recorded": list(res.mismatch),
        "finite": all(math.isfinite(v) and math.isfinite(w) for _, v, w in res.replayed),
    }

"""``ugv-stack ground send|cancel|watch|history|keygen``: the ground station's goal sender.

Default session: a zenoh peer connecting to tcp/127.0.0.1:7447 with multicast scouting off (the
embedded demo, no router); ``--connect tcp/HOST:7447`` and ``--config FILE`` for a deployment.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from pathlib import Path

from ugv_stack.commands.argtypes import finite, nonneg_int, positive
from ugv_stack.errors import UserError

GOAL_NS = uuid.UUID("6f1d3c2e-8a43-5b7e-9a51-3f0c6d9e2b10")  # uuid5 namespace for file goals


def _common(p: argparse.ArgumentParser, *, key: bool = True) -> None:
    from ugv_stack.bridge.keys import DEFAULT_PREFIX
    from ugv_stack.bridge.zenoh_session import DEFAULT_ENDPOINT, add_session_args

    p.add_argument("--robot", default="ugv1", help="robot name (default ugv1)")
    p.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key prefix (default {DEFAULT_PREFIX})"
    )
    if key:
        p.add_argument(
            "--key", default=None, help="key file (default ~/.config/ugv-stack/keys/ROBOT.key)"
        )
    p.add_argument("--timeout", type=positive, default=5.0, metavar="S", help="reply timeout [s]")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    add_session_args(p, connect=[DEFAULT_ENDPOINT])


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ground", help="ground station: send goals, cancel, watch status")
    gsub = p.add_subparsers(dest="ground_cmd", metavar="ACTION", required=True)

    s = gsub.add_parser("send", help="send goals (one from flags, or a JSON / GeoJSON file)")
    s.add_argument("--x", type=finite, help="spray point x [m], field frame")
    s.add_argument("--y", type=finite, help="spray point y [m], field frame")
    s.add_argument("--lat", type=finite, help="spray point latitude [deg], WGS84")
    s.add_argument("--lon", type=finite, help="spray point longitude [deg], WGS84")
    s.add_argument("--crop-id", help="plant id, e.g. R3-P17")
    s.add_argument("--priority", type=int, default=0, help="0..100, higher first (default 0)")
    s.add_argument("--disease", default="", help="disease label from image processing")
    s.add_argument("--confidence", type=finite, default=1.0, help="label confidence in [0, 1]")
    s.add_argument("--goal-id", default=None, help="UUID (default: a new one)")
    s.add_argument("--expires-in", type=positive, default=None, metavar="S", help="expiry [s]")
    s.add_argument("--file", default=None, help="goals.json (goal list) or goals.geojson")
    _common(s)
    s.set_defaults(func=_send)

    c = gsub.add_parser("cancel", help="cancel a goal")
    c.add_argument("goal_id")
    _common(c)
    c.set_defaults(func=_cancel)

    w = gsub.add_parser("watch", help="live table of goals and telemetry")
    w.add_argument("--once", action="store_true", help="print one snapshot and exit")
    w.add_argument("--duration", type=positive, default=None, metavar="S", help="stop after S s")
    w.add_argument("--interval", type=positive, default=0.5, metavar="S", help="refresh period")
    _common(w, key=False)
    w.set_defaults(func=_watch)

    h = gsub.add_parser("history", help="status changes after sequence number N")
    h.add_argument("--since", type=nonneg_int, default=0, metavar="N")
    _common(h, key=False)
    h.set_defaults(func=_history)

    k = gsub.add_parser("keygen", help="write a new per-robot key file (mode 0600)")
    k.add_argument("--out", default=None, help="path (default ~/.config/ugv-stack/keys/ROBOT.key)")
    k.add_argument("--robot", default="ugv1")
    k.add_argument("--force", action="store_true", help="replace an existing file")
    k.set_defaults(func=_keygen)


# -- goal construction --------------------------------------------------------------------
def goals_from_flags(a: argparse.Namespace, now: float) -> list[dict]:
    has_xy = a.x is not None or a.y is not None
    has_ll = a.lat is not None or a.lon is not None
    if has_xy == has_ll:
        raise UserError("give --x and --y (field frame, m) or --lat and --lon (WGS84), or --file")
    if (has_xy and (a.x is None or a.y is None)) or (has_ll and (a.lat is None or a.lon is None)):
        raise UserError("give both coordinates: --x with --y, or --lat with --lon")
    if not a.crop_id:
        raise UserError("--crop-id is required (the plant to spray, e.g. R3-P17)")
    g: dict = {
        "goal_id": a.goal_id or str(uuid.uuid4()),
        "crop_id": a.crop_id,
        "priority": a.priority,
        "disease": a.disease,
        "confidence": a.confidence,
        "created_at": now,
    }
    g.update({"x": a.x, "y": a.y} if has_xy else {"lat": a.lat, "lon": a.lon})
    if a.expires_in is not None:
        g["expires_at"] = now + a.expires_in
    return [g]


def _fill(g: dict, created_at: float, geometry: object = None) -> dict:
    """Deterministic defaults, so sending the same file twice is idempotent.

    A missing ``goal_id`` is a UUIDv5 of the goal's content (and its GeoJSON geometry); a
    missing ``created_at`` is the file's modification time.
    """
    from ugv_stack.goals.signing import canonical

    g = dict(g)
    g.setdefault("created_at", created_at)
    if "goal_id" not in g:
        basis = {k: v for k, v in g.items() if k not in ("goal_id", "created_at")}
        if geometry is not None:
            basis["__geometry__"] = geometry
        g["goal_id"] = str(uuid.uuid5(GOAL_NS, canonical(basis).decode()))
    return g


def load_goal_file(path: str | Path) -> dict | list[dict]:
    """A goal list / ``{"goals": [...]}`` (-> list) or a FeatureCollection (-> dict)."""
    from ugv_stack.goals.schema import strict_loads

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: goal file not found")
    try:
        doc = strict_loads(path.read_text())
    except (UnicodeDecodeError, ValueError) as e:
        where = f" at line {e.lineno}" if isinstance(e, json.JSONDecodeError) else f" ({e})"
        if isinstance(e, UnicodeDecodeError):
            where = " (not UTF-8)"
        raise UserError(f"{path}: not valid JSON{where}") from None
    mtime = path.stat().st_mtime
    if isinstance(doc, dict) and doc.get("type") == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list) or not feats:
            raise UserError(f"{path}: FeatureCollection without features")
        out = dict(doc)
        out["features"] = [
            {**f, "properties": _fill(f.get("properties") or {}, mtime, f.get("geometry"))}
            if isinstance(f, dict)
            else f
            for f in feats
        ]
        return out
    goals = doc.get("goals") if isinstance(doc, dict) and "goals" in doc else doc
    if isinstance(goals, dict):
        goals = [goals]
    if not isinstance(goals, list) or not goals or not all(isinstance(g, dict) for g in goals):
        raise UserError(f"{path}: expected a goal object, a list of them, or a FeatureCollection")
    return [_fill(g, mtime) for g in goals]


# -- session plumbing ---------------------------------------------------------------------
def _client(a: argparse.Namespace, *, need_key: bool):
    from ugv_stack.bridge.ground_link import GroundClient
    from ugv_stack.bridge.keys import LinkKeys
    from ugv_stack.bridge.zenoh_session import config_from_args, open_session
    from ugv_stack.goals.signing import Signer, default_key_path, load_key

    keys = LinkKeys(a.robot, a.prefix)
    key = load_key(a.key or default_key_path(a.robot)) if need_key else b"\0" * 32
    session = open_session(config_from_args(a))
    return session, GroundClient(session, keys, Signer(key, a.robot), timeout_s=a.timeout)


def _require_robot(client, a: argparse.Namespace) -> None:
    if not client.wait_alive(timeout_s=min(a.timeout, 5.0)):
        raise UserError(
            f"robot {a.robot!r} is not reachable (no {client.keys.alive} token); "
            "check --connect / --prefix and that `ugv-stack link serve` runs"
        )


_GOAL_FLAGS = ("x", "y", "lat", "lon", "crop_id", "disease", "goal_id", "expires_in")


def _send(a: argparse.Namespace) -> int:
    if a.file:
        given = [f"--{k.replace('_', '-')}" for k in _GOAL_FLAGS if getattr(a, k) not in (None, "")]
        if given:
            raise UserError(f"--file sends the file's goals; {', '.join(given)} would be ignored")
    goals = load_goal_file(a.file) if a.file else goals_from_flags(a, time.time())
    session, client = _client(a, need_key=True)
    try:
        _require_robot(client, a)
        acks = client.send(goals)
    finally:
        client.close()
        session.close()
    if a.json:
        print(json.dumps([ack.__dict__ for ack in acks]))
    else:
        for ack in acks:
            if ack.accepted:
                what = "duplicate, already stored" if ack.duplicate else "stored"
                print(f"{ack.goal_id}: accepted ({what}; {ack.state}) in {ack.latency_ms:.1f} ms")
            else:
                print(f"{ack.goal_id or '-'}: rejected: {ack.reason}: {ack.detail}")
    return 0 if acks and all(x.accepted for x in acks) else 1


def _cancel(a: argparse.Namespace) -> int:
    session, client = _client(a, need_key=True)
    try:
        _require_robot(client, a)
        res = client.cancel(a.goal_id)
    finally:
        client.close()
        session.close()
    if a.json:
        print(json.dumps(res.__dict__))
    elif res.cancelled:
        print(f"{a.goal_id}: cancelled")
    else:
        print(f"{a.goal_id}: not cancelled: {res.reason}: {res.detail}")
    return 0 if res.cancelled else 1


def _history(a: argparse.Namespace) -> int:
    session, client = _client(a, need_key=False)
    try:
        _require_robot(client, a)
        try:
            rows = client.history(a.since)
        except (TimeoutError, ValueError) as e:
            raise UserError(str(e)) from None
    finally:
        client.close()
        session.close()
    if a.json:
        print(json.dumps([{"seq": s, **st.__dict__} for s, st in rows]))
    else:
        for s, st in rows:
            stamp = time.strftime("%H:%M:%S", time.localtime(st.stamp))
            print(f"{s:6d} {stamp} {st.goal_id} {st.state:9s} {st.reason}")
    return 0


def _keygen(a: argparse.Namespace) -> int:
    from ugv_stack.bridge.keys import check_chunk
    from ugv_stack.goals.signing import default_key_path, keygen

    check_chunk(a.robot, "--robot")  # the name link serve will accept
    path = keygen(a.out or default_key_path(a.robot), force=a.force)
    print(f"wrote {path} (mode 0600); copy it to the robot over a secure channel, keep it private")
    return 0


# -- watch ----------------------------------------------------------------------------------
class WatchTable:
    """Goals by id with their latest state, plus the latest telemetry."""

    def __init__(self) -> None:
        self.goals: dict[str, dict] = {}
        self.telemetry: dict | None = None
        self.last_seq = 0

    def on_status(self, seq: int, st) -> None:
        self.goals[st.goal_id] = {"state": st.state, "reason": st.reason, "stamp": st.stamp}
        self.last_seq = max(self.last_seq, seq)

    def on_telemetry(self, msg: dict) -> None:
        self.telemetry = msg

    def snapshot(self, alive: bool) -> dict:
        counts: dict[str, int] = {}
        for g in self.goals.values():
            counts[g["state"]] = counts.get(g["state"], 0) + 1
        return {
            "alive": alive,
            "last_seq": self.last_seq,
            "counts": counts,
            "goals": self.goals,
            "telemetry": self.telemetry,
        }

    def render(self, robot: str, alive: bool, rows: int = 20) -> str:
        t = self.telemetry or {}
        pose = t.get("pose") or {}
        pose_s = f"({pose.get('x', 0):.2f}, {pose.get('y', 0):.2f}) m" if pose else "-"
        rej = (t.get("link") or {}).get("rejects") or {}
        lines = [
            f"robot {robot}: {'alive' if alive else 'NOT SEEN'}   pose {pose_s}   "
            f"speed {t.get('speed', 0.0):.2f} m/s   goal {t.get('goal') or '-'}   "
            f"safety {t.get('safety', '-')}   queue {t.get('queue', '-')}   "
            f"rejects {sum(rej.values())}",
            f"{'goal_id':36s}  {'state':9s}  {'updated':8s}  reason",
        ]
        items = sorted(self.goals.items(), key=lambda kv: kv[1]["stamp"], reverse=True)
        for gid, g in items[:rows]:
            stamp = time.strftime("%H:%M:%S", time.localtime(g["stamp"]))
            lines.append(f"{gid:36s}  {g['state']:9s}  {stamp:8s}  {g['reason']}")
        if len(items) > rows:
            lines.append(f"... {len(items) - rows} more")
        counts = self.snapshot(alive)["counts"]
        lines.append(
            "totals: " + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none")
        )
        return "\n".join(lines)


def _watch(a: argparse.Namespace) -> int:
    session, client = _client(a, need_key=False)
    table = WatchTable()
    follower = None
    tty = sys.stdout.isatty() and not a.json
    try:
        client.subscribe_telemetry(table.on_telemetry)
        if a.once:
            alive = client.wait_alive(timeout_s=min(a.timeout, 3.0))
            if alive:
                try:
                    rows = client.history(0)
                except (TimeoutError, ValueError) as e:
                    raise UserError(str(e)) from None
                for seq, st in rows:
                    table.on_status(seq, st)
                deadline = time.monotonic() + 2.5
                while table.telemetry is None and time.monotonic() < deadline:
                    time.sleep(0.05)
            _show(table, a, alive, tty)
            return 0 if alive else 1  # a script can tell "no robot answered" from a snapshot
        follower = client.follow_status(table.on_status)
        end = None if a.duration is None else time.monotonic() + a.duration
        while end is None or time.monotonic() < end:
            time.sleep(a.interval)
            _show(table, a, client.robot_alive(timeout_s=0.5), tty)
    except KeyboardInterrupt:
        pass
    finally:
        if follower is not None:
            follower.close()
        client.close()
        session.close()
    return 0


def _show(table: WatchTable, a: argparse.Namespace, alive: bool, tty: bool) -> None:
    if a.json:
        print(json.dumps(table.snapshot(alive)), flush=True)
        return
    text = table.render(a.robot, alive)
    print(("\x1b[H\x1b[J" + text) if tty else text + "\n", flush=True)

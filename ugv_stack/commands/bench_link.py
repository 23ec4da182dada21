"""``ugv-stack bench link``: the zenoh goal link on loopback, against a separate robot process.

Measures submit-to-ack latency one goal at a time (signing, zenoh round trip, validation and
the SQLite commit with fsync all included: ``ack_p50_ms``, ``ack_p99_ms``), then a burst of
``--goals`` goals (64 in flight) which must all be acknowledged and, read back from the robot's
SQLite file after it stopped, all stored exactly once; and the telemetry delivery ratio
(received / published, from the telemetry sequence numbers) over the whole run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import tempfile
import time
import uuid
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg, positive_int

P99_TARGET_MS = 20.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("link", help="goal link: ack latency with fsync, 1000-goal burst, telemetry")
    p.add_argument("--goals", type=positive_int, default=1000, help="burst size (default 1000)")
    p.add_argument(
        "--latency-goals", type=positive_int, default=300, help="goals sent one at a time"
    )
    p.add_argument("--telemetry-s", type=nonneg, default=3.0, help="extra quiet telemetry time [s]")
    p.add_argument("--dir", default=None, help="work directory (default: a temp dir under runs/)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run)


def lane_goals(n: int, now: float, tag: str) -> list[dict]:
    """``n`` goals on the demo field's lane centres (all reachable), fresh UUIDs."""
    out = []
    for i in range(n):
        x = 1.6 + (i % 23) * 0.3
        y = 2.0 + 0.8 * ((i // 23) % 6)
        out.append(
            {
                "goal_id": str(uuid.uuid4()),
                "crop_id": f"{tag}-{i}",
                "x": x,
                "y": y,
                "priority": i % 3,
                "disease": "leaf_blight",
                "confidence": 0.9,
                "created_at": now,
            }
        )
    return out


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def fsync_ms(workdir: Path, n: int = 50) -> float:
    """Median cost [ms] of write + fsync of 4 KiB in ``workdir`` (the disk under the queue)."""
    path = workdir / "fsync.probe"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    ts = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            os.write(fd, b"\0" * 4096)
            os.fsync(fd)
            ts.append((time.perf_counter() - t0) * 1e3)
    finally:
        os.close(fd)
        path.unlink()
    return _pct(ts, 50)


def run_bench(goals: int, latency_goals: int, telemetry_s: float, workdir: Path) -> dict:
    from ugv_stack.bridge.ground_link import GroundClient
    from ugv_stack.bridge.keys import LinkKeys
    from ugv_stack.bridge.link_process import OnboardProcess
    from ugv_stack.bridge.zenoh_session import make_config, open_session
    from ugv_stack.errors import UserError
    from ugv_stack.goals.signing import Signer, keygen, load_key

    key_path = keygen(workdir / "bench.key", force=True)
    db = workdir / "queue.db"
    robot = "bench"
    onboard = OnboardProcess(robot=robot, db=db, key=key_path, extra_args=("--telemetry-hz", "2"))
    onboard.start()
    tel: list[dict] = []
    try:
        session = open_session(make_config(connect=[onboard.endpoint]))
        keys = LinkKeys(robot, onboard.ready["base"].rsplit("/ugv/", 1)[0])
        client = GroundClient(session, keys, Signer(load_key(key_path), robot), timeout_s=5.0)
        client.subscribe_telemetry(tel.append)
        if not client.wait_alive(10.0):
            raise UserError("bench: the onboard link never showed up")
        t_start = time.monotonic()
        client.send(lane_goals(20, time.time(), "warm"), window=1)  # warm-up
        lat_goals = lane_goals(latency_goals, time.time(), "lat")
        lat_acks = [client.send([g], window=1)[0] for g in lat_goals]
        lat = [a.latency_ms for a in lat_acks if a.accepted]
        burst = lane_goals(goals, time.time(), "burst")
        t0 = time.perf_counter()
        burst_acks = client.send(burst, window=64)
        burst_s = time.perf_counter() - t0
        time.sleep(telemetry_s)
        run_s = time.monotonic() - t_start
        client.close()
        session.close()
    finally:
        rc = onboard.stop()
    acked = {a.goal_id for a in burst_acks if a.accepted and not a.duplicate}
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        stored = dict(
            con.execute(
                "SELECT g.goal_id, COUNT(s.seq) FROM goals g JOIN status s ON s.goal_id = g.goal_id"
                " AND s.state = 'queued' GROUP BY g.goal_id"
            ).fetchall()
        )
        jm = con.execute("PRAGMA journal_mode").fetchone()[0]
    burst_stored_once = sum(1 for g in burst if stored.get(g["goal_id"]) == 1)
    seqs = [m["seq"] for m in tel if isinstance(m.get("seq"), int)]
    published = (max(seqs) - min(seqs) + 1) if seqs else 0
    res = {
        "ack_p50_ms": round(_pct(lat, 50), 3) if lat else None,
        "ack_p99_ms": round(_pct(lat, 99), 3) if lat else None,
        "ack_max_ms": round(max(lat), 3) if lat else None,
        "latency_goals": latency_goals,
        "latency_acked": len(lat),
        "burst_goals": goals,
        "burst_acked": len(acked),
        "burst_stored_once": burst_stored_once,
        "burst_s": round(burst_s, 3),
        "burst_goals_per_s": round(goals / burst_s, 1) if burst_s > 0 else None,
        "telemetry_received": len(seqs),
        "telemetry_published": published,
        "telemetry_delivery": round(len(seqs) / published, 4) if published else 0.0,
        "telemetry_hz": round(len(seqs) / run_s, 3) if run_s > 0 else 0.0,
        "db": f"sqlite journal_mode={jm} synchronous=FULL",
        "disk_fsync_p50_ms": round(fsync_ms(workdir), 3),
        "onboard_exit": rc,
    }
    res["pass"] = bool(
        lat
        and res["ack_p99_ms"] <= P99_TARGET_MS
        and res["burst_acked"] == goals
        and burst_stored_once == goals
        and res["telemetry_delivery"] >= 0.95
        and rc == 0
    )
    return res


def _run(a: argparse.Namespace) -> int:
    if a.dir:
        workdir, tmp = Path(a.dir), False
        workdir.mkdir(parents=True, exist_ok=True)
    else:  # a real disk (not tmpfs), so fsync costs what it costs on the robot
        Path("runs").mkdir(exist_ok=True)
        workdir, tmp = Path(tempfile.mkdtemp(prefix="bench_link_", dir="runs")), True
    try:
        res = run_bench(a.goals, a.latency_goals, a.telemetry_s, workdir)
    finally:
        if tmp:
            shutil.rmtree(workdir, ignore_errors=True)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:20s} {v}")
    return 0 if res["pass"] else 1

"""The demo over the real link: this process is the ground station, a child is the robot.

The child is ``ugv-stack run --sim`` (queue, zenoh link, runtime, simulated robot) listening on
a free loopback port; the ground station signs the goals with a fresh per-robot key (mode 0600,
in ``OUT/link/``), sends them, follows their status (history catch-up + live) and the robot's
telemetry, and stops the robot with SIGINT once every goal has reached a final state.
"""

from __future__ import annotations

import collections
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from ugv_stack.errors import UserError

ROBOT = "ugv1"
FINAL = ("sprayed", "failed", "cancelled", "expired")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _StderrTail:
    """The child's stderr, read on a thread for as long as it runs (a full pipe would block
    the child); its last ``keep`` lines name what went wrong."""

    def __init__(self, proc: subprocess.Popen, keep: int = 50) -> None:
        self._proc = proc
        self._tail: collections.deque = collections.deque(maxlen=keep)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self._proc.stderr:
            self._tail.append(line.rstrip("\n"))

    def last_line(self, wait_s: float = 2.0) -> str:
        """The last non-empty line (or the exit status); once the child has exited, waits up
        to ``wait_s`` for the reader to reach the end of the pipe."""
        if self._proc.poll() is not None:
            self._thread.join(timeout=wait_s)
        lines = [ln for ln in self._tail if ln.strip()]
        return lines[-1].strip() if lines else str(self._proc.returncode)


def _wait_ready(proc: subprocess.Popen, timeout_s: float, errors: _StderrTail) -> dict:
    """Read the child's stdout until its ``ready`` line (and on, on a thread)."""
    box: dict = {}

    def reader() -> None:
        for line in proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            if ev.get("event") == "ready":
                box["ready"] = ev
            box.setdefault("events", []).append(ev)

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    deadline = time.monotonic() + timeout_s
    while "ready" not in box:
        if proc.poll() is not None:
            proc.wait()
            raise UserError(f"the onboard process exited: {errors.last_line()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise UserError(f"the onboard process was not ready within {timeout_s:.0f} s")
        time.sleep(0.05)
    box["thread"] = t
    return box


def run_linked(a, fm, goals) -> int:
    from ugv_stack.bridge.ground_link import GroundClient
    from ugv_stack.bridge.keys import LinkKeys, prefix_for_field
    from ugv_stack.bridge.zenoh_session import make_config, open_session
    from ugv_stack.commands.demo import DEMO_GOALS, print_report
    from ugv_stack.commands.ground import load_goal_file
    from ugv_stack.field import DEMO_FIELD
    from ugv_stack.goals.signing import Signer, keygen, load_key

    out_dir = Path(a.out)
    link_dir = out_dir / "link"
    link_dir.mkdir(parents=True, exist_ok=True)
    db = link_dir / "queue.db"
    for p in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
        p.unlink(missing_ok=True)
    key_path = keygen(link_dir / f"{ROBOT}.key", force=True)
    for old in ("report.json", "trajectory.png"):
        (out_dir / old).unlink(missing_ok=True)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    cmd = [sys.executable, "-m", "ugv_stack.cli", "run", "--sim", "--robot", ROBOT]
    cmd += ["--field", str(a.field or DEMO_FIELD), "--db", str(db), "--key", str(key_path)]
    cmd += ["--listen", endpoint, "--out", str(out_dir), "--seed", str(a.seed)]
    cmd += ["--sim-mode", a.mode]
    if a.model:
        cmd += ["--model", str(a.model)]
    if a.no_supervisor:
        cmd += ["--no-supervisor"]
    gave_up = False  # the --timeout ran out before every goal had ended
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    errors = _StderrTail(proc)
    session = client = follower = None
    try:
        _wait_ready(proc, 60.0, errors)
        session = open_session(make_config(connect=[endpoint], listen=[]))
        keys = LinkKeys(ROBOT, prefix_for_field(fm.name))
        client = GroundClient(session, keys, Signer(load_key(key_path), ROBOT))
        if not client.wait_alive(10.0):
            raise UserError(f"robot {ROBOT} is not alive on {endpoint}")
        states: dict[str, str] = {}
        reasons: dict[str, str] = {}
        lock = threading.Lock()

        def on_status(seq, st) -> None:
            with lock:
                states[st.goal_id] = st.state
                reasons[st.goal_id] = st.reason

        tele: dict = {}
        follower = client.follow_status(on_status, since=0)
        client.subscribe_telemetry(lambda m: tele.update(m))
        acks = client.send(load_goal_file(a.goals or DEMO_GOALS))
        accepted = [k.goal_id for k in acks if k.accepted]
        bad = [k for k in acks if not k.accepted]
        print(
            f"ground station: sent {len(acks)} goals over zenoh ({endpoint}): {len(accepted)} "
            f"acknowledged, {len(bad)} rejected"
            + ("" if not bad else f" ({', '.join(f'{k.goal_id}: {k.reason}' for k in bad)})"),
            file=sys.stderr,
        )
        crop = {g.goal_id: g.crop_id for g in goals}
        tty = sys.stderr.isatty()
        last_print = 0.0
        deadline = time.monotonic() + a.timeout
        while True:
            with lock:
                done = all(states.get(g) in FINAL for g in accepted)
                counts: dict[str, int] = {}
                for g in accepted:
                    counts[states.get(g, "queued")] = counts.get(states.get(g, "queued"), 0) + 1
            now = time.perf_counter() - t0
            if now - last_print >= (0.5 if tty else 10.0) or done:
                last_print = now
                pose = tele.get("pose") or {}
                cur = crop.get(tele.get("goal"), "-")
                line = (
                    f"[{now:5.1f}s] goals {' '.join(f'{k}={v}' for k, v in sorted(counts.items()))}"
                    f" | now {cur:<7} sim {tele.get('sim_time_s', 0):6.1f}s "
                    f"pose ({pose.get('x', math.nan):4.1f}, {pose.get('y', math.nan):4.1f}) "
                    f"safety {tele.get('safety', '-'):<16}"
                )
                print(
                    ("\r" if tty else "") + line,
                    end="" if tty else "\n",
                    file=sys.stderr,
                    flush=True,
                )
            if done or proc.poll() is not None:
                break
            if time.monotonic() > deadline:
                print(f"\ngiving up after {a.timeout:.0f} s", file=sys.stderr)
                gave_up = True
                break
            time.sleep(0.1)
        if tty:
            print(file=sys.stderr)
    finally:
        if follower is not None:
            follower.close()
        if client is not None:
            client.close()
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
    rep_path = out_dir / "report.json"
    if not rep_path.is_file():
        raise UserError(f"the onboard process wrote no report ({errors.last_line()})")
    report = json.loads(rep_path.read_text())
    report["link"] = {
        "endpoint": endpoint,
        "acknowledged": len(accepted),
        "rejected": len(bad),
        "final_states": {crop.get(g, g): states.get(g) for g in accepted},
        "failure_reasons": {crop.get(g, g): reasons.get(g) for g in accepted if reasons.get(g)},
    }
    report["model"] = str(a.model or "ugv_stack/policy/models/td3_farm.onnx")
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    report["gave_up"] = gave_up
    rep_path.write_text(json.dumps(report, indent=2) + "\n")
    return print_report(report, out_dir, a.json)

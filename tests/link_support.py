"""Shared helpers for the ``test_link_*`` tests: demo field, valid goals, key files, sessions."""

from __future__ import annotations

import contextlib
import time
import uuid
from pathlib import Path

from ugv_stack.bridge.ground_link import GroundClient
from ugv_stack.bridge.keys import LinkKeys
from ugv_stack.bridge.link_process import OnboardProcess
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.goals.signing import Signer, keygen, load_key

PREFIX = "farm/demo-field"  # what `link serve` derives from the demo field's name
ROBOT = "ugv1"


def demo_field():
    return load_field(DEMO_FIELD)


def goal(**kw) -> dict:
    """A valid goal in the lane between rows 1 and 3 of the demo field."""
    g = {
        "schema": "ugv.goal/1",
        "goal_id": str(uuid.uuid4()),
        "crop_id": "R1-P5",
        "x": 2.7,
        "y": 2.0,
        "priority": 1,
        "disease": "leaf_blight",
        "confidence": 0.9,
        "created_at": time.time(),
    }
    g.update(kw)
    return g


def lane_goals(n: int, **kw) -> list[dict]:
    return [goal(x=1.6 + (i % 23) * 0.3, y=2.0 + 0.8 * ((i // 23) % 6), **kw) for i in range(n)]


def make_key(tmp_path: Path, name: str = "ugv1.key") -> Path:
    return keygen(tmp_path / "keys" / name)


def wait_for(pred, timeout_s: float = 5.0, period_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period_s)
    return bool(pred())


@contextlib.contextmanager
def onboard(tmp_path: Path, key: Path, *args: str, port: int | None = None, db: Path | None = None):
    """A ``link serve`` child process on loopback; always killed on exit."""
    proc = OnboardProcess(
        robot=ROBOT, db=db or tmp_path / "queue.db", key=key, port=port, extra_args=args
    )
    try:
        yield proc.start()
    finally:
        proc.stop(timeout_s=5.0)
        proc.kill()


@contextlib.contextmanager
def ground(endpoint: str, key: Path, timeout_s: float = 3.0):
    """A ground-station zenoh session (in this process) and its client."""
    session = open_session(make_config(connect=[endpoint]))
    client = GroundClient(
        session, LinkKeys(ROBOT, PREFIX), Signer(load_key(key), ROBOT), timeout_s=timeout_s
    )
    try:
        assert client.wait_alive(10.0), "onboard link not reachable"
        yield client
    finally:
        client.close()
        session.close()


def lines_of(stream) -> list[str]:
    """The lines of a child's stream, read on a thread into the returned list as they come
    (a test then waits on the list, never on a blocking read)."""
    import threading

    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(stream), daemon=True).start()
    return lines


def interrupt(*procs, timeout: float = 30.0) -> None:
    """SIGINT each child still running, in order, and wait for it to end."""
    import signal

    for p in procs:
        if p is None:
            continue
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        p.wait(timeout=timeout)

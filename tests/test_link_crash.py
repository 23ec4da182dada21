"""kill -9 of the onboard process in the middle of a burst: no acknowledged goal lost or doubled."""

from __future__ import annotations

import sqlite3
import threading

import pytest
from link_support import ground, lane_goals, make_key, wait_for

from ugv_stack.bridge.link_process import OnboardProcess

pytestmark = pytest.mark.network
N = 300


def _stored(db) -> dict[str, int]:
    """goal_id -> number of 'queued' status rows (1 if stored exactly once)."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        ids = [r[0] for r in con.execute("SELECT goal_id FROM goals")]
        queued = dict(
            con.execute(
                "SELECT goal_id, COUNT(*) FROM status WHERE state='queued' GROUP BY goal_id"
            )
        )
    assert len(ids) == len(set(ids))
    return {g: queued.get(g, 0) for g in ids}


def test_kill_9_mid_burst_then_restart(tmp_path):
    key = make_key(tmp_path)
    db = tmp_path / "queue.db"
    goals = lane_goals(N)
    sent = {g["goal_id"] for g in goals}
    robot = OnboardProcess(robot="ugv1", db=db, key=key)
    try:
        robot.start()
        with ground(robot.endpoint, key, timeout_s=1.0) as client:
            acks = []
            killed = threading.Event()

            def burst():
                for i in range(0, N, 10):
                    if killed.is_set():
                        break
                    acks.extend(client.send(goals[i : i + 10], window=10, retries=0))

            t = threading.Thread(target=burst)
            t.start()
            assert wait_for(lambda: sum(a.accepted for a in acks) >= 60, 20.0)
            robot.kill()  # SIGKILL: no clean shutdown, no chance to flush anything
            killed.set()
            t.join(20.0)
            acked = {a.goal_id for a in acks if a.accepted}
            assert 60 <= len(acked) < N
            stored = _stored(db)
            assert acked <= set(stored)  # every acknowledged goal is on disk ...
            assert set(stored) <= sent and set(stored.values()) == {1}  # ... exactly once

            # restart on the same port and file; the ground session reconnects by itself
            robot = OnboardProcess(robot="ugv1", db=db, key=key, port=robot.port).start()
            assert robot.ready["pending"] == len(stored)
            assert client.wait_alive(10.0)
            again = client.send(goals, window=32, retries=1)  # resend everything
            assert all(a.accepted for a in again), [a for a in again if not a.accepted][:3]
            dups = {a.goal_id for a in again if a.duplicate}
            assert dups == set(stored)
        final = _stored(db)
        assert set(final) == sent and set(final.values()) == {1}
    finally:
        robot.stop()
        robot.kill()

"""The durable goal queue: idempotent submit, order, expiry, pre-emption, status log, resume."""

from __future__ import annotations

import sqlite3

import pytest

from ugv_stack.goals.queue import GoalQueue
from ugv_stack.messages import Goal


def g(gid: str, prio: int = 0, created: float = 1.0, expires: float | None = None) -> Goal:
    return Goal(gid, 2.7, 2.0, "R1-P5", prio, created_at=created, expires_at=expires)


@pytest.fixture()
def q(tmp_path):
    queue = GoalQueue(tmp_path / "q.db", clock=lambda: 1000.0)
    yield queue
    queue.close()


def test_wal_full_sync_and_idempotent_submit(q):
    assert q._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert q._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    r = q.submit(g("a"), "h1")
    assert (r.accepted, r.duplicate, r.state) == (True, False, "queued")
    assert q.submit(g("a"), "h1").duplicate
    r = q.submit(g("a", prio=5), "h2")
    assert (r.accepted, r.reason) == (False, "conflict")
    assert q.count() == 1 and q.pending_count() == 1
    assert [s.state for _, s in q.statuses_since(0)] == ["queued"]


def test_order_is_priority_then_age(q):
    q.submit(g("old-low", 0, created=1.0), "1")
    q.submit(g("new-high", 2, created=3.0), "2")
    q.submit(g("old-high", 2, created=2.0), "3")
    seen = []
    while (goal := q.next_goal(1000.0)) is not None:
        assert q.next_goal(1000.0).goal_id == goal.goal_id  # stays the current goal
        assert q.active().goal_id == goal.goal_id
        seen.append(goal.goal_id)
        assert q.set_state(goal.goal_id, "reached")
        assert q.set_state(goal.goal_id, "sprayed", "done")
    assert seen == ["old-high", "new-high", "old-low"]
    assert q.pending_count() == 0 and q.active() is None


def test_transitions_expiry_and_cancel(q):
    q.submit(g("x", expires=1001.0), "1")
    q.submit(g("y"), "2")
    assert not q.set_state("y", "sprayed")  # queued cannot jump to sprayed
    assert not q.set_state("nope", "active")
    with pytest.raises(ValueError):
        q.set_state("y", "flying")
    assert q.next_goal(1002.0).goal_id == "y"  # x expired first
    assert q.get("x").state == "expired"
    assert q.cancel("y").cancelled and q.active() is None
    assert q.cancel("y").reason == "already_final" and q.cancel("zz").reason == "unknown_goal"
    assert not q.set_state("y", "active")  # terminal stays terminal
    states = [(s.goal_id, s.state) for _, s in q.statuses_since(0)]
    assert states == [
        ("x", "queued"),
        ("y", "queued"),
        ("x", "expired"),
        ("y", "active"),
        ("y", "cancelled"),
    ]
    seqs = [seq for seq, _ in q.statuses_since(0)]
    assert seqs == sorted(seqs) and q.statuses_since(seqs[2])[0][0] == seqs[3]
    assert len(q.statuses_since(0, limit=2)) == 2


def test_preemption_is_optional(tmp_path):
    for preempt, expect in ((False, "low"), (True, "high")):
        q = GoalQueue(tmp_path / f"p{preempt}.db", preempt=preempt)
        q.submit(g("low", 0), "1")
        assert q.next_goal(10.0).goal_id == "low"
        q.submit(g("high", 5), "2")
        assert q.next_goal(11.0).goal_id == expect
        if preempt:
            assert q.get("low").state == "queued" and "preempted by high" in q.get("low").reason
            q.submit(g("higher", 9), "3")
            q.set_state("high", "reached")  # spraying: not displaced
            assert q.next_goal(12.0).goal_id == "high"
        q.close()


def test_reopen_resumes_active_goal_and_keeps_everything(tmp_path):
    path = tmp_path / "q.db"
    q = GoalQueue(path)
    for i in range(5):
        q.submit(g(f"g{i}", created=float(i)), str(i))
    assert q.next_goal(10.0).goal_id == "g0"
    last = q.last_seq()
    q._db.close()  # no clean shutdown
    q2 = GoalQueue(path)
    assert q2.active().goal_id == "g0" and q2.pending_count() == 4
    seq, st = q2.statuses_since(last)[0]
    assert (st.goal_id, st.state, st.reason) == ("g0", "active", "resumed after restart")
    assert q2.next_goal(11.0).goal_id == "g0"
    q2.close()


def test_not_a_database_is_a_user_error(tmp_path):
    bad = tmp_path / "q.db"
    bad.write_bytes(b"this is not sqlite" * 100)
    from ugv_stack.errors import UserError

    with pytest.raises(UserError, match="not a usable goal queue"):
        GoalQueue(bad)
    with pytest.raises(UserError, match="does not exist"):
        GoalQueue(tmp_path / "no" / "q.db")
    con = sqlite3.connect(tmp_path / "other.db")
    con.executescript(
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT); INSERT INTO meta VALUES ('schema', '99');"
    )
    con.close()
    with pytest.raises(UserError, match="schema 99"):
        GoalQueue(tmp_path / "other.db")


def _anchor(seq: int = 7, **kw):
    from ugv_stack.bridge.resume import SavedAnchor
    from ugv_stack.messages import Pose2D

    base = dict(
        map_from_odom=Pose2D(1.0, 2.0, 0.5), odom=Pose2D(0.3, -0.1, 0.2), odom_gid="ab" * 16,
        odom_seq=seq, robot="ugv1", namespace="", field="f" * 16, t=10.0,
    )  # fmt: skip
    return SavedAnchor(**{**base, **kw})


def test_the_anchor_for_a_restart_is_kept_in_the_queue_file_and_written_off_the_loop(tmp_path):
    from ugv_stack.bridge.resume import AnchorStore

    path = tmp_path / "q.db"
    with GoalQueue(path):  # the goal queue's own file
        pass
    store = AnchorStore(path)
    assert store.load() is None
    for seq in (8, 9, 10):  # offered from the loop: the newest is written
        store.offer(_anchor(seq))
    store.close()
    assert AnchorStore(path).load() == _anchor(10) and store.failed == 0
    with GoalQueue(path) as q:  # the queue opens the file as before
        assert q.count() == 0
    db = sqlite3.connect(str(path))  # a damaged or non-finite value is "no anchor", no crash
    good = db.execute("SELECT value FROM meta WHERE key='anchor'").fetchone()[0]
    for bad in ('{"odom": 1}', good.replace("[1.0, 2.0, 0.5]", "[NaN, 2.0, 0.5]")):
        db.execute("UPDATE meta SET value=? WHERE key='anchor'", (bad,))
        db.commit()
        assert AnchorStore(path).load() is None
    # A writer that holds the file: the save fails within the busy timeout, counted, not raised.
    db.execute("BEGIN IMMEDIATE")
    locked = AnchorStore(path, busy_timeout_s=0.05)
    assert locked.save(_anchor()) is False and locked.failed == 1 and "locked" in locked.error
    db.rollback()
    db.close()


def test_a_saved_anchor_is_taken_back_only_while_the_same_odometry_goes_on():
    from ugv_stack.messages import Pose2D

    a = _anchor(seq=100)
    near = Pose2D(0.5, 0.0, 2.0)  # 0.22 m on, heading anywhere (it may have been turning)
    assert a.refusal("ab" * 16, 101, near) == ""
    assert "another publisher" in a.refusal("cd" * 16, 101, near)  # turtlebot3_node restarted
    assert "another publisher" in a.refusal("ab" * 16, 3, near)  # its sequence began again
    assert "no publisher id" in a.refusal(None, None, near)
    assert "0.51 m from the saved" in a.refusal("ab" * 16, 101, Pose2D(0.81, -0.1, 0.2))

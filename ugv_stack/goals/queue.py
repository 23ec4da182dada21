"""The robot's durable goal queue: SQLite in WAL mode with ``synchronous=FULL``.

Every change commits (and so fsyncs the WAL) before the method returns, so a goal acknowledged
after :meth:`GoalQueue.submit` survives a crash or power loss, and a second submit of the same
``goal_id`` is recognised (idempotent). Each state change is also appended to a ``status`` log
with a monotonically increasing ``seq``, which ground stations page through with ``since=``.

Order: highest ``priority`` first, then oldest ``created_at``, then arrival. With
``preempt=True`` a queued goal of strictly higher priority displaces an ``active`` one (which
goes back to ``queued``); a goal already ``reached`` (spraying) is never displaced.

States (:data:`ugv_stack.messages.GOAL_STATES`): queued -> active -> reached -> sprayed, with
failed / cancelled / expired as other ends. ``active()`` is the goal being worked on (active or
reached); on open, one left active by a crash is resumed and logged as such.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ugv_stack.errors import UserError
from ugv_stack.goals.schema import goal_from_dict, goal_to_dict
from ugv_stack.messages import GOAL_STATES, Goal, GoalStatus

DB_SCHEMA_VERSION = "1"
TERMINAL = frozenset({"sprayed", "failed", "cancelled", "expired"})
WORKING = ("active", "reached")
TRANSITIONS = {
    "queued": {"active", "failed", "cancelled", "expired"},
    "active": {"queued", "reached", "sprayed", "failed", "cancelled", "expired"},
    "reached": {"sprayed", "failed", "cancelled"},
}
_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS goals (
    goal_id TEXT PRIMARY KEY,
    content_hash TEXT NOT NULL,
    goal TEXT NOT NULL,
    priority INTEGER NOT NULL,
    created_at REAL NOT NULL,
    expires_at REAL,
    received_at REAL NOT NULL,
    state TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    updated_at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS goals_pick ON goals (state, priority DESC, created_at);
CREATE TABLE IF NOT EXISTS status (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    goal_id TEXT NOT NULL,
    state TEXT NOT NULL,
    stamp REAL NOT NULL,
    reason TEXT NOT NULL DEFAULT ''
);
"""
_ORDER = "ORDER BY priority DESC, created_at ASC, rowid ASC"


@dataclass(frozen=True)
class SubmitResult:
    """``accepted``: stored now or before; ``duplicate``: it was already there (same content)."""

    accepted: bool
    duplicate: bool
    reason: str = ""
    state: str = ""


@dataclass(frozen=True)
class CancelResult:
    cancelled: bool
    state: str | None  # the goal's state after the call (None: unknown goal)
    reason: str = ""  # "" | "unknown_goal" | "already_final"


@dataclass(frozen=True)
class GoalRecord:
    goal: Goal
    state: str
    reason: str
    content_hash: str
    received_at: float
    updated_at: float


class GoalQueue:
    """Durable, thread-safe goal queue at ``path`` (created if missing)."""

    def __init__(
        self,
        path: str | Path,
        *,
        preempt: bool = False,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        self.preempt = preempt
        self._clock = clock
        self._lock = threading.RLock()
        if self.path.parent and not self.path.parent.exists():
            raise UserError(f"{self.path}: directory {self.path.parent} does not exist")
        try:
            self._db = sqlite3.connect(
                str(self.path), isolation_level=None, check_same_thread=False, timeout=10.0
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_DDL)
            row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        except sqlite3.DatabaseError as e:
            raise UserError(f"{self.path}: not a usable goal queue database ({e})") from None
        if row is None:
            self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (DB_SCHEMA_VERSION,))
        elif row[0] != DB_SCHEMA_VERSION:
            raise UserError(
                f"{self.path}: goal queue schema {row[0]}, expected {DB_SCHEMA_VERSION}"
            )
        self._resume()

    # -- plumbing -------------------------------------------------------------------------
    def _now(self, now: float | None) -> float:
        return self._clock() if now is None else float(now)

    def _txn(self):
        return _Txn(self._db, self._lock)

    def _log(self, goal_id: str, state: str, stamp: float, reason: str = "") -> None:
        self._db.execute(
            "UPDATE goals SET state=?, reason=?, updated_at=? WHERE goal_id=?",
            (state, reason, stamp, goal_id),
        )
        self._db.execute(
            "INSERT INTO status (goal_id, state, stamp, reason) VALUES (?, ?, ?, ?)",
            (goal_id, state, stamp, reason),
        )

    def _resume(self) -> None:
        now = self._clock()
        with self._txn():
            rows = self._db.execute(
                f"SELECT goal_id, state FROM goals WHERE state IN ('active', 'reached') {_ORDER}"
            ).fetchall()
            for i, (gid, state) in enumerate(rows):
                if i == 0:
                    self._log(gid, state, now, "resumed after restart")
                else:  # never more than one; be safe
                    self._log(gid, "queued", now, "requeued after restart")

    # -- the runtime's interface -------------------------------------------------------
    def submit(self, goal: Goal, content_hash: str, now: float | None = None) -> SubmitResult:
        """Store ``goal`` (committed to disk on return) unless its ``goal_id`` is known.

        Same id and hash: accepted as a duplicate; same id, other content: ``conflict``.
        """
        now = self._now(now)
        with self._txn():
            row = self._db.execute(
                "SELECT content_hash, state FROM goals WHERE goal_id=?", (goal.goal_id,)
            ).fetchone()
            if row is not None:
                if row[0] == content_hash:
                    return SubmitResult(True, True, "", row[1])
                return SubmitResult(False, False, "conflict", row[1])
            self._db.execute(
                "INSERT INTO goals (goal_id, content_hash, goal, priority, created_at, expires_at,"
                " received_at, state, reason, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, '', ?)",
                (
                    goal.goal_id,
                    content_hash,
                    json.dumps(goal_to_dict(goal), sort_keys=True),
                    goal.priority,
                    goal.created_at,
                    goal.expires_at,
                    now,
                    "queued",
                    now,
                ),
            )
            self._db.execute(
                "INSERT INTO status (goal_id, state, stamp, reason) VALUES (?, 'queued', ?, '')",
                (goal.goal_id, now),
            )
        return SubmitResult(True, False, "", "queued")

    def next_goal(self, now: float | None = None) -> Goal | None:
        """The goal to work on: the current one, else the best queued (marked ``active``).

        Queued goals past ``expires_at`` become ``expired`` first; with ``preempt`` a strictly
        higher-priority queued goal displaces an ``active`` (not yet ``reached``) one.
        """
        now = self._now(now)
        with self._txn():
            for (gid,) in self._db.execute(
                "SELECT goal_id FROM goals WHERE state='queued' AND expires_at IS NOT NULL"
                " AND expires_at <= ?",
                (now,),
            ).fetchall():
                self._log(gid, "expired", now, "expired before it was started")
            cur = self._db.execute(
                f"SELECT goal_id, state, priority, goal FROM goals"
                f" WHERE state IN ('active', 'reached') {_ORDER} LIMIT 1"
            ).fetchone()
            best = self._db.execute(
                f"SELECT goal_id, state, priority, goal FROM goals WHERE state='queued'"
                f" {_ORDER} LIMIT 1"
            ).fetchone()
            if cur is not None:
                if not (self.preempt and best and cur[1] == "active" and best[2] > cur[2]):
                    return goal_from_dict(json.loads(cur[3]))
                self._log(cur[0], "queued", now, f"preempted by {best[0]}")
            if best is None:
                return None
            self._log(best[0], "active", now, "")
            return goal_from_dict(json.loads(best[3]))

    def set_state(
        self, goal_id: str, state: str, reason: str = "", now: float | None = None
    ) -> bool:
        """Move a goal to ``state``; False (nothing changed) if unknown or not allowed."""
        if state not in GOAL_STATES:
            raise ValueError(f"unknown goal state {state!r}; expected one of {GOAL_STATES}")
        now = self._now(now)
        with self._txn():
            row = self._db.execute("SELECT state FROM goals WHERE goal_id=?", (goal_id,)).fetchone()
            if row is None or state not in TRANSITIONS.get(row[0], ()):
                return False
            self._log(goal_id, state, now, reason)
            return True

    def cancel(self, goal_id: str, now: float | None = None) -> CancelResult:
        """Cancel a queued, active or reached goal."""
        now = self._now(now)
        with self._txn():
            row = self._db.execute("SELECT state FROM goals WHERE goal_id=?", (goal_id,)).fetchone()
            if row is None:
                return CancelResult(False, None, "unknown_goal")
            if row[0] in TERMINAL:
                return CancelResult(False, row[0], "already_final")
            self._log(goal_id, "cancelled", now, "cancelled by the ground station")
            return CancelResult(True, "cancelled", "")

    def active(self) -> Goal | None:
        """The goal being worked on (state active or reached), if any."""
        with self._lock:
            row = self._db.execute(
                f"SELECT goal FROM goals WHERE state IN ('active', 'reached') {_ORDER} LIMIT 1"
            ).fetchone()
        return None if row is None else goal_from_dict(json.loads(row[0]))

    def pending_count(self) -> int:
        """Goals waiting (state queued)."""
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM goals WHERE state='queued'").fetchone()[0]

    # -- history and inspection ------------------------------------------------------------
    def statuses_since(self, seq: int, limit: int = 1000) -> list[tuple[int, GoalStatus]]:
        """Status changes with sequence number > ``seq``, oldest first, at most ``limit``."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, goal_id, state, stamp, reason FROM status WHERE seq > ?"
                " ORDER BY seq LIMIT ?",
                (int(seq), int(limit)),
            ).fetchall()
        return [(r[0], GoalStatus(r[1], r[2], r[3], r[4])) for r in rows]

    def last_seq(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM status").fetchone()[0]

    def get(self, goal_id: str) -> GoalRecord | None:
        with self._lock:
            row = self._db.execute(
                "SELECT goal, state, reason, content_hash, received_at, updated_at FROM goals"
                " WHERE goal_id=?",
                (goal_id,),
            ).fetchone()
        return None if row is None else _record(row)

    def records(self, states: tuple[str, ...] | None = None) -> list[GoalRecord]:
        """All goals (or those in ``states``) in service order."""
        q = "SELECT goal, state, reason, content_hash, received_at, updated_at FROM goals"
        args: tuple = ()
        if states:
            q += f" WHERE state IN ({','.join('?' * len(states))})"
            args = tuple(states)
        with self._lock:
            return [_record(r) for r in self._db.execute(f"{q} {_ORDER}", args).fetchall()]

    def count(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM goals").fetchone()[0]

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> GoalQueue:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _record(row: tuple) -> GoalRecord:
    return GoalRecord(goal_from_dict(json.loads(row[0])), row[1], row[2], row[3], row[4], row[5])


class _Txn:
    """``BEGIN IMMEDIATE`` ... ``COMMIT`` (ROLLBACK on error) under the queue's lock."""

    def __init__(self, db: sqlite3.Connection, lock: threading.RLock) -> None:
        self._db, self._lock = db, lock

    def __enter__(self) -> None:
        self._lock.acquire()
        try:
            self._db.execute("BEGIN IMMEDIATE")
        except BaseException:
            self._lock.release()
            raise

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                try:
                    self._db.execute("COMMIT")
                    return
                except sqlite3.Error:
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    raise
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
        finally:
            self._lock.release()

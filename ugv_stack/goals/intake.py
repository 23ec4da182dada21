"""The robot's decision core for incoming link messages: bytes in, a JSON-ready reply out.

:class:`GoalIntake` runs size / JSON / envelope / signature / freshness / replay checks, then
validates each goal against the field and stores it in the :class:`GoalQueue`. It never raises:
any failure becomes a reply with a reason code (``internal`` for the robot's own faults), and
every reject is counted by reason. Time is passed in (``now``, UNIX seconds) or read from
``clock``; no I/O besides the queue.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from ugv_stack.field import FieldMap
from ugv_stack.goals import reasons as R
from ugv_stack.goals.queue import GoalQueue
from ugv_stack.goals.reasons import Reject
from ugv_stack.goals.schema import (
    DEFAULT_CLEARANCE_M,
    goal_items,
    parse_json,
    validate_goal,
)
from ugv_stack.goals.signing import KIND_CANCEL, KIND_SUBMIT, Verifier

PROTOCOL_VERSION = 1
HISTORY_PAGE_MAX = 1000
log = logging.getLogger(__name__)


class GoalIntake:
    """Submit / cancel / history handlers over a queue, a verifier and a field map."""

    def __init__(
        self,
        queue: GoalQueue,
        verifier: Verifier,
        field: FieldMap,
        *,
        clock: Callable[[], float] = time.time,
        clearance_m: float = DEFAULT_CLEARANCE_M,
    ) -> None:
        self.queue = queue
        self.verifier = verifier
        self.field = field
        self.clearance_m = clearance_m
        self._clock = clock
        self._lock = threading.Lock()
        self.rejects: Counter[str] = Counter()
        self.accepted = 0
        self.duplicates = 0
        self.cancelled = 0

    def counters(self) -> dict[str, Any]:
        """Snapshot: accepted, duplicates, cancelled, and rejects by reason."""
        with self._lock:
            return {
                "accepted": self.accepted,
                "duplicates": self.duplicates,
                "cancelled": self.cancelled,
                "rejects": dict(self.rejects),
            }

    def _count(self, reason: str) -> None:
        with self._lock:
            self.rejects[reason] += 1

    def _open(self, raw: bytes, kind: str, now: float) -> dict:
        return self.verifier.verify(parse_json(bytes(raw)), kind, now)

    # -- submit ---------------------------------------------------------------------------
    def submit(self, raw: bytes, now: float | None = None) -> dict:
        """Reply to a ``goal/submit`` payload: ``{"v", "ok", "reason", "detail", "acks": [...]}``."""
        now = self._clock() if now is None else now
        try:
            body = self._open(raw, KIND_SUBMIT, now)
            items = goal_items(body)
        except Reject as e:
            self._count(e.reason)
            return _reply(False, e.reason, e.detail, acks=[])
        except Exception as e:  # the link must survive anything
            log.exception("submit: envelope handling failed")
            self._count(R.INTERNAL)
            return _reply(False, R.INTERNAL, type(e).__name__, acks=[])
        return _reply(True, acks=[self._submit_one(i, it, now) for i, it in enumerate(items)])

    def _submit_one(self, index: int, item: dict | Reject, now: float) -> dict:
        gid = item.get("goal_id") if isinstance(item, dict) else None
        ack = {"index": index, "goal_id": gid if isinstance(gid, str) else None}
        try:
            if isinstance(item, Reject):
                raise item
            goal, chash = validate_goal(item, self.field, now, self.clearance_m)
            ack["goal_id"] = goal.goal_id
            res = self.queue.submit(goal, chash, now)
        except Reject as e:
            self._count(e.reason)
            return {
                **ack,
                "accepted": False,
                "duplicate": False,
                "reason": e.reason,
                "detail": e.detail,
            }
        except Exception as e:
            log.exception("submit: goal %s not stored", gid)
            self._count(R.INTERNAL)
            return {
                **ack,
                "accepted": False,
                "duplicate": False,
                "reason": R.INTERNAL,
                "detail": type(e).__name__,
            }
        if not res.accepted:
            self._count(res.reason)
            detail = f"goal_id {goal.goal_id} is already stored with other content"
            return {
                **ack,
                "accepted": False,
                "duplicate": False,
                "reason": res.reason,
                "detail": detail,
                "state": res.state,
            }
        with self._lock:
            if res.duplicate:
                self.duplicates += 1
            else:
                self.accepted += 1
        return {
            **ack,
            "accepted": True,
            "duplicate": res.duplicate,
            "reason": "",
            "detail": "",
            "state": res.state,
        }

    # -- cancel ---------------------------------------------------------------------------
    def cancel(self, raw: bytes, now: float | None = None) -> dict:
        """Reply to a ``goal/cancel`` payload (body ``{"goal_id": ...}``)."""
        now = self._clock() if now is None else now
        try:
            body = self._open(raw, KIND_CANCEL, now)
            gid = body.get("goal_id")
            if gid is None:
                raise Reject(R.MISSING_FIELD, "goal_id")
            if not isinstance(gid, str):
                raise Reject(R.WRONG_TYPE, f"goal_id: expected a string, got {type(gid).__name__}")
            res = self.queue.cancel(gid, now)
        except Reject as e:
            self._count(e.reason)
            return _reply(False, e.reason, e.detail)
        except Exception as e:
            log.exception("cancel failed")
            self._count(R.INTERNAL)
            return _reply(False, R.INTERNAL, type(e).__name__)
        if not res.cancelled:
            self._count(res.reason)
            return _reply(
                False,
                res.reason,
                f"goal {gid} is {res.state or 'not known'}",
                goal_id=gid,
                state=res.state,
            )
        with self._lock:
            self.cancelled += 1
        return _reply(True, goal_id=gid, state=res.state)

    # -- history --------------------------------------------------------------------------
    def history(self, since: Any, limit: Any = HISTORY_PAGE_MAX) -> dict:
        """Reply to ``status/history?since=N[;limit=M]``: status changes with seq > N."""
        try:
            since_i, limit_i = int(since or 0), int(limit or HISTORY_PAGE_MAX)
            if not 0 <= since_i < 2**63 or not 1 <= limit_i <= HISTORY_PAGE_MAX:
                raise ValueError  # 2**63: SQLite's integer range (seq numbers never get there)
        except (TypeError, ValueError):
            return _reply(
                False,
                R.BAD_VALUE,
                f"since must be an integer in [0, 2^63), limit in [1, {HISTORY_PAGE_MAX}]",
            )
        try:
            rows = self.queue.statuses_since(since_i, limit_i + 1)
            last = self.queue.last_seq()
        except Exception as e:
            log.exception("history failed")
            return _reply(False, R.INTERNAL, type(e).__name__)
        more = len(rows) > limit_i
        return _reply(
            True,
            statuses=[status_dict(seq, st) for seq, st in rows[:limit_i]],
            last_seq=last,
            more=more,
        )


def status_dict(seq: int, st) -> dict:
    """A status change as sent on ``status`` and in history replies."""
    return {
        "v": PROTOCOL_VERSION,
        "seq": seq,
        "goal_id": st.goal_id,
        "state": st.state,
        "stamp": st.stamp,
        "reason": st.reason,
    }


def _reply(ok: bool, reason: str = "", detail: str = "", **kw: Any) -> dict:
    return {"v": PROTOCOL_VERSION, "ok": ok, "reason": reason, "detail": detail, **kw}

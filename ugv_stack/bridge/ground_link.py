"""The ground-station link over zenoh (protocol v1, ``docs/protocol.md``): both ends.

:class:`OnboardLink` (robot) declares the submit / cancel / history queryables, publishes every
status change of its :class:`~ugv_stack.goals.queue.GoalQueue` (read from the durable log, so
changes made by the runtime through the queue are published too) and telemetry at ~2 Hz, and
holds a liveliness token. Payload handling is :class:`~ugv_stack.goals.intake.GoalIntake`, which
never raises: a malformed message gets a reject reply and a counter bump, never a crash.

:class:`GroundClient` (ground station) signs and sends goals and cancels, pages the status
history, follows status (live + history catch-up) and telemetry, and checks robot presence.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from ugv_stack.bridge.keys import LinkKeys
from ugv_stack.field import FieldMap
from ugv_stack.goals.intake import PROTOCOL_VERSION, GoalIntake, status_dict
from ugv_stack.goals.queue import GoalQueue
from ugv_stack.goals.schema import DEFAULT_CLEARANCE_M, GOAL_SCHEMA
from ugv_stack.goals.signing import KIND_CANCEL, KIND_SUBMIT, Signer, Verifier
from ugv_stack.messages import GoalStatus

log = logging.getLogger(__name__)
TELEMETRY_HZ = 2.0
TelemetrySource = Callable[[], dict]


def _json_default(o: Any) -> Any:
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    if hasattr(o, "tolist"):  # numpy scalars and arrays
        return o.tolist()
    return str(o)


def dumps(obj: Any) -> bytes:
    return json.dumps(obj, default=_json_default, separators=(",", ":")).encode()


class OnboardLink:
    """The robot's end of the link; declares everything on construction, ``close()`` undoes it.

    ``set_telemetry_source(fn)``: ``fn()`` returns a dict with any of ``pose`` (Pose2D or
    ``{"x", "y", "yaw"}`` [m, rad], field frame), ``speed`` [m/s], ``goal`` (goal_id),
    ``safety`` (the supervisor's state) and ``queue`` (pending goals); missing members are
    filled from the queue.
    """

    def __init__(
        self,
        session,
        keys: LinkKeys,
        queue: GoalQueue,
        verifier: Verifier,
        field: FieldMap,
        *,
        clock: Callable[[], float] = time.time,
        telemetry_hz: float = TELEMETRY_HZ,
        status_poll_s: float = 0.05,
        clearance_m: float = DEFAULT_CLEARANCE_M,
    ) -> None:
        self.session = session
        self.keys = keys
        self.queue = queue
        self.field = field
        self.intake = GoalIntake(queue, verifier, field, clock=clock, clearance_m=clearance_m)
        self._clock = clock
        self._period = 1.0 / telemetry_hz if telemetry_hz > 0 else None
        self._poll = status_poll_s
        self._source: TelemetrySource | None = None
        self._telemetry_seq = 0
        self._status_lock = threading.Lock()
        self._published_seq = queue.last_seq()  # older changes are served by history
        self._stop = threading.Event()
        self._status_pub = session.declare_publisher(keys.status)
        self._telemetry_pub = session.declare_publisher(keys.telemetry)
        self._queryables = [
            session.declare_queryable(keys.goal_submit, self._on_submit, complete=True),
            session.declare_queryable(keys.goal_cancel, self._on_cancel, complete=True),
            session.declare_queryable(keys.status_history, self._on_history, complete=True),
        ]
        self._token = session.liveliness().declare_token(keys.alive)
        self._thread = threading.Thread(target=self._loop, name="onboard-link", daemon=True)
        self._thread.start()

    # -- the runtime's interface -----------------------------------------------------------
    def set_telemetry_source(self, fn: TelemetrySource | None) -> None:
        self._source = fn

    def publish_status(self, goal_id: str, state: str, reason: str = "") -> bool:
        """Record a state change in the queue and publish it now; False if not allowed."""
        ok = self.queue.set_state(goal_id, state, reason)
        self.flush_status()
        return ok

    def flush_status(self) -> int:
        """Publish the queue's status changes not yet published; returns how many."""
        with self._status_lock:
            rows = self.queue.statuses_since(self._published_seq)
            for seq, st in rows:
                self._status_pub.put(dumps(status_dict(seq, st)))
                self._published_seq = seq
        return len(rows)

    def counters(self) -> dict:
        return self.intake.counters()

    def telemetry(self) -> dict:
        """The telemetry message that would be published now."""
        active = self.queue.active()
        msg: dict[str, Any] = {
            "pose": None,
            "speed": 0.0,
            "goal": None if active is None else active.goal_id,
            "safety": "unknown",
            "queue": self.queue.pending_count(),
        }
        if self._source is not None:
            try:
                msg.update(self._source() or {})
            except Exception as e:  # a broken source must not stop the link
                log.exception("telemetry source failed")
                msg["safety"] = f"telemetry_error: {type(e).__name__}"
        self._telemetry_seq += 1
        return {
            "v": PROTOCOL_VERSION,
            "robot": self.keys.robot,
            "seq": self._telemetry_seq,
            "stamp": self._clock(),
            **msg,
            "link": self.intake.counters(),
        }

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for q in self._queryables:
            _quiet(q.undeclare)
        _quiet(self._token.undeclare)
        _quiet(self._status_pub.undeclare)
        _quiet(self._telemetry_pub.undeclare)

    def __enter__(self) -> OnboardLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- zenoh callbacks (must never raise) --------------------------------------------------
    def _reply(self, query, handler: Callable[[], dict]) -> None:
        try:
            reply = handler()
        except Exception:
            log.exception("link handler failed")
            reply = {"v": PROTOCOL_VERSION, "ok": False, "reason": "internal", "detail": ""}
        try:
            query.reply(query.key_expr, dumps(reply))
        except Exception:
            log.exception("reply failed")

    @staticmethod
    def _payload(query) -> bytes:
        p = query.payload
        return b"" if p is None else p.to_bytes()

    def _on_submit(self, query) -> None:
        self._reply(query, lambda: self.intake.submit(self._payload(query)))
        _quiet(self.flush_status)

    def _on_cancel(self, query) -> None:
        self._reply(query, lambda: self.intake.cancel(self._payload(query)))
        _quiet(self.flush_status)

    def _on_history(self, query) -> None:
        def handle() -> dict:
            params = query.parameters
            return self.intake.history(params.get("since"), params.get("limit"))

        self._reply(query, handle)

    def _loop(self) -> None:
        next_tel = time.monotonic()
        while not self._stop.wait(self._poll):
            _quiet(self.flush_status)
            if self._period is not None and time.monotonic() >= next_tel:
                next_tel += self._period
                if time.monotonic() > next_tel:  # fell behind: do not burst
                    next_tel = time.monotonic() + self._period
                try:
                    self._telemetry_pub.put(dumps(self.telemetry()))
                except Exception:
                    log.exception("telemetry publish failed")


def _quiet(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except Exception:
        log.exception("ignored error in %s", getattr(fn, "__name__", fn))


# -- ground side --------------------------------------------------------------------------
@dataclass(frozen=True)
class Ack:
    """The robot's answer for one goal; ``reason`` is a protocol reject code or ``timeout``."""

    goal_id: str | None
    accepted: bool
    duplicate: bool = False
    reason: str = ""
    detail: str = ""
    state: str = ""
    latency_ms: float = 0.0


@dataclass(frozen=True)
class CancelAck:
    goal_id: str
    cancelled: bool
    state: str | None = None
    reason: str = ""
    detail: str = ""


def _first_reply(handler) -> dict | None:
    for reply in handler:
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return None
    return None


class GroundClient:
    """The ground station's end: ``send``, ``cancel``, ``history``, subscriptions, presence."""

    def __init__(
        self,
        session,
        keys: LinkKeys,
        signer: Signer,
        *,
        clock: Callable[[], float] = time.time,
        timeout_s: float = 5.0,
    ) -> None:
        self.session = session
        self.keys = keys
        self.signer = signer
        self._clock = clock
        self.timeout_s = timeout_s
        self._subs: list = []

    # -- goals ------------------------------------------------------------------------------
    def submit_raw(self, payload: bytes, timeout_s: float | None = None) -> dict | None:
        """Send any bytes to ``goal/submit``; the parsed reply, or None without one."""
        h = self.session.get(
            self.keys.goal_submit, payload=payload, timeout=timeout_s or self.timeout_s
        )
        return _first_reply(h)

    def send(
        self, goals: dict | Iterable[dict], *, window: int = 32, retries: int = 1
    ) -> list[Ack]:
        """Send goals; one :class:`Ack` per goal, in order.

        A FeatureCollection (or ``{"goals": [...]}``) goes as one message; a list of goal
        objects as one message each, ``window`` in flight. Without a reply a goal is sent again
        (fresh nonce, same goal_id: the robot acks a duplicate) up to ``retries`` times.
        """
        if isinstance(goals, dict) and (
            goals.get("type") == "FeatureCollection" or "goals" in goals
        ):
            return self._send_batch(goals, retries)
        items = [{"schema": GOAL_SCHEMA, **g} for g in goals]
        acks: list[Ack | None] = [None] * len(items)
        todo = list(range(len(items)))
        for _ in range(retries + 1):
            missed = []
            for start in range(0, len(todo), max(1, window)):
                chunk = todo[start : start + max(1, window)]
                flight = []
                for i in chunk:
                    t0 = time.perf_counter()
                    payload = self.signer.sign(KIND_SUBMIT, items[i], self._clock())
                    flight.append(
                        (
                            i,
                            t0,
                            self.session.get(
                                self.keys.goal_submit, payload=payload, timeout=self.timeout_s
                            ),
                        )
                    )
                for i, t0, h in flight:
                    rep = _first_reply(h)
                    ms = (time.perf_counter() - t0) * 1e3
                    if rep is None:
                        missed.append(i)
                        continue
                    acks[i] = _ack_from(rep, items[i].get("goal_id"), ms)
            todo = missed
            if not todo:
                break
        for i in todo:
            acks[i] = Ack(
                items[i].get("goal_id"),
                False,
                reason="timeout",
                detail=f"no reply within {self.timeout_s:g} s",
            )
        return [a for a in acks if a is not None]

    def _send_batch(self, body: dict, retries: int) -> list[Ack]:
        for _ in range(retries + 1):
            t0 = time.perf_counter()
            rep = self.submit_raw(self.signer.sign(KIND_SUBMIT, body, self._clock()))
            if rep is not None:
                ms = (time.perf_counter() - t0) * 1e3
                if not rep.get("ok"):
                    return [
                        Ack(
                            None,
                            False,
                            reason=rep.get("reason", ""),
                            detail=rep.get("detail", ""),
                            latency_ms=ms,
                        )
                    ]
                return [_ack_from(a, a.get("goal_id"), ms) for a in rep.get("acks", [])]
        return [Ack(None, False, reason="timeout", detail=f"no reply within {self.timeout_s:g} s")]

    def cancel(self, goal_id: str) -> CancelAck:
        payload = self.signer.sign(KIND_CANCEL, {"goal_id": goal_id}, self._clock())
        h = self.session.get(self.keys.goal_cancel, payload=payload, timeout=self.timeout_s)
        rep = _first_reply(h)
        if rep is None:
            return CancelAck(
                goal_id, False, None, "timeout", f"no reply within {self.timeout_s:g} s"
            )
        return CancelAck(
            goal_id,
            bool(rep.get("ok")),
            rep.get("state"),
            rep.get("reason", ""),
            rep.get("detail", ""),
        )

    # -- status -----------------------------------------------------------------------------
    def history_page(self, since: int, limit: int | None = None) -> dict | None:
        h = self.session.get(self.keys.history_selector(since, limit), timeout=self.timeout_s)
        return _first_reply(h)

    def history(self, since: int = 0) -> list[tuple[int, GoalStatus]]:
        """Every status change with seq > ``since`` (pages followed); raises TimeoutError."""
        out: list[tuple[int, GoalStatus]] = []
        while True:
            rep = self.history_page(since)
            if rep is None:
                raise TimeoutError(f"no history reply from {self.keys.status_history}")
            if not rep.get("ok"):
                raise ValueError(f"history refused: {rep.get('reason')}: {rep.get('detail')}")
            for s in rep.get("statuses", []):
                out.append((s["seq"], _status_from(s)))
                since = s["seq"]
            if not rep.get("more"):
                return out

    def subscribe_status(self, cb: Callable[[int, GoalStatus], None]):
        """Live status changes: ``cb(seq, GoalStatus)`` (see :meth:`follow_status` for gaps)."""

        def on_sample(sample) -> None:
            try:
                s = json.loads(sample.payload.to_bytes())
                st = _status_from(s)
            except Exception:
                log.warning("malformed status sample ignored")
                return
            cb(s["seq"], st)

        sub = self.session.declare_subscriber(self.keys.status, on_sample)
        self._subs.append(sub)
        return sub

    def follow_status(
        self, cb: Callable[[int, GoalStatus], None], since: int = 0, resync_s: float = 2.0
    ):
        """Every status change with seq > ``since`` exactly once and in order, live or missed."""
        return StatusFollower(self, cb, since, resync_s)

    def subscribe_telemetry(self, cb: Callable[[dict], None]):
        def on_sample(sample) -> None:
            try:
                msg = json.loads(sample.payload.to_bytes())
            except ValueError:
                log.warning("malformed telemetry sample ignored")
                return
            cb(msg)

        sub = self.session.declare_subscriber(self.keys.telemetry, on_sample)
        self._subs.append(sub)
        return sub

    # -- presence ---------------------------------------------------------------------------
    def robot_alive(self, timeout_s: float = 1.0) -> bool:
        """True if the robot's liveliness token is present."""
        replies = self.session.liveliness().get(self.keys.alive, timeout=timeout_s)
        return any(r.ok is not None for r in replies)

    def wait_alive(self, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            if self.robot_alive(timeout_s=min(1.0, max(0.1, deadline - time.monotonic()))):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def unsubscribe(self, sub) -> None:
        """Undeclare a subscriber made by this client (once)."""
        if sub in self._subs:
            self._subs.remove(sub)
            _quiet(sub.undeclare)

    def close(self) -> None:
        for s in list(self._subs):
            self.unsubscribe(s)


class StatusFollower:
    """Live status plus history catch-up: on a gap, on the robot's return and every ``resync_s``."""

    def __init__(
        self,
        client: GroundClient,
        cb: Callable[[int, GoalStatus], None],
        since: int,
        resync_s: float,
    ) -> None:
        self._client, self._cb = client, cb
        self.last_seq = int(since)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._resync_s = resync_s
        self._sub = client.subscribe_status(self._on_live)
        self._alive = client.session.liveliness().declare_subscriber(
            client.keys.alive, lambda s: self._wake.set()
        )
        self._thread = threading.Thread(target=self._run, name="status-follower", daemon=True)
        self._thread.start()
        self._wake.set()

    def _deliver(self, seq: int, st: GoalStatus) -> None:
        if seq == self.last_seq + 1:
            self.last_seq = seq
            try:
                self._cb(seq, st)
            except Exception:
                log.exception("status callback failed")

    def _on_live(self, seq: int, st: GoalStatus) -> None:
        with self._lock:
            if seq > self.last_seq + 1:
                self._wake.set()  # missed some: fetch them from history
                return
            self._deliver(seq, st)

    def sync(self) -> None:
        """Fetch and deliver everything after ``last_seq`` now."""
        rows = self._client.history(self.last_seq)
        with self._lock:
            for seq, st in rows:
                self._deliver(seq, st)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self._resync_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.sync()
            except (TimeoutError, ValueError) as e:
                log.debug("status resync: %s", e)
            except Exception:
                log.exception("status resync failed")

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        self._client.unsubscribe(self._sub)
        _quiet(self._alive.undeclare)


def _status_from(s: dict) -> GoalStatus:
    return GoalStatus(s["goal_id"], s["state"], float(s["stamp"]), s.get("reason", ""))


def _ack_from(rep: dict, goal_id: str | None, ms: float) -> Ack:
    if "acks" in rep:  # a whole-message reply for a single goal
        if not rep.get("ok") or not rep["acks"]:
            return Ack(
                goal_id,
                False,
                reason=rep.get("reason", ""),
                detail=rep.get("detail", ""),
                latency_ms=ms,
            )
        rep = rep["acks"][0]
    return Ack(
        rep.get("goal_id") or goal_id,
        bool(rep.get("accepted")),
        bool(rep.get("duplicate")),
        rep.get("reason", ""),
        rep.get("detail", ""),
        rep.get("state", ""),
        ms,
    )

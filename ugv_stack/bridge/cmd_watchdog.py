"""A /cmd_vel watchdog on the robot: the base stops when its commands stop.

A TurtleBot3 base keeps driving on the last /cmd_vel it received. If the onboard service is
killed (SIGKILL, out of memory) or its link to the robot's zenoh router drops, no stop command
follows, and the robot drives on into plants or people: the supervisor's own watchdogs cannot
help, because they live in the process that died. This watchdog is a second, tiny process on the
robot's computer, beside turtlebot3_node and its router. It listens to /cmd_vel as a ROS
subscriber would, and when no command has come from anyone else for ``timeout_s`` it publishes
zero commands every ``period_s`` for ``hold_s`` (the base then holds zero), then falls silent
until commands come again. The same rule covers a teleop that dies.

:class:`WatchdogCore` is the decision, pure (times passed in); :class:`CmdWatchdog` is its I/O
over rmw_zenoh's wire format (:mod:`ugv_stack.bridge.rmw_zenoh`). Only a command a ROS
subscriber would act on, and that is sane, counts as one: a sample with a valid 33-byte
attachment and a payload that decodes to finite velocities. A sample without an attachment, or
one that does not decode, is dropped by a ROS subscriber too: counted as malformed, ignored. A
command with NaN or infinite velocities is one a ROS base may act on: it counts as silence, and
while such commands keep coming the zeros keep going (the hold restarts at each). Zeros from a
watchdog (this one or another: their GIDs start with :data:`WATCHDOG_GID_PREFIX`) are not
commands, so two watchdogs on one robot do not keep each other going.

Nav2's collision monitor publishes zeros for ``stop_pub_timeout`` after a stop and runs only when
a command arrives (../shared/reference/safety_anchors.md): silent upstream, it leaves the base
on its last command. This one runs on its own clock and acts on silence.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from ugv_stack.bridge.rmw_zenoh import (
    CMD_TOPIC,
    GID_LEN,
    WATCHDOG_NODE,
    RosCodec,
    TopicSpec,
    attachment,
    check_cmd_type,
    declare_graph,
    parse_attachment,
    ros_namespace,
    topic_key,
)
from ugv_stack.messages import Twist

TIMEOUT_S = 0.5  # silence on /cmd_vel that stops the base [s] (the service sends every 0.1 s)
MIN_TIMEOUT_S = 0.2  # shorter would put zeros between a live service's commands [s]
PERIOD_S = 0.1  # zero commands are sent this often while stopping [s]
HOLD_S = 2.0  # and for this long after the silence began [s]; then the base holds zero
WATCHDOG_GID_PREFIX = b"ugvWD"  # the first bytes of every watchdog's GID (the rest random)


@dataclass
class WatchdogEvent:
    """What the watchdog did at ``t`` [s]: ``silence`` (zeros start), ``resumed`` (commands
    came back), ``held`` (zeros sent for ``hold_s``; the watchdog falls silent),
    ``bad_command`` (a NaN or infinite command after ``held``: zeros again)."""

    kind: str
    t: float
    detail: dict = field(default_factory=dict)


class WatchdogCore:
    """The decision: given when commands came, whether to send a zero now.

    Starts as if a command had come at ``t0``: a base that was moving when the watchdog started
    is stopped ``timeout_s`` later unless commands keep coming.
    """

    def __init__(
        self,
        t0: float,
        *,
        timeout_s: float = TIMEOUT_S,
        period_s: float = PERIOD_S,
        hold_s: float = HOLD_S,
    ) -> None:
        for name, v in (("timeout_s", timeout_s), ("period_s", period_s), ("hold_s", hold_s)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"watchdog {name} must be a positive number of seconds, got {v}")
        if timeout_s < 2.0 * period_s:
            raise ValueError(
                f"watchdog timeout_s {timeout_s} s is shorter than two periods ({2 * period_s} s)"
            )
        self.timeout_s, self.period_s, self.hold_s = timeout_s, period_s, hold_s
        self.last_cmd_t = t0
        self.last_cmd: tuple[float, float] | None = None  # (v [m/s], w [rad/s])
        self.stopping_since: float | None = None  # when the zeros began (None: not stopping)
        self.last_zero_t = -math.inf
        self.held = False  # zeros sent for hold_s since the last command
        self.events: list[WatchdogEvent] = []

    def command(self, t: float, v: float, w: float) -> None:
        """A valid command from another publisher arrived at ``t`` [s]."""
        if self.stopping_since is not None or self.held:
            self.events.append(WatchdogEvent("resumed", t, {"silent_s": t - self.last_cmd_t}))
        self.last_cmd_t, self.last_cmd = max(self.last_cmd_t, t), (v, w)
        self.stopping_since, self.held = None, False

    def bad_command(self, t: float) -> None:
        """A command the base may act on but must not (NaN or infinite velocities) arrived at
        ``t`` [s]: no command for the timeout, and zeros for ``hold_s`` after the last such."""
        if self.held:
            self.held = False
            self.events.append(WatchdogEvent("bad_command", t, {}))
        if self.stopping_since is not None:
            self.stopping_since = t  # the hold counts from the last bad command

    def tick(self, t: float) -> bool:
        """True when a zero command should be sent at ``t`` [s]."""
        if self.held or t - self.last_cmd_t <= self.timeout_s:
            return False
        if self.stopping_since is None:
            self.stopping_since = t
            self.events.append(
                WatchdogEvent(
                    "silence",
                    t,
                    {"silent_s": t - self.last_cmd_t, "last_command": self.last_cmd},
                )
            )
        if t - self.stopping_since >= self.hold_s:
            self.held, self.stopping_since = True, None
            self.events.append(WatchdogEvent("held", t, {"hold_s": self.hold_s}))
            return False
        if t - self.last_zero_t >= self.period_s - 1e-9:
            self.last_zero_t = t
            return True
        return False


@dataclass
class WatchdogCounters:
    commands: int = 0  # valid commands from other publishers
    malformed: int = 0  # no or bad attachment, or undecodable (a ROS subscriber drops them)
    bad_commands: int = 0  # decoded, but NaN or infinite velocities (countered with zeros)
    zeros: int = 0  # zero commands published
    stops: int = 0  # silences acted on
    report_errors: int = 0  # events the on_event callback failed to take


class CmdWatchdog:
    """The watchdog on an open zenoh ``session`` (a client of the robot's router).

    ``run(stop)`` loops until the event is set; ``clock`` is monotonic time [s] for the
    decision, ``wall`` the attachments' and stamps' wall time [s].
    """

    def __init__(
        self,
        session,
        *,
        domain: int = 0,
        namespace: str = "",
        cmd_type: str = CMD_TOPIC.msgtype,
        timeout_s: float = TIMEOUT_S,
        period_s: float = PERIOD_S,
        hold_s: float = HOLD_S,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        on_event: Callable[[WatchdogEvent], None] | None = None,
    ) -> None:
        namespace = ros_namespace(namespace)
        self.spec = TopicSpec(namespace + CMD_TOPIC.name, check_cmd_type(cmd_type))
        self.clock, self.wall, self.on_event = clock, wall, on_event
        self.core = WatchdogCore(clock(), timeout_s=timeout_s, period_s=period_s, hold_s=hold_s)
        self.counters = WatchdogCounters()
        self.codec = RosCodec()
        self._lock = threading.Lock()
        self._gid = WATCHDOG_GID_PREFIX + os.urandom(GID_LEN - len(WATCHDOG_GID_PREFIX))
        self._seq = itertools.count(1)
        key = topic_key(domain, self.spec.name, cmd_type)
        self._pub = session.declare_publisher(key)
        self._sub = session.declare_subscriber(key, self._on_sample)
        self._tokens = declare_graph(
            session, domain, namespace, WATCHDOG_NODE, (("MS", self.spec), ("MP", self.spec))
        )

    def _on_sample(self, sample) -> None:  # a zenoh thread: never raise
        try:
            att = sample.attachment
            if att is None:
                raise ValueError("no attachment")
            _, _, gid = parse_attachment(att.to_bytes())
            if gid.startswith(WATCHDOG_GID_PREFIX):
                return  # a watchdog's zero (ours or another's)
            cmd = self.codec.decode(self.spec.msgtype, sample.payload.to_bytes(), self.wall())
        except Exception:  # noqa: BLE001 - what a ROS subscriber drops too
            with self._lock:
                self.counters.malformed += 1
            return
        with self._lock:
            if cmd.is_finite():
                self.counters.commands += 1
                self.core.command(self.clock(), float(cmd.v), float(cmd.w))
            else:
                self.counters.bad_commands += 1
                self.core.bad_command(self.clock())

    def step(self) -> bool:
        """One decision now; publishes a zero when it says so, before anything else (reporting
        the events cannot delay or prevent it). True if one was sent."""
        with self._lock:  # decided and sent together: no command can slip in between
            send = self.core.tick(self.clock())
            events, self.core.events = self.core.events, []
            if send:  # (our own zero's callback returns before taking the lock)
                self._send_zero()
        for e in events:
            if e.kind == "silence":
                self.counters.stops += 1
            if self.on_event is not None:
                try:
                    self.on_event(e)
                except Exception:  # noqa: BLE001 - reporting never stops the watchdog
                    self.counters.report_errors += 1
        return send

    def _send_zero(self) -> None:
        now = self.wall()
        payload = self.codec.twist(Twist(0.0, 0.0, now), self.spec.msgtype)
        self._pub.put(payload, attachment=attachment(next(self._seq), int(now * 1e9), self._gid))
        self.counters.zeros += 1

    def run(self, stop: threading.Event) -> None:
        """Decide every ``period_s / 2`` until ``stop`` is set."""
        dt = self.core.period_s / 2.0
        while not stop.wait(dt):
            self.step()

    def close(self) -> None:
        for x in (self._sub, self._pub, *self._tokens):
            try:
                x.undeclare()
            except Exception:  # noqa: BLE001 - already closed with the session
                pass

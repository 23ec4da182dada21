"""``ugv-stack watchdog``: stop the base when /cmd_vel falls silent (run it on the robot).

A second process beside turtlebot3_node, connected to the robot's zenoh router like ``run
--ros``: when no command has come for ``--timeout`` seconds (the service crashed, was killed, or
lost its link), it sends zero commands for ``--hold`` seconds, so a base that keeps its last
command stops (:mod:`ugv_stack.bridge.cmd_watchdog`). Prints one JSON line per event (``ready``,
``silence``, ``resumed``, ``held``) and a final ``stopped`` line with its counts. Stop it with
Ctrl-C or SIGTERM; ``--duration`` ends it after that many seconds.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

from ugv_stack.errors import UserError


def _seconds(text: str, low: float = 0.0) -> float:
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    if v < low:
        raise argparse.ArgumentTypeError(
            f"{text} s is too short: at least {low} s (the service sends a command every 0.1 s)"
        )
    return v


def _timeout(text: str) -> float:
    from ugv_stack.bridge.cmd_watchdog import MIN_TIMEOUT_S

    return _seconds(text, MIN_TIMEOUT_S)


def register(sub: argparse._SubParsersAction) -> None:
    from ugv_stack.bridge.cmd_watchdog import HOLD_S, TIMEOUT_S
    from ugv_stack.commands.argtypes import nonneg_int
    from ugv_stack.commands.onboard import ROS_ROUTER

    p = sub.add_parser(
        "watchdog",
        help="on the robot: stop the base when /cmd_vel falls silent",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument(
        "--ros-connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"the robot's zenoh router, repeatable (default {ROS_ROUTER})",
    )
    p.add_argument(
        "--domain", type=nonneg_int, default=None, help="ROS domain id (default: $ROS_DOMAIN_ID)"
    )
    p.add_argument("--namespace", default="", help="the robot's ROS namespace (default none)")
    p.add_argument(
        "--ros-config", default=None, metavar="FILE", help="zenoh JSON5 config (TLS, ACL)"
    )
    p.add_argument(
        "--cmd-type",
        choices=["stamped", "plain"],
        default="stamped",
        help="/cmd_vel as TwistStamped (default) or Twist, as the base subscribes",
    )
    p.add_argument(
        "--timeout",
        type=_timeout,
        default=TIMEOUT_S,
        help=f"silence that stops the base [s] (default {TIMEOUT_S})",
    )
    p.add_argument(
        "--hold",
        type=_seconds,
        default=HOLD_S,
        help=f"send zeros this long after a silence [s] (default {HOLD_S})",
    )
    p.add_argument("--duration", type=_seconds, default=None, help="end after this long [s]")
    p.set_defaults(func=_run)


class _Reporter:
    """JSON lines on stdout from a thread of its own: the watchdog's loop never waits for, or
    fails on, its stdout (a full pipe nobody reads, a closed one)."""

    def __init__(self) -> None:
        import queue

        self._q: queue.Queue = queue.Queue(maxsize=1000)
        self.broken = False
        self._t = threading.Thread(target=self._write, name="watchdog-report", daemon=True)
        self._t.start()

    def __call__(self, event: str, **kw) -> None:
        import queue

        try:
            self._q.put_nowait(json.dumps({"event": event, **kw}))
        except queue.Full:
            pass  # nobody reads: drop the line, never the watchdog

    def _write(self) -> None:
        while True:
            line = self._q.get()
            if line is None:
                return
            if self.broken:
                continue
            try:
                print(line, flush=True)
            except (OSError, ValueError):  # a closed or broken stdout
                self.broken = True

    def close(self, timeout: float = 2.0) -> None:
        """Let the writer finish what it can within ``timeout`` [s]; never blocks longer (a
        reader that stopped reading must not hold up the exit)."""
        import queue

        while True:
            try:
                self._q.put_nowait(None)
                break
            except queue.Full:
                try:
                    self._q.get_nowait()  # drop the oldest line to make room for the end
                except queue.Empty:
                    pass
        self._t.join(timeout)


def _run(a: argparse.Namespace) -> int:
    import time

    from ugv_stack.bridge.cmd_watchdog import CmdWatchdog, WatchdogCounters
    from ugv_stack.bridge.rmw_zenoh import CMD_TYPES
    from ugv_stack.commands.onboard import (
        ROS_ROUTER,
        check_cmd_subscribers_later,
        connect_router,
        namespace_arg,
        ros_domain,
    )

    domain = ros_domain(a.domain)
    namespace_arg(a.namespace)  # before waiting for a router (as are the endpoints, below)
    endpoints = a.ros_connect or [ROS_ROUTER]
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in _SIGNALS}
    report = _Reporter()
    t0 = time.monotonic()
    if a.duration is not None:  # counted from the start, router or not
        timer = threading.Timer(a.duration, stop.set)
        timer.daemon = True
        timer.start()
    counters = WatchdogCounters()
    started = False  # a failed start (a bad config file) prints its error, not "stopped"
    try:
        session = connect_router(a, endpoints, stop)
        started = True
        if session is None:
            return 0
        try:
            try:
                dog = CmdWatchdog(
                    session,
                    domain=domain,
                    namespace=a.namespace,
                    cmd_type=CMD_TYPES[a.cmd_type],
                    timeout_s=a.timeout,
                    hold_s=a.hold,
                    on_event=lambda e: report(e.kind, **e.detail),
                )
            except ValueError as e:
                raise UserError(str(e)) from None
            counters = dog.counters
            report("ready", domain=domain, topic=dog.spec.name, timeout_s=a.timeout, hold_s=a.hold)
            check_cmd_subscribers_later(
                session, domain, dog.spec.name, dog.spec.msgtype, stop, report=report
            )
            try:
                dog.run(stop)
            finally:
                dog.close()
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        c = counters
        if started:  # the final line, also when stopped while waiting for the router
            report(
                "stopped",
                run_s=round(time.monotonic() - t0, 1),
                commands=c.commands,
                malformed=c.malformed,
                bad_commands=c.bad_commands,
                stops=c.stops,
                zeros=c.zeros,
            )
        report.close()
    return 0


_SIGNALS = (signal.SIGINT, signal.SIGTERM)

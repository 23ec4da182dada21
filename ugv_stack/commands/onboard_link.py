"""``ugv-stack link serve``: the robot's end of the ground-station link, standalone.

Runs the durable goal queue, the submit / cancel / history queryables, status and telemetry
publishers and the liveliness token until SIGINT or SIGTERM. Without a robot it stores and
acknowledges goals (``--dry-run`` also works through them with a straight-line point).
:func:`open_onboard_link` is the same wiring for the onboard runtime to reuse.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ugv_stack.commands.argtypes import nonneg, positive
from ugv_stack.errors import UserError


@dataclass
class LinkHandle:
    """What :func:`open_onboard_link` started; ``close()`` stops it in reverse order."""

    session: object
    queue: object
    link: object

    def close(self) -> None:
        self.link.close()
        self.session.close()
        self.queue.close()

    def __enter__(self) -> LinkHandle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


MAX_TELEMETRY_HZ = 50.0  # faster telemetry only loads the radio link [Hz]


def open_onboard_link(
    *,
    robot: str,
    field,
    db: str | Path,
    key: str | Path | bytes,
    conf=None,
    prefix: str | None = None,
    preempt: bool = False,
    max_skew_s: float | None = None,
    telemetry_hz: float = 2.0,
    telemetry_source: Callable[[], dict] | None = None,
    clock: Callable[[], float] = time.time,
) -> LinkHandle:
    """Open queue, zenoh session and :class:`OnboardLink` for ``robot``.

    ``field`` is a FieldMap or a YAML path; ``key`` a key file path (checked: mode 0600) or the
    key bytes; ``conf`` a zenoh Config (default: peer listening on tcp/127.0.0.1:7447);
    ``prefix`` defaults to ``farm/<field name>``.
    """
    from ugv_stack.bridge.ground_link import OnboardLink
    from ugv_stack.bridge.keys import LinkKeys, prefix_for_field
    from ugv_stack.bridge.zenoh_session import DEFAULT_ENDPOINT, make_config, open_session
    from ugv_stack.field import FieldMap, load_field
    from ugv_stack.goals.queue import GoalQueue
    from ugv_stack.goals.signing import DEFAULT_MAX_SKEW_S, Verifier, load_key

    fm = field if isinstance(field, FieldMap) else load_field(field)
    secret = key if isinstance(key, bytes) else load_key(key)
    keys = LinkKeys(robot, prefix or prefix_for_field(fm.name))
    verifier = Verifier(secret, robot, DEFAULT_MAX_SKEW_S if max_skew_s is None else max_skew_s)
    queue = GoalQueue(db, preempt=preempt, clock=clock)
    try:
        session = open_session(conf if conf is not None else make_config(listen=[DEFAULT_ENDPOINT]))
    except BaseException:
        queue.close()
        raise
    try:
        link = OnboardLink(
            session, keys, queue, verifier, fm, clock=clock, telemetry_hz=telemetry_hz
        )
    except BaseException:
        session.close()
        queue.close()
        raise
    link.set_telemetry_source(telemetry_source)
    return LinkHandle(session, queue, link)


def register(sub: argparse._SubParsersAction) -> None:
    from ugv_stack.bridge.zenoh_session import DEFAULT_ENDPOINT, add_session_args

    p = sub.add_parser("link", help="the onboard end of the ground-station link")
    lsub = p.add_subparsers(dest="link_cmd", metavar="ACTION", required=True)
    s = lsub.add_parser("serve", help="store and acknowledge goals, publish status and telemetry")
    s.add_argument("--robot", required=True, help="robot name (key-expression chunk)")
    s.add_argument("--field", default=None, help="field map YAML (default: the demo field)")
    s.add_argument("--db", required=True, help="SQLite goal queue file (created if missing)")
    s.add_argument(
        "--key", default=None, help="key file (default ~/.config/ugv-stack/keys/ROBOT.key)"
    )
    s.add_argument("--prefix", default=None, help="key prefix (default farm/<field name>)")
    s.add_argument(
        "--preempt", action="store_true", help="higher priority pre-empts the active goal"
    )
    s.add_argument(
        "--max-skew", type=positive, default=None, metavar="S", help="clock skew limit [s]"
    )
    s.add_argument(
        "--telemetry-hz", type=positive, default=2.0, help="telemetry rate [Hz] (default 2)"
    )
    s.add_argument(
        "--dry-run",
        action="store_true",
        help="no robot: work through the queue with a point moving in straight lines",
    )
    s.add_argument("--dry-run-speed", type=positive, default=0.5, metavar="M_S", help="[m/s]")
    s.add_argument("--dry-run-spray", type=nonneg, default=1.0, metavar="S", help="spray time [s]")
    add_session_args(s, listen=[DEFAULT_ENDPOINT])
    s.set_defaults(func=_serve)


def _serve(a: argparse.Namespace) -> int:
    import logging

    from ugv_stack.bridge.zenoh_session import config_from_args
    from ugv_stack.field import DEMO_FIELD
    from ugv_stack.goals.signing import default_key_path

    if a.telemetry_hz > MAX_TELEMETRY_HZ:
        raise UserError(f"--telemetry-hz: at most {MAX_TELEMETRY_HZ:g} Hz, got {a.telemetry_hz:g}")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    handle = open_onboard_link(
        robot=a.robot,
        field=a.field or DEMO_FIELD,
        db=a.db,
        key=a.key or default_key_path(a.robot),
        conf=config_from_args(a),
        prefix=a.prefix,
        preempt=a.preempt,
        max_skew_s=a.max_skew,
        telemetry_hz=a.telemetry_hz,
    )
    worker = None
    if a.dry_run:
        from ugv_stack.goals.dry_run import DryRunWorker

        worker = DryRunWorker(handle.queue, speed=a.dry_run_speed, spray_s=a.dry_run_spray)
        handle.link.set_telemetry_source(worker.telemetry)
    keys = handle.link.keys
    if a.prefix is None:
        from ugv_stack.bridge.keys import DEFAULT_PREFIX_ROOT

        name = handle.link.field.name
        if keys.prefix != f"{DEFAULT_PREFIX_ROOT}/{name}":  # not a key chunk: renamed
            print(
                f"ugv-stack: note: field name {name!r} is not a key chunk; serving under "
                f"prefix {keys.prefix} (give ground commands --prefix {keys.prefix})",
                file=sys.stderr,
                flush=True,
            )
    ready = {"event": "ready", "robot": a.robot, "base": keys.base, "db": str(a.db)}
    ready["prefix"] = keys.prefix
    ready["pending"] = handle.queue.pending_count()
    print(json.dumps(ready), flush=True)
    try:
        while not stop.wait(0.1):
            if worker is not None:
                try:
                    worker.step(time.time())
                except Exception as e:  # keep serving goals even if the dry run trips
                    logging.getLogger(__name__).exception("dry run: %s", e)
    finally:
        counters = handle.link.counters()
        handle.close()
        print(json.dumps({"event": "stopped", **counters}), flush=True)
    sys.stdout.flush()
    return 0

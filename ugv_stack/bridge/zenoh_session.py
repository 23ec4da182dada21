"""One place to build zenoh configs and sessions (``--mode/--connect/--listen/--config``).

Default: a peer with multicast scouting off and only the endpoints given, so two processes on
one machine find each other over ``tcp/127.0.0.1:<port>`` and nothing else. ``--config FILE``
loads a zenoh JSON5 file (TLS, access control: see ``deploy/zenoh/``); endpoints given on the
command line override the file's.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from pathlib import Path

from ugv_stack.errors import UserError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES = ("peer", "client", "router")


def zenoh_message(e: BaseException) -> str:
    """A zenoh error without Rust source locations, on one line."""
    s = str(e)
    m = re.search(r'msg: "(.*?)"', s)
    if m:
        s = m.group(1)
    s = re.split(r" at /\S+\.rs:\d+", s)[0].replace("[", "").replace("]", "")
    return " ".join(s.split()).rstrip(".! ") or type(e).__name__


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PROTOCOLS = (*_IP_PROTOCOLS, "unixsock-stream")  # the transports this zenoh build has
_ENDPOINT = re.compile(r"^([a-z][a-z0-9-]*)/([^?#]+)(?:[?#].*)?$")


def check_endpoint(endpoint: str, *, listening: bool = False) -> str:
    """A zenoh endpoint (``tcp/127.0.0.1:7447``); UserError naming what is wrong otherwise: no
    ``PROTOCOL/``, or for an IP protocol no ``HOST:PORT`` with a port of 1-65535 (0, any port,
    only to listen). zenoh itself would just keep retrying a malformed one."""
    m = _ENDPOINT.match(endpoint)
    if m is None:
        raise UserError(
            f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
        )
    proto, addr = m.groups()
    if proto not in PROTOCOLS:
        raise UserError(
            f"endpoint {endpoint!r}: protocol {proto!r} is not one of {', '.join(PROTOCOLS)}"
        )
    if proto in _IP_PROTOCOLS:
        host, sep, port = addr.rpartition(":")
        low = 0 if listening else 1
        if (
            not (sep and host and port.isascii() and port.isdigit())
            or not low <= int(port) <= 65535
        ):
            raise UserError(
                f"endpoint {endpoint!r}: expected {proto}/HOST:PORT with a port of {low}-65535"
            )
    return endpoint


def make_config(
    *,
    mode: str = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = (),
    config_file: str | Path | None = None,
    multicast: bool = False,
    retry_max_ms: int = 1000,
):
    """A ``zenoh.Config``; ``listen=None`` keeps zenoh's (or the file's) default listeners."""
    import zenoh

    if mode not in MODES:
        raise UserError(f"zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    for e in connect:
        check_endpoint(e)
    for e in listen or ():
        check_endpoint(e, listening=True)
    try:
        if config_file is not None:
            if not Path(config_file).is_file():
                raise UserError(f"{config_file}: zenoh config file not found")
            conf = zenoh.Config.from_file(str(config_file))
        else:
            conf = zenoh.Config()
            conf.insert_json5("mode", json.dumps(mode))
            conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
            conf.insert_json5(
                "connect/retry",
                json.dumps(
                    {
                        "period_init_ms": 100,
                        "period_max_ms": retry_max_ms,
                        "period_increase_factor": 2,
                    }
                ),
            )
            if listen is not None:
                conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if config_file is not None and listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except zenoh.ZError as e:
        raise UserError(f"zenoh config: {zenoh_message(e)}") from None
    return conf


def open_session(conf):
    """``zenoh.open(conf)``; a failure (port in use, no router) is a one-line UserError."""
    import zenoh

    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise UserError(f"cannot open the zenoh session: {zenoh_message(e)}") from None


def add_session_args(
    p: argparse.ArgumentParser, *, listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> None:
    """Add ``--mode --connect --listen --config`` with the given default endpoints."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default="peer", help="zenoh mode (default peer)")
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default: {', '.join(connect) or 'none'})",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default: {', '.join(listen) or 'none'})",
    )
    g.add_argument("--config", default=None, metavar="FILE", help="zenoh JSON5 config file")
    p.set_defaults(_default_listen=list(listen), _default_connect=list(connect))


def config_from_args(a: argparse.Namespace):
    """The config that :func:`add_session_args` flags describe."""
    if a.config is not None:  # the file decides, unless endpoints are given explicitly
        return make_config(config_file=a.config, connect=a.connect or (), listen=a.listen or ())
    return make_config(
        mode=a.mode,
        connect=a.connect if a.connect is not None else a._default_connect,
        listen=a.listen if a.listen is not None else a._default_listen,
    )

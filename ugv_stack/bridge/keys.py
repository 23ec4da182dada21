"""Key expressions of the ground-station link (protocol v1), under one configurable prefix.

For prefix ``farm/<field>`` and robot ``<robot>`` (base ``farm/<field>/ugv/<robot>``):

============================  ===========  ==============================================
key                           kind         payload
============================  ===========  ==============================================
``<base>/goal/submit``        queryable    signed goal envelope -> ack reply
``<base>/goal/cancel``        queryable    signed cancel envelope -> reply
``<base>/status``             publisher    one status change (seq, goal_id, state, ...)
``<base>/status/history``     queryable    ``?since=N;limit=M`` -> status changes seq > N
``<base>/telemetry``          publisher    pose, speed, goal, safety, queue (~2 Hz)
``<base>/alive``              liveliness   present while the onboard link runs
============================  ===========  ==============================================

The ROS 2 bridge (rmw_zenoh) uses keys starting with a numeric domain id (``0/cmd_vel/...``)
and ``@ros2_lv/...`` liveliness tokens, so a ``farm/...`` prefix never collides with it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ugv_stack.errors import UserError

DEFAULT_PREFIX_ROOT = "farm"
DEFAULT_FIELD = "demo-field"
DEFAULT_PREFIX = f"{DEFAULT_PREFIX_ROOT}/{DEFAULT_FIELD}"
_CHUNK = re.compile(r"^[A-Za-z0-9_.~+-]+$")  # no wildcards, $, #, ?, / or spaces


def check_chunk(value: str, what: str) -> str:
    """One key-expression chunk: a robot or field name."""
    if not isinstance(value, str) or not _CHUNK.match(value) or value.startswith("@"):
        raise UserError(f"{what} {value!r}: use letters, digits and _ . ~ + - only")
    return value


def prefix_for_field(field_name: str) -> str:
    """``farm/<field name>`` (characters outside a key chunk become ``-``)."""
    return f"{DEFAULT_PREFIX_ROOT}/{re.sub(r'[^A-Za-z0-9_.~+-]', '-', field_name) or 'field'}"


@dataclass(frozen=True)
class LinkKeys:
    """Every key of one robot's link; ``prefix`` is one or more chunks (``farm/demo-field``)."""

    robot: str
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        check_chunk(self.robot, "robot name")
        chunks = self.prefix.split("/") if isinstance(self.prefix, str) else [None]
        for c in chunks:
            check_chunk(c, f"prefix {self.prefix!r}: chunk")

    @property
    def base(self) -> str:
        return f"{self.prefix}/ugv/{self.robot}"

    @property
    def goal_submit(self) -> str:
        return f"{self.base}/goal/submit"

    @property
    def goal_cancel(self) -> str:
        return f"{self.base}/goal/cancel"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def status_history(self) -> str:
        return f"{self.base}/status/history"

    @property
    def telemetry(self) -> str:
        return f"{self.base}/telemetry"

    @property
    def alive(self) -> str:
        return f"{self.base}/alive"

    def history_selector(self, since: int, limit: int | None = None) -> str:
        sel = f"{self.status_history}?since={int(since)}"
        return sel if limit is None else f"{sel};limit={int(limit)}"


def all_robots(prefix: str, leaf: str) -> str:
    """A wildcard over every robot under ``prefix``, e.g. ``farm/f/ugv/*/telemetry``."""
    return f"{prefix}/ugv/*/{leaf}"

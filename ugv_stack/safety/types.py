"""The safety layer's vocabulary (after Nav2 collision monitor's types.hpp).

An :class:`Action` is what one rule wants: a velocity ``scale`` in [0, 1] applied to both v and
w (curvature kept), with the rule's name and a reason. The supervisor keeps the most
restrictive action (smallest scale; ties go to the more severe :class:`ActionType`) and returns
a :class:`Decision`. Each intervention (a rule becoming active) is reported once as an
:class:`Event`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

from ugv_stack.messages import Pose2D, Twist


class ActionType(IntEnum):
    """Nav2's action kinds, ordered by severity (higher is more restrictive at equal scale)."""

    NONE = 0
    LIMIT = 1
    SLOWDOWN = 2
    APPROACH = 3
    STOP = 4

    def __str__(self) -> str:
        return self.name.lower()


class Rule:
    """Rule names, as they appear in decisions, events and reports."""

    NONE = "none"
    NO_INPUT = "no_input"
    CLOCK = "clock"
    CMD_TIMEOUT = "cmd_timeout"
    BAD_COMMAND = "bad_command"
    LOOP_OVERRUN = "loop_overrun"
    SCAN_TIMEOUT = "scan_timeout"
    SCAN_INVALID = "scan_invalid"
    ODOM_TIMEOUT = "odom_timeout"
    STATE_INVALID = "state_invalid"
    GOAL_IN_PLANT = "goal_in_plant"
    PROTECTIVE_FIELD = "protective_field"
    UNKNOWN_SECTOR = "unknown_sector"
    SLOWDOWN = "slowdown"
    APPROACH = "approach"
    CROP = "crop"
    PERSON = "person"
    EVADE = "evade"
    HOLD = "hold"
    INTERNAL = "internal_error"


@dataclass(frozen=True)
class Action:
    """One rule's verdict: scale the command by ``scale`` in [0, 1] (0 = stop)."""

    type: ActionType
    scale: float
    rule: str
    reason: str

    def stricter_than(self, other: Action) -> bool:
        if self.scale != other.scale:
            return self.scale < other.scale
        return self.type > other.type


PASS = Action(ActionType.NONE, 1.0, Rule.NONE, "")


@dataclass(frozen=True)
class Event:
    """An intervention began: ``rule`` became active at ``stamp`` [s] with the robot at ``pose``."""

    rule: str
    action: ActionType
    reason: str
    stamp: float
    pose: Pose2D | None
    scale: float = 0.0


@dataclass(frozen=True)
class Decision:
    """The supervisor's output for one tick.

    ``twist`` is always finite ([m/s], [rad/s], stamped with the tick time); ``action``,
    ``rule`` and ``reason`` come from the most restrictive active rule; ``active`` lists every
    rule that acted this tick; ``events`` the interventions that began this tick.
    """

    twist: Twist
    action: ActionType
    rule: str
    reason: str
    scale: float
    active: tuple[Action, ...] = ()
    events: tuple[Event, ...] = field(default_factory=tuple)

    @property
    def stopped(self) -> bool:
        return self.action == ActionType.STOP

"""Reward functions by name. Each maps a :class:`StepState` to named terms; the reward is their sum.

``paper`` is the paper's 3-D table (= tomasvr/turtlebot3_drlnav reward "A"):

=========  ===========================================  ===========================
term       value                                        quantity
=========  ===========================================  ===========================
yaw        -|goal_angle|                                angle to the sub-goal [rad]
angular    -a1^2                                        normalised turn action [-1, 1]
distance   2 * d0 / (d0 + d) - 1                        remaining path length d [m]
obstacle   -20 if min_range < 0.22 m                    minimum scan range [m]
linear     -((0.22 - v) * 10)^2                         forward speed v [m/s]
step       -1
success    +2500 on success
failure    -2000 on any contact (crop, person, stone, fence)
=========  ===========================================  ===========================

``progress`` is a denser, smaller-scale alternative: progress along the path (10 per metre),
gentle clearance and turning penalties, up to -0.5 per step closer than 0.6 m to a person
(dynamic mode; a contact still ends the episode at -100), -0.1 per step (so standing still until the time limit
costs about as much as a crash: without it a run here settled on not moving), +100 / -100 at
the end.

``anticipate`` is ``progress`` plus a look-ahead on people (dynamic mode): up to -0.5 per step
when the robot, carrying on with this step's command, and the nearest person, walking on in a
straight line, would come closer than 0.5 m (centre to body surface) within the next 2 s. The
contact penalty only arrives when it is too late to get out of the way of a person walking up to
five times the robot's speed; this term prices the command that leads there, and it uses only
what the policy's people slots show (position and velocity now).

``cautious`` is ``progress`` with a person contact ending the episode at -300 instead of -100
(plants, stones and the fence stay at -100). With +100 for success, ``progress`` makes a person
contact cost the same as a lost spray; the raw policy's failures are almost all person contacts
and almost never time limits, so it can afford to wait more than it does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

FAILURES = ("collision", "crop_contact", "person_contact")
PERSON_SHAPING_M = 0.6  # ``progress``: closer than this to a person costs up to 0.5 per step
ANTICIPATE_M = 0.5  # ``anticipate``: predicted clearance below this costs up to 0.5 per step
ANTICIPATE_S = 2.0  # ``anticipate``: look-ahead horizon [s]
CAUTIOUS_PERSON_PENALTY = 300.0  # ``cautious``: a person contact ends the episode at minus this


@dataclass(frozen=True)
class StepState:
    """What a reward may look at after one control step.

    ``goal_angle`` [rad] to the sub-goal in the robot frame; ``action`` normalised (a0, a1);
    ``v`` commanded forward speed [m/s]; ``d`` / ``d_prev`` / ``d0`` remaining path length now,
    before the step and at the start [m]; ``min_range`` [m] of the latest scan; ``outcome``.
    """

    goal_angle: float
    action: tuple[float, float]
    v: float
    d: float
    d_prev: float
    d0: float
    min_range: float
    outcome: str | None
    person_clearance: float = math.inf  # robot centre to the nearest person's surface [m]
    # the same over the next ANTICIPATE_S, robot on this step's command, people straight on [m]
    predicted_person_clearance: float = math.inf


def paper(s: StepState) -> dict[str, float]:
    """The paper's 3-D reward table (see the module docstring)."""
    return {
        "yaw": -abs(s.goal_angle),
        "angular": -(s.action[1] ** 2),
        "distance": 2.0 * s.d0 / (s.d0 + s.d) - 1.0 if s.d0 + s.d > 0 else 1.0,
        "obstacle": -20.0 if s.min_range < 0.22 else 0.0,
        "linear": -(((0.22 - s.v) * 10.0) ** 2),
        "step": -1.0,
        "success": 2500.0 if s.outcome == "success" else 0.0,
        "failure": -2000.0 if s.outcome in FAILURES else 0.0,
    }


def progress(s: StepState) -> dict[str, float]:
    """Dense progress along the global path [10 per m], small shaping terms, +/-100 at the end."""
    return {
        "progress": 10.0 * (s.d_prev - s.d),
        "heading": -0.05 * abs(s.goal_angle) / math.pi,
        "angular": -0.02 * s.action[1] ** 2,
        "clearance": -0.5 * max(0.0, 0.3 - s.min_range) / 0.3,
        "person": -0.5 * max(0.0, PERSON_SHAPING_M - s.person_clearance) / PERSON_SHAPING_M,
        "step": -0.1,
        "success": 100.0 if s.outcome == "success" else 0.0,
        "failure": -100.0 if s.outcome in FAILURES else 0.0,
    }


def anticipate(s: StepState) -> dict[str, float]:
    """``progress`` plus a price on commands that lead into a person's way (module docstring)."""
    terms = progress(s)
    gap = max(0.0, ANTICIPATE_M - s.predicted_person_clearance)
    terms["anticipate"] = -0.5 * gap / ANTICIPATE_M
    return terms


def cautious(s: StepState) -> dict[str, float]:
    """``progress`` with a person contact at -300 (module docstring)."""
    terms = progress(s)
    if s.outcome == "person_contact":
        terms["failure"] = -CAUTIOUS_PERSON_PENALTY
    return terms


REWARDS: dict[str, Callable[[StepState], dict[str, float]]] = {
    "paper": paper,
    "progress": progress,
    "anticipate": anticipate,
    "cautious": cautious,
}


def get_reward(name: str) -> Callable[[StepState], dict[str, float]]:
    try:
        return REWARDS[name]
    except KeyError:
        raise ValueError(f"unknown reward {name!r}; choose one of {sorted(REWARDS)}") from None

"""A reactive conflict gate in front of a policy: an analysis tool, not part of the robot.

How far does a policy get whose only people decision is "stand still while driving on is
predicted to run into someone"? ``ugv-stack eval --gate-m M`` answers it: before each control
step the gate predicts, from people estimates like the onboard tracker's, the smallest clearance
[m] if the robot drives its global path at full speed and if it stands (the observation's
conflict entries, :func:`~ugv_stack.policy.observation.conflict_entries`), and it replaces the
policy's command with (0, 0) when driving comes closer than ``clear_m`` and standing is no
worse. With ``outside_only`` it does so only outside people's walkways: inside one it lets the
policy drive on, out of the walkway, since a robot that stops there is one a walker runs into.
Everything else is the policy's.

It measures a ceiling for a reactive policy on those inputs, which a learned policy with the
conflict entries could at best match: it sees people to ``range_m`` (3.5 m: the LDS-01's range;
the field's size: everyone), predicts them ``horizon_s`` ahead, in a straight line or also along
the map's walkways round their corners (``walkways``, as the supervisor does). With ``motions`` it
does what ``distill --motions`` teaches: where driving the path on is not clear, it takes the
first command of the clearest of the motion set (``ugv_stack.policy.motions``; standing is one of
them), inside walkways too, if that is clearer than the path; with ``check_command`` also where
the policy's own command, held, is not clear, if the motion is clearer than it. The robot's
safety on the robot is
the supervisor's job (``ugv_stack.safety``), not this.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np

from ugv_stack.field import FieldMap
from ugv_stack.policy.motions import (
    FIRST_COMMANDS,
    command_contact,
    motion_contacts,
    motion_entries,
    motion_rule,
)
from ugv_stack.policy.observation import DEFAULT_LAYOUT, conflict_entries, conflict_says_stop
from ugv_stack.safety.walkways import Walkways

GATE_NORM_M = 1000.0  # the entries' normalisation here: large, so they stay in metres


@dataclass(frozen=True)
class GateConfig:
    """``clear_m`` [m] stop threshold on the predicted driving clearance (footprint to body);
    ``range_m`` [m] people seen within; ``horizon_s`` [s] prediction horizon; ``walkways``
    also predict people along the map's walkways; ``outside_only`` never stop inside one;
    ``motions`` take the clearest motion instead of stopping, ``cap_m`` [m] beyond which
    motions count as equally clear, ``check_command`` also check the policy's own command,
    ``growth_mps`` [m/s] with check_command, a margin growing with the prediction time for the
    estimates' velocity error (:func:`~ugv_stack.policy.motions.motion_entries`);
    ``latest_contact`` with check_command, rank the motions by their first predicted contact
    before their clearance, and compare the command's the same way
    (:func:`~ugv_stack.policy.motions.motion_rule`)."""

    clear_m: float = 0.3
    range_m: float = 3.5
    horizon_s: float = 4.0
    walkways: bool = False
    outside_only: bool = False
    motions: bool = False
    cap_m: float = 0.5
    check_command: bool = False
    growth_mps: float = 0.0
    latest_contact: bool = False

    def __post_init__(self) -> None:
        for name, lo in (("clear_m", 0.0), ("range_m", 0.0), ("horizon_s", 0.0), ("cap_m", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"gate {name}: expected a finite number, got {v!r}")
            if v <= lo:
                raise ValueError(f"gate {name}: must be > {lo:g}, got {v!r}")
        g = self.growth_mps
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0.0 <= g < math.inf:
            raise ValueError(f"gate growth_mps: expected a finite number >= 0, got {g!r}")
        if g > 0.0 and not self.check_command:
            raise ValueError(
                "gate growth_mps: only with check_command (it widens the motions' and the "
                "command's clearances)"
            )
        if self.latest_contact is True and not self.check_command:
            raise ValueError(
                "gate latest_contact: only with check_command (it compares the command's contact)"
            )
        if self.motions and self.outside_only:
            raise ValueError("gate motions: not with outside_only (motions act inside walkways)")
        if self.check_command and not self.motions:
            raise ValueError("gate check_command: only with motions (it picks among them)")
        for name in ("walkways", "outside_only", "motions", "check_command", "latest_contact"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"gate {name}: expected true or false, got {getattr(self, name)!r}"
                )

    def to_dict(self) -> dict:
        return asdict(self)


def gate_command(
    v: float, w: float, drive_m: float, stand_m: float, clear_m: float
) -> tuple[float, float, bool]:
    """(v [m/s], w [rad/s], stopped): (0, 0, True) when driving on is predicted to come closer
    than ``clear_m`` [m] to someone (``drive_m``) and standing (``stand_m``) is no worse."""
    if conflict_says_stop(drive_m, stand_m, clear_m):
        return 0.0, 0.0, True
    return v, w, False


class ConflictGate:
    """The gate for one field: :meth:`clearances` from people estimates, then
    :func:`gate_command`; ``in_walkway(x, y)`` [m] says where the walkways are (needed with
    ``outside_only``)."""

    def __init__(
        self,
        config: GateConfig,
        field: FieldMap,
        in_walkway: Callable[[float, float], bool] | None = None,
    ) -> None:
        if config.outside_only and in_walkway is None:
            raise ValueError("gate outside_only: needs in_walkway, where the walkways are")
        self.config = config
        self.in_walkway = in_walkway
        self.layout = replace(
            DEFAULT_LAYOUT.with_conflict(True),
            people_range_m=float(config.range_m),
            conflict_horizon_s=float(config.horizon_s),
            conflict_norm_m=GATE_NORM_M,
        )
        self.walkways = Walkways(field.people) if config.walkways and field.people else None
        self.field = field

    def clearances(
        self,
        path: np.ndarray,
        index: int,
        xy: tuple[float, float],
        positions: np.ndarray,
        velocities: np.ndarray,
    ) -> tuple[float, float]:
        """Predicted clearance [m] driving ``path[index:]`` from ``xy`` and standing at ``xy``
        (``GATE_NORM_M`` when nobody is seen), field frame."""
        along = self.walkways.follow if self.walkways is not None else None
        c = conflict_entries(self.layout, path, index, xy, positions, velocities, along)
        return float(c[0]) * GATE_NORM_M, float(c[1]) * GATE_NORM_M

    def __call__(
        self,
        v: float,
        w: float,
        path: np.ndarray,
        index: int,
        xy: tuple[float, float],
        positions: np.ndarray,
        velocities: np.ndarray,
        yaw: float = 0.0,
        subgoal: tuple[float, float] | None = None,
    ) -> tuple[float, float, bool]:
        """(v [m/s], w [rad/s], overridden) for the policy's (v, w) at ``xy`` [m] heading
        ``yaw`` [rad] (field frame); ``subgoal`` [m] (field frame) ranks equally clear motions."""
        if self.config.outside_only and self.in_walkway(float(xy[0]), float(xy[1])):
            return v, w, False
        drive, stand = self.clearances(path, index, xy, positions, velocities)
        if not self.config.motions:
            return gate_command(v, w, drive, stand, self.config.clear_m)
        along = self.walkways.follow if self.walkways is not None else None
        g = self.config.growth_mps
        pose = (float(xy[0]), float(xy[1]), float(yaw))
        cmd = cmd_t = None
        if self.config.check_command:
            cmd, cmd_t = command_contact(
                pose, v, w, positions, velocities, self.config.range_m, along, g
            )
        if drive >= self.config.clear_m and (cmd is None or cmd >= self.config.clear_m):
            return v, w, False  # motion_rule's first test, before the costly entries
        range_m, clear_at = self.config.range_m, self.field.clearance_at
        tc = None
        if self.config.latest_contact:  # unclipped clearances [m] and first-contact times [s]
            e, tc = motion_contacts(pose, positions, velocities, range_m, along, clear_at, g)
        else:
            e = motion_entries(pose, positions, velocities, range_m, 1.0, along, clear_at, g)
        sub = (pose[0], pose[1]) if subgoal is None else subgoal
        dx, dy = sub[0] - pose[0], sub[1] - pose[1]
        c, s = math.cos(yaw), math.sin(yaw)
        sub_rf = (c * dx + s * dy, -s * dx + c * dy)
        k = motion_rule(
            drive,
            e,
            sub_rf,
            self.config.clear_m,
            self.config.cap_m,
            cmd,
            tc,
            cmd_t if tc is not None else None,
        )
        if k is None:
            return v, w, False
        return float(FIRST_COMMANDS[k, 0]), float(FIRST_COMMANDS[k, 1]), True

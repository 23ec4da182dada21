"""The runtime driving a ROS 2 robot over rmw_zenoh, in wall-clock time (no ground truth).

:class:`RosSession` is what :class:`sim.sil.SilSession` is for the simulator: goals in, status
changes out, one control tick per :meth:`RosSession.step`. Each step hands the messages the
bridge received since the last one to the runtime, ticks it at the wall-clock time ``clock()``
(ROS stamps are wall time on the robot) and publishes its command, so /cmd_vel carries a fresh
command every period whether or not the runtime has a goal. A base may hold the last command it
got: the service ends with stop commands, but a crash or a dropped link leaves the last one in
force unless the robot times commands out itself (see docs/ros.md).

Frames: the robot's odometry starts wherever it booted; the field frame is the map's. The first
finite odometry message anchors ``map -> odom`` so that the robot stands at ``start`` (a field
pose the operator gives, as an initial pose is given to AMCL); the scan-to-map localisation then
keeps it right.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ugv_stack.bridge.resume import SavedAnchor
from ugv_stack.bridge.rmw_zenoh import ros_time
from ugv_stack.field import FieldMap
from ugv_stack.messages import GoalStatus, Odometry, Pose2D
from ugv_stack.mission import GoalSession, goal_outcome
from ugv_stack.perception.localise import anchor
from ugv_stack.runtime import Runtime, RuntimeConfig, TickOutput

# The map -> odom transform that puts an odometry pose at the start pose (M * odom = start).
map_from_odom = anchor


@dataclass
class RosGoalResult:
    """One goal as the robot itself saw it: outcome, time [s], estimated path and final error [m]."""

    goal_id: str
    crop_id: str
    outcome: str  # sprayed | failed:<reason> | cancelled
    time_s: float
    path_m: float
    final_error_m: float  # estimated distance to the spray point at the end


@dataclass
class RosResult:
    """What a ROS session did, from the robot's own estimates."""

    goals: list[RosGoalResult] = field(default_factory=list)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # estimated [m]
    interventions: list[dict] = field(default_factory=list)
    ticks: int = 0
    wall_s: float = 0.0


class RosSession(GoalSession):
    """The runtime, a :class:`~ugv_stack.bridge.rmw_zenoh.RmwZenohBridge` and the goal in hand.

    ``clock`` gives wall time [s]; tests pass their own.
    """

    def __init__(
        self,
        fm: FieldMap,
        policy,
        bridge,
        *,
        start: Pose2D,
        supervisor: bool = True,
        config: RuntimeConfig | None = None,
        clock: Callable[[], float] = time.time,
        resume: SavedAnchor | None = None,
    ) -> None:
        cfg = replace(config or RuntimeConfig(), use_supervisor=supervisor)
        self.fm, self.bridge, self.clock, self.start = fm, bridge, clock, start
        # map -> odom saved by the service before a restart (run --start resume)
        self.resume = resume
        self.resume_refused = ""
        self.runtime = Runtime(policy, fm, cfg)
        self.anchored = False
        self.last_output: TickOutput | None = None
        self._init_goals()
        self._last_xy: tuple[float, float] | None = None
        self._traj: list[tuple[float, float]] = []
        self._interventions: list[dict] = []
        self._results: list[RosGoalResult] = []
        self._t0 = time.perf_counter()
        self.ticks = 0

    @property
    def now(self) -> float:
        """The clock's time [s] as a ROS stamp carries it (so a recording replays exactly)."""
        return ros_time(self.clock())

    def goal_clock(self) -> float:
        return self.clock()

    def _finish(self, outcome: str) -> None:
        g = self._goal
        if g is None:
            return
        err = math.nan
        if self._last_xy is not None:
            err = math.hypot(g.x - self._last_xy[0], g.y - self._last_xy[1])
        self._results.append(
            RosGoalResult(
                g.goal_id, g.crop_id, outcome, self.clock() - self._goal_t0, self._goal_path, err
            )
        )
        self._clear_goal()

    def _anchor(self, m: Odometry) -> None:
        p = m.pose
        if not all(math.isfinite(float(v)) for v in (p.x, p.y, p.yaw)):
            return
        if self.resume is None:
            mo = map_from_odom(self.start, p)
        else:  # the saved anchor holds only while the same odometry goes on
            if self.resume_refused:
                return  # refused for good: a later pose near the saved one proves nothing
            pub = self.bridge.publisher("nav_msgs/msg/Odometry")
            self.resume_refused = self.resume.refusal(*(pub or (None, None)), p)
            if self.resume_refused:
                return
            mo = self.resume.map_from_odom
        self.runtime.map_from_odom = mo
        self.anchored = True
        self._note(
            {"event": "anchor", "map_from_odom": [mo.x, mo.y, mo.yaw], "resumed": bool(self.resume)}
        )

    def ready(self) -> bool:
        """Whether a goal may start: the map is anchored, odometry is fresh and (with the
        scan-to-map localisation on) a scan has matched the field map at the anchored pose."""
        return not self.not_ready_reason()

    def not_ready_reason(self) -> str:
        """Why a goal may not start yet ("" when it may)."""
        if not self.anchored:
            return self.resume_refused or "no odometry from the robot yet"
        if not self.runtime._odom_fresh(self.now):
            return "the robot's odometry is stale"
        if self.runtime.matcher is not None and self.runtime.map_corrections == 0:
            s = self.start
            if self.resume is not None:
                return (
                    f"the scans do not match the field map where the saved anchor puts the robot "
                    f"({s.x:.2f}, {s.y:.2f}, {s.yaw:.2f}): give --start x,y,yaw where it stands"
                )
            return (
                f"the scans do not match the field map at --start ({s.x:g}, {s.y:g}, "
                f"{s.yaw:g}): is that where the robot stands, on this field?"
            )
        return ""

    def note_session(self, field_path, model_path) -> None:
        """Record what a replay needs to reproduce this session (the replay's ``session``
        event: the field, the model and the runtime's configuration)."""
        from ugv_stack.bridge.replay import session_event

        self._note(session_event(field_path, model_path, self.start, self.runtime.cfg))

    def _note(self, event: dict) -> None:
        """Session events into the bridge's recording (if it has one)."""
        self.bridge.note(json.dumps(event))

    def shutdown(self) -> None:
        """Mark the end of the ticks in the recording: commands after it are stop commands."""
        self._note({"event": "shutdown", "now": self.now})

    def step(self) -> tuple[TickOutput, list[GoalStatus], str | None]:
        """One control tick: messages in, runtime, command out. Returns the runtime's output,
        its status changes and, when the current goal ended this tick, its outcome."""
        rt = self.runtime
        for m in self.bridge.poll():
            if not self.anchored and isinstance(m, Odometry):
                self._anchor(m)
            rt.handle(m)
        now = self.now
        out = rt.tick(now)
        self.bridge.send(out.cmd)
        self.ticks += 1
        if out.pose is not None:
            xy = (out.pose.x, out.pose.y)
            if self._last_xy is not None and self._goal is not None:
                self._goal_path += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
            self._last_xy = xy
            self._traj.append(xy)
        for e in out.events:
            x, y = self._last_xy if self._last_xy is not None else (math.nan, math.nan)
            self._interventions.append(
                {"rule": e.rule, "reason": e.reason, "x": x, "y": y, "t": now}
            )
        outcome = goal_outcome(out.statuses)
        if outcome is not None:
            self._finish(outcome)
        self.last_output = out
        return out, out.statuses, outcome

    def result(self) -> RosResult:
        return RosResult(
            list(self._results),
            np.asarray(self._traj, dtype=np.float64).reshape(-1, 2),
            list(self._interventions),
            self.ticks,
            time.perf_counter() - self._t0,
        )

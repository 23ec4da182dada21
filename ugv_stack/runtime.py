"""The onboard loop: sense, estimate, decide, shield, act — one goal after another.

No transport code here: a bridge hands :meth:`Runtime.handle` the messages it receives
(``Scan``, ``Odometry``, ``Imu``) and sends the ``Twist`` that :meth:`Runtime.tick` returns.
Time is passed in (``now`` [s], the ROS clock), so a replay is deterministic.

Stages (each small and testable alone):

1. sense — :func:`~ugv_stack.perception.scan.clean_scan` and sectors for every scan; the EKF
   (:class:`~ugv_stack.perception.ekf.OdomEKF`) for odometry and IMU; the people tracker.
2. estimate — the EKF state at ``now``, mapped into the field frame by ``map_from_odom``, which
   :class:`~ugv_stack.perception.localise.MapMatcher` corrects on every scan (``localise``).
3. decide — the global path (A* on the field grid) gives the sub-goal ``lookahead_m`` ahead;
   :func:`~ugv_stack.policy.observation.build_observation` and the ONNX policy give (v, w).
4. shield — :class:`~ugv_stack.safety.supervisor.SafetySupervisor` returns the safe command.
   Before entering one of the people's walkways of the map (their walking lines, +/- 0.55 m)
   the loop holds while a tracked person near it is predicted to reach the crossing soon
   (``yield_*``): it yields outside the
   walkway instead of being stopped inside it by the supervisor.
5. act — the goal's state machine: active -> reached -> (spray ``spray_s``) -> sprayed, or
   failed with a reason (no path, time limit, goal inside a plant's clearance, no odometry).
   "reached" needs fresh odometry: a pose extrapolated past a lost odometry stream never counts.

Fail closed: a malformed message is counted in ``bad_messages`` and dropped; a policy that raises
or returns something other than two numbers gives a non-finite command, which the supervisor
stops (without the supervisor: a zero command).

Frames: the EKF runs in ``odom``; ``map_from_odom`` (Pose2D) places odom in the field frame
(identity when the robot's odometry was started at its field pose, as in the simulator); the
map match keeps it right as the odometry drifts (REP-105: odom stays continuous).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ugv_stack.errors import ModelError
from ugv_stack.field import FieldMap
from ugv_stack.global_planner import GlobalPlanner, PlanConfig
from ugv_stack.messages import Goal, GoalStatus, Imu, Odometry, Pose2D, Scan, Twist
from ugv_stack.perception.ekf import EstimatedState, OdomEKF
from ugv_stack.perception.localise import (
    LocaliseConfig,
    MapMatcher,
    anchor,
    apply_step,
    compose,
)
from ugv_stack.perception.scan import CleanScan, Sectors, clean_scan, scan_sectors
from ugv_stack.perception.tracker import PeopleTracker
from ugv_stack.planning import (
    LOS_CLEARANCE_M,
    Grid,
    line_clear,
    lookahead_point,
    path_length,
    subgoal_in_sight,
)
from ugv_stack.policy.motions import motion_observation
from ugv_stack.policy.observation import (
    DEFAULT_LAYOUT,
    ObservationLayout,
    build_observation,
    conflict_entries,
    goal_in_robot_frame,
    people_slots,
    twist_to_action,
    walkway_entries,
)
from ugv_stack.safety.geometry import arc_points
from ugv_stack.safety.supervisor import SafetyConfig, SafetyInputs, SafetySupervisor
from ugv_stack.safety.types import ActionType, Decision, Event
from ugv_stack.safety.walkways import Walkways

BLOCKING_RULES = frozenset({"protective_field", "crop", "unknown_sector", "approach", "hold"})
MAX_BEAMS = 8192  # a longer scan is malformed: no 2-D LiDAR here sends more, and its
# cleaning alone would overrun the tick (200,000 beams took 0.13-0.20 s)
ODOM_ORIGIN_M = 0.05  # odometry this close to (0, 0, 0) after a reset: it restarted [m]
RECOVERY_AGAIN_M = 0.3  # a recovery this close to the last one's start is "the same spot" [m]
EVADE_KEEP_M = 0.05  # keep last tick's evasive command while within this of the best [m]
# (v [m/s], w [rad/s]) tried when a person is predicted to walk into the standing robot.
EVADE_CANDIDATES = np.array(
    [
        (v, w)
        for v in (0.22, 0.11, 0.0, -0.15)
        for w in (0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0)
        if v or w
    ]
)


class Policy(Protocol):
    layout: ObservationLayout

    def __call__(self, obs: np.ndarray) -> tuple[float, float]: ...


def scan_range_problem(layout: ObservationLayout, scan_max_range_m: float) -> str | None:
    """Why a runtime whose scan reaches ``scan_max_range_m`` [m] cannot give ``layout`` its
    people inputs (a model trained to see people farther away), or None when it can."""
    if (layout.people_k or layout.conflict) and layout.people_range_m > scan_max_range_m + 1e-9:
        return (
            f"the model sees people to {layout.people_range_m:g} m; this runtime's scan reaches "
            f"{scan_max_range_m:g} m"
        )
    return None


@dataclass(frozen=True)
class RuntimeConfig:
    """Loop parameters (SI units)."""

    control_hz: float = 10.0  # tick rate [Hz]
    goal_tolerance_m: float = 0.12  # reached when the estimated centre is this close [m]
    # (tighter than the 0.20 m spray radius: odometry drifts by several centimetres)
    spray_s: float = 1.0  # standstill while spraying [s]
    lookahead_m: float = 1.0  # sub-goal distance along the global path [m]
    carrot_clearance_m: float = LOS_CLEARANCE_M  # the line to the sub-goal keeps the robot
    # centre this far from plants (footprint 0.105 + the supervisor's 0.05 m), else a nearer
    # path vertex is the sub-goal; 0 = the lookahead point (or the goal once within reach) [m]
    replan_m: float = 0.6  # replan when this far from the path [m]
    time_limit_slack_s: float = 30.0  # goal time limit = 3 * path / v_max + slack [s]
    scan_yaw_offset: float = 0.0  # base_scan yaw in base_footprint [rad]
    scan_xy_offset: tuple[float, float] = (-0.032, 0.0)  # base_scan in base_footprint [m]
    # (TurtleBot3 Burger URDF: the LiDAR sits 0.032 m behind the wheel axle)
    scan_max_range_m: float = 3.5  # usable LiDAR range [m]
    scan_far_is_free: bool = False  # returns beyond the driver's range_max count as free
    use_supervisor: bool = True  # False only for benchmarks (side by side)
    odom_lost_s: float = 2.0  # an active goal fails "no_odometry" after this long without [s]
    walkway_half_width_m: float = PlanConfig.walkway_half_width_m  # global plan (PlanConfig):
    walkway_cost: float = PlanConfig.walkway_cost  # walkways +/- this [m] cost this per cell
    yield_radius_m: float = 3.5  # hold before entering a walkway with a person this close [m]
    yield_lookahead_m: float = 0.7  # how far ahead along the path a walkway entry counts [m]
    yield_horizon_s: float = 6.0  # ... and only while a person is predicted to reach the
    yield_cross_m: float = 2.0  # next this much of the path (the crossing) within the horizon
    yield_clear_m: float = 1.0  # (closer than this) [s, m, m]; horizon 0 = radius rule only
    plan_inflation_m: float = PlanConfig.inflation_m  # the global path's inflation [m]
    recovery_after_s: float = 2.0  # stopped this long by an obstacle rule -> recovery [s]
    recovery_backup_s: float = 2.0  # recovery: back up this long ... [s]
    recovery_backup_mps: float = 0.06  # ... at this speed [m/s]
    recovery_turn_s: float = 3.0  # then turn in place towards the path, at most this long [s]
    recovery_creep_s: float = 2.0  # blocked again at the same spot: then creep along the path
    recovery_creep_mps: float = 0.08  # this long at this speed [s, m/s] (0: no creep phase)
    max_recoveries: int = 6  # per goal; then the goal fails "blocked"
    v_deadband_mps: float = 0.0  # policy speeds below this are a pure rotation [m/s]
    evade: bool = True  # step out of the way of a person predicted to walk into the robot
    # (also the default supervisor's ``evade`` rule; False = a plain protective stop)
    evade_tries: int = 3  # best-ranked evasion candidates offered to the supervisor per tick
    evade_approach_m: float = 0.3  # evade only people predicted to come this much closer [m]
    evade_walkway_weight: float = 1.0  # evasion ranking: gap [m] + weight * distance from the
    evade_walkway_m: float = 0.6  # map's walkways at the horizon, counted up to this [m]
    localise: bool = True  # correct map -> odom by matching each scan to the field map


@dataclass
class GoalProgress:
    goal: Goal
    path: np.ndarray
    shortest_m: float
    started: float
    deadline: float
    progress: int = 0
    travelled_m: float = 0.0
    reached_at: float | None = None
    last_xy: tuple[float, float] | None = None
    blocked_since: float | None = None
    recoveries: int = 0
    recovery: tuple[str, float] | None = None  # (phase, phase end time [s])
    recovery_xy: tuple[float, float] | None = None  # where the last recovery started [m]
    recovery_again: bool = False  # the current one started where the last one did


@dataclass
class TickOutput:
    """What one tick produced: the command to send and everything worth logging."""

    cmd: Twist
    policy_cmd: Twist | None
    decision: Decision | None
    statuses: list[GoalStatus] = field(default_factory=list)
    pose: Pose2D | None = None
    subgoal: tuple[float, float] | None = None
    stage_us: dict[str, float] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)  # interventions that began this tick


class Runtime:
    """The onboard loop; see the module docstring."""

    def __init__(
        self,
        policy: Policy,
        field_map: FieldMap,
        config: RuntimeConfig = RuntimeConfig(),  # noqa: B008 - frozen dataclass
        supervisor: SafetySupervisor | None = None,
        map_from_odom: Pose2D = Pose2D(0.0, 0.0, 0.0),  # noqa: B008 - frozen dataclass
        clock=time.perf_counter,
    ) -> None:
        self.policy = policy
        self.layout: ObservationLayout = getattr(policy, "layout", DEFAULT_LAYOUT)
        problem = scan_range_problem(self.layout, config.scan_max_range_m)
        if problem:
            raise ModelError(
                f"{problem} (RuntimeConfig.scan_max_range_m, --scan-range-m on the command "
                "line: raise it for a LiDAR that reaches farther, e.g. 8 m for an LDS-02)"
            )
        self.field = field_map
        self.cfg = config
        self.supervisor = supervisor or SafetySupervisor(
            SafetyConfig(evade=config.evade), field=field_map
        )
        self.map_from_odom = map_from_odom
        self.clock = clock  # only for measuring the loop's own duration
        self.planner = GlobalPlanner(
            field_map,
            PlanConfig(
                inflation_m=config.plan_inflation_m,
                walkway_half_width_m=config.walkway_half_width_m,
                walkway_cost=config.walkway_cost,
                goal_tolerance_m=config.goal_tolerance_m,
            ),
        )
        self.grid: Grid = self.planner.grid
        # Compile (or load) the planning kernels now, not in the control loop's first tick.
        line_clear(self.grid, (0.0, 0.0), (0.2, 0.0), 0.0)
        lookahead_point(np.zeros((2, 2)), (0.0, 0.0), 0.1)
        self.yields = 0  # ticks spent yielding at a walkway
        self.recoveries = 0  # recovery manoeuvres (back up, turn, maybe creep) started
        self.evasions = 0  # ticks spent evading a person (supervisor ``evade`` rule)
        self._evading: int | None = None  # index of last tick's evasive command
        # Where each evasion candidate takes the robot at the ranking times, in the robot frame
        # (a constant: rotated and moved to the pose on each search).
        h = self.supervisor.config.evade_horizon
        self._evade_local = arc_points((0.0, 0.0, 0.0), EVADE_CANDIDATES, np.linspace(h / 6, h, 6))
        self.ekf = OdomEKF()
        self.tracker = PeopleTracker(field_map)
        self._walkways = Walkways(field_map.people) if field_map.people else None
        self.matcher = MapMatcher(field_map, LocaliseConfig()) if config.localise else None
        self.map_corrections = 0  # scans whose map match corrected map_from_odom
        self.odometry_restarts = 0  # odometry back at its origin: map -> odom re-anchored
        self._pending_match: tuple[CleanScan, Pose2D] | None = None
        self.clean: CleanScan | None = None
        self.sectors: Sectors | None = None
        self.scan_stamp: float | None = None
        self.odom_stamp: float | None = None
        self.goal: GoalProgress | None = None
        self.prev_action = np.zeros(2, np.float32)
        self.loop_duration = 0.0
        self.events: list[Event] = []
        self.bad_messages = 0
        self.policy_errors = 0  # policy calls that raised or returned no (v, w) pair
        self.ticks = 0
        self.last_state: EstimatedState | None = None
        self._sense_us: dict[str, float] = {}  # message handling time since the last tick

    # -- sense --------------------------------------------------------------------------
    def handle(self, msg: Scan | Odometry | Imu) -> None:
        """Take one message from a bridge. A malformed message is counted, never raised."""
        t0 = self.clock()
        try:
            if isinstance(msg, Scan):
                self._handle_scan(msg)
            elif isinstance(msg, (Odometry, Imu)):
                invalid = self.ekf.counters.invalid
                if isinstance(msg, Odometry):
                    resets, before = self.ekf.counters.resets, self.ekf.pose()
                    if self.ekf.update_odom(msg):
                        self.odom_stamp = float(msg.header.stamp)
                    if self.ekf.counters.resets > resets and before is not None:
                        self._odometry_restarted(before)
                else:
                    self.ekf.update_imu(msg)
                if self.ekf.counters.invalid > invalid:  # late/duplicate/gated are not malformed
                    self.bad_messages += 1
            else:
                self.bad_messages += 1
        except (ValueError, TypeError, IndexError, FloatingPointError, AttributeError):
            self.bad_messages += 1
        dt_us = (self.clock() - t0) * 1e6
        key = "scan_us" if isinstance(msg, Scan) else "odom_imu_us"
        self._sense_us[key] = self._sense_us.get(key, 0.0) + dt_us

    def _odometry_restarted(self, before: Pose2D) -> None:
        """The EKF re-initialised (odometry that kept failing its gate, a clock jump, or a gap
        of more than a second). When the new odometry is back at its origin while the last pose
        was not (turtlebot3_node restarted under the runtime and reset its odometry), the robot
        has not moved: keep its field pose by re-anchoring ``map -> odom`` at it, instead of
        jumping to wherever the old anchor puts the new origin. Any other re-initialisation is
        left to the odometry."""
        after = self.ekf.pose()
        if after is None:
            return
        at_origin = math.hypot(after.x, after.y) < ODOM_ORIGIN_M and abs(after.yaw) < 0.05
        moved = math.hypot(before.x, before.y) > 2 * ODOM_ORIGIN_M or abs(before.yaw) > 0.1
        if at_origin and moved:  # a jump in position or in heading back to the origin
            self.map_from_odom = anchor(self._to_map(before), after)
            self._pending_match = None  # taken in the old odometry frame
            self.odometry_restarts += 1

    def _handle_scan(self, msg: Scan) -> None:
        """Clean and reduce a scan; a malformed one raises ValueError/TypeError, changing nothing.

        Malformed: a non-finite stamp or beam geometry, ranges that are not a 1-D array of real
        numbers, or more than MAX_BEAMS of them. NaN or infinite *beams* are not malformed (REP-117): they are invalid or
        free beams that :func:`clean_scan` handles (an all-NaN scan makes every sector unknown).
        """
        stamp = float(msg.header.stamp)
        geometry = (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
        if not all(math.isfinite(float(v)) for v in (stamp, *geometry)):
            raise ValueError("scan stamp or beam geometry is not finite")
        if msg.ranges is None or isinstance(msg.ranges, (str, bytes)):
            raise TypeError("scan ranges missing")
        ranges = np.asarray(msg.ranges)
        if ranges.ndim == 1 and len(ranges) > MAX_BEAMS:
            raise ValueError(f"scan of {len(ranges)} beams (more than {MAX_BEAMS})")
        if ranges.ndim != 1 or not (
            np.issubdtype(ranges.dtype, np.floating) or np.issubdtype(ranges.dtype, np.integer)
        ):
            raise TypeError(f"scan ranges: expected a 1-D real array, got {ranges.dtype}")
        clean = clean_scan(
            msg,
            yaw_offset=self.cfg.scan_yaw_offset,
            max_range=self.cfg.scan_max_range_m,
            far_is_free=self.cfg.scan_far_is_free,
            origin=self.cfg.scan_xy_offset,
        )
        sectors = scan_sectors(clean, self.layout.n_sectors, self.layout.fov_rad)
        self.clean, self.sectors, self.scan_stamp = clean, sectors, stamp
        st = self.ekf.state(stamp)
        if st is not None:
            self.tracker.update(clean, self._to_map(st.pose), stamp)
            if self.matcher is not None:
                if self._pending_match is not None:
                    self._match(*self._pending_match)  # not run yet: the scans come fast
                self._pending_match = (clean, st.pose)  # matched on the next tick

    def _match(self, clean: CleanScan, odom_pose: Pose2D) -> None:
        """Correct ``map_from_odom`` by matching ``clean`` (taken at ``odom_pose``, odom frame)
        to the field map. Run on the tick after the scan's, not in the scan's own: the work
        of one scan is spread over two ticks (the correction is 0.1 s later, drift is tiny)."""
        self._pending_match = None
        step = self.matcher.step(clean.points(), self._to_map(odom_pose))
        if step is not None:
            self.map_from_odom = apply_step(
                self.map_from_odom, odom_pose, step, self.matcher.config
            )
            self.map_corrections += 1

    def _odom_fresh(self, now: float) -> bool:
        """Odometry arrived within the supervisor's odometry timeout of ``now``."""
        return (
            self.odom_stamp is not None
            and now - self.odom_stamp <= self.supervisor.config.odom_timeout
        )

    def _call_policy(self, obs: np.ndarray) -> tuple[float, float]:
        """The policy's (v, w); NaN when it raises or returns no pair of numbers."""
        try:
            v, w = self.policy(obs)
            return float(v), float(w)
        except Exception:  # noqa: BLE001 - any policy failure becomes a stop, never a crash
            self.policy_errors += 1
            return math.nan, math.nan

    def _to_map(self, p: Pose2D) -> Pose2D:
        return compose(self.map_from_odom, p)

    # -- goals --------------------------------------------------------------------------
    def set_goal(self, goal: Goal | None, now: float) -> list[GoalStatus]:
        """Make ``goal`` the active goal (None clears it); returns the status changes."""
        self.goal = None
        if goal is None:
            return []
        if not (math.isfinite(goal.x) and math.isfinite(goal.y)) or not self.field.inside(
            goal.x, goal.y
        ):
            return [GoalStatus(goal.goal_id, "failed", now, "outside_field")]
        cfg = self.supervisor.config
        need = self.supervisor.footprint.bounding_radius + cfg.plant_clearance
        c, r = self.field.static_circles()
        if len(c) and float(np.min(np.hypot(c[:, 0] - goal.x, c[:, 1] - goal.y) - r)) < need:
            return [GoalStatus(goal.goal_id, "failed", now, "in_clearance")]
        st = self.ekf.state(now)
        if st is None or not self._odom_fresh(now):
            return [GoalStatus(goal.goal_id, "failed", now, "no_odometry")]
        pose = self._to_map(st.pose)
        path = self.goal_path(pose, goal)
        if path is None:
            return [GoalStatus(goal.goal_id, "failed", now, "no_path")]
        length = path_length(path)
        limit = self.time_limit_s(length)
        self.goal = GoalProgress(goal, path, length, now, now + limit, last_xy=(pose.x, pose.y))
        # The supervisor's hold timers are kept: a new goal does not end a protective stop.
        return [GoalStatus(goal.goal_id, "active", now)]

    def _recovery_cmd(
        self, g: GoalProgress, pose: Pose2D, now: float
    ) -> tuple[float, float] | None:
        """Nav2-style recovery when obstacle rules keep the robot stopped: back up, then turn in
        place towards the path 0.3 m ahead. When the robot is blocked again where the last
        recovery started (within RECOVERY_AGAIN_M), the policy's own command is what keeps
        being refused (close to a plant the shipped policy may turn into it): if the turn ends
        facing the path, the robot then creeps along it, steered at that point, before the
        policy drives again (not while yielding at a walkway). The supervisor shields every
        phase."""
        if g.recovery is None:
            return None
        cfg = self.cfg
        phase, until = g.recovery
        if phase == "backup":
            if now < until:
                return (-cfg.recovery_backup_mps, 0.0)
            phase, until = "turn", now + cfg.recovery_turn_s
            g.recovery = (phase, until)
        near, _ = lookahead_point(g.path, (pose.x, pose.y), 0.3, g.progress)
        _, ang = goal_in_robot_frame(pose, (float(near[0]), float(near[1])))
        if phase == "turn" and (now >= until or abs(ang) < 0.15):
            if not (g.recovery_again and cfg.recovery_creep_mps > 0.0 and abs(ang) < 0.15):
                g.recovery = None
                return None
            phase, until = "creep", now + cfg.recovery_creep_s
            g.recovery = (phase, until)
        if phase == "creep":
            if now >= until or abs(ang) > 0.6:  # done, or the path turned away: policy again
                g.recovery = None
                return None
            return (cfg.recovery_creep_mps, max(-1.0, min(1.0, 2.0 * ang)))
        return (0.0, max(-1.2, min(1.2, 2.0 * ang)))

    def goal_path(self, pose: Pose2D, goal: Goal) -> np.ndarray | None:
        """The global path (n, 2) [m, field frame] from ``pose`` that ends at ``goal``, as
        :meth:`set_goal` plans it; None when there is none."""
        return self.planner.plan((pose.x, pose.y), (goal.x, goal.y))

    def time_limit_s(self, path_length_m: float) -> float:
        """A goal's time limit [s] for a global path of ``path_length_m`` [m]: three times the
        time at top speed plus ``time_limit_slack_s``."""
        return 3.0 * path_length_m / self.layout.v_max + self.cfg.time_limit_slack_s

    def _in_walkway(self, x: float, y: float) -> bool:
        return self.planner.in_walkway(x, y)

    def _must_yield(self, pose: Pose2D, g: GoalProgress, tracks, now: float) -> bool:
        """Hold outside a people's walkway (do not stop in it) while a tracked person is within
        ``yield_radius_m`` and is predicted (straight on, or along the walkway) to come within
        ``yield_clear_m`` of the path's next ``yield_cross_m`` within ``yield_horizon_s``."""
        if not tracks or self._in_walkway(pose.x, pose.y):
            return False
        r = self.cfg.yield_radius_m
        if not any(math.hypot(t.position[0] - pose.x, t.position[1] - pose.y) < r for t in tracks):
            return False
        ahead = g.path[g.progress : g.progress + 12]
        d = np.hypot(ahead[:, 0] - pose.x, ahead[:, 1] - pose.y)
        entering = any(
            self._in_walkway(x, y)
            for (x, y), di in zip(ahead, d, strict=True)
            if di <= self.cfg.yield_lookahead_m
        )
        if not entering:
            return False
        if self.cfg.yield_horizon_s <= 0:
            return True  # the plain radius rule
        pred = self.supervisor.predict_people(tracks, now, self.cfg.yield_horizon_s)
        if pred is None:
            return False
        if pred.q is None:
            return True  # a malformed track: assume the worst
        cross = g.path[g.progress : g.progress + int(self.cfg.yield_cross_m / 0.1) + 1]
        k = self.supervisor.steps(pred, self.cfg.yield_horizon_s)
        q = pred.q[:, :k].reshape(-1, 2)  # every track's (and hypothesis's) predicted positions
        dx = q[:, None, 0] - cross[None, :, 0]
        dy = q[:, None, 1] - cross[None, :, 1]
        return bool((dx * dx + dy * dy).min() < self.cfg.yield_clear_m**2)

    def _evade(
        self, pose: Pose2D, tracks, inputs: SafetyInputs, now: float, current: Decision
    ) -> Decision | None:
        """Get out of the way of a person predicted to walk into the standing robot, when the
        current command does not; None to keep ``current``.

        Candidates are ranked by their predicted gap over the supervisor's ``evade_horizon``;
        the supervisor still decides each (its ``evade`` rule)."""
        sup = self.supervisor
        h, below = sup.config.evade_horizon, sup.config.evade_below
        pred = sup.predict_people(tracks, now, h)
        if pred is None or pred.q is None:
            return None
        # Only people walking at the robot: their predicted centre comes this much closer.
        k = sup.steps(pred, h)
        d = np.hypot(pred.q[:, :k, 0] - pose.x, pred.q[:, :k, 1] - pose.y)  # (T, K)
        if not np.any(d[:, 0] - d.min(axis=1) >= self.cfg.evade_approach_m):
            return None
        stand, _ = sup.gap_from(pred, 0.0, 0.0, pose, h)
        if not stand < below:
            return None
        keep = stand
        if current.scale > 0.0:
            keep, _ = sup.gap_from(pred, current.twist.v, current.twist.w, pose, h)
            if keep >= below:
                return None
        # Every tried candidate is asked about again (person_allows, the supervisor's rules)
        # over both horizons: answer those questions in two vectorised calls (all candidates
        # over the evasion horizon, the ones tried over the normal one).
        gaps = sup.gaps_from(pred, EVADE_CANDIDATES, pose, h, remember=True)
        # Rank: predicted gap, plus distance from the map's walkways (people walk them) where
        # the evasion ends, minus a penalty for running into mapped plants, stones or the fence.
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        lx, ly = self._evade_local[..., 0], self._evade_local[..., 1]
        xy = np.stack([pose.x + c * lx - s * ly, pose.y + s * lx + c * ly], axis=-1)  # (M, 6, 2)
        ci, cj = self.grid.cells(xy[..., 0], xy[..., 1])
        blocked = self.grid.clearance[ci, cj].min(axis=1) < self.cfg.carrot_clearance_m
        score = gaps - 10.0 * blocked
        if self._walkways is not None:
            off = self._walkways.distance(xy[:, -1])
            score = score + self.cfg.evade_walkway_weight * np.minimum(
                off, self.cfg.evade_walkway_m
            )
        order = [int(i) for i in np.argsort(-score, kind="stable") if gaps[i] > keep]
        last = self._evading
        if last is not None and last in order and score[last] >= score[order[0]] - EVADE_KEEP_M:
            order.remove(last)  # keep going the way it started (no dithering between ties)
            order.insert(0, last)
        tries = order[: self.cfg.evade_tries]
        if tries:  # the normal horizon's questions, for the candidates that will be asked
            sup.gaps_from(pred, EVADE_CANDIDATES[tries], pose, None, remember=True)
        for i in tries:
            v, w = (float(x) for x in EVADE_CANDIDATES[i])
            if not sup.person_allows(v, w, pose, pred):
                continue  # the person rule would refuse it: do not ask
            d = sup.decide(Twist(v, w, now), inputs, now)
            if d.scale > 0.0:
                self._evading = i
                return d
        return None

    def cancel(self, goal_id: str, now: float) -> list[GoalStatus]:
        if self.goal is not None and self.goal.goal.goal_id == goal_id:
            self.goal = None
            return [GoalStatus(goal_id, "cancelled", now)]
        return []

    # -- the tick -----------------------------------------------------------------------
    def tick(self, now: float) -> TickOutput:
        """One control period: returns the command to send (always finite)."""
        t_start = self.clock()
        stages: dict[str, float] = {"scan_us": 0.0, "odom_imu_us": 0.0, **self._sense_us}
        self._sense_us = {}
        self.ticks += 1
        statuses: list[GoalStatus] = []
        if self._pending_match is not None and not stages["scan_us"]:
            t = self.clock()
            self._match(*self._pending_match)
            stages["localise_us"] = (self.clock() - t) * 1e6
        t = self.clock()
        st = self.ekf.state(now)
        self.last_state = st
        pose = self._to_map(st.pose) if st is not None else None
        tracks = self.tracker.tracks(stamp=now) if pose is not None else []
        stages["estimate_us"] = (self.clock() - t) * 1e6
        policy_cmd: Twist | None = None
        subgoal = None
        g = self.goal
        if g is not None and pose is not None and self._odom_fresh(now):
            if g.last_xy is not None:
                g.travelled_m += math.hypot(pose.x - g.last_xy[0], pose.y - g.last_xy[1])
            g.last_xy = (pose.x, pose.y)
            dist = math.hypot(g.goal.x - pose.x, g.goal.y - pose.y)
            if g.reached_at is None and dist <= self.cfg.goal_tolerance_m:
                g.reached_at = now
                statuses.append(GoalStatus(g.goal.goal_id, "reached", now))
        if g is not None:
            lost = self.odom_stamp is None or now - self.odom_stamp > self.cfg.odom_lost_s
            if g.reached_at is not None:
                if now - g.reached_at >= self.cfg.spray_s - 1e-6:  # stamps carry rounding
                    statuses.append(GoalStatus(g.goal.goal_id, "sprayed", now))
                    self.goal = g = None
            elif now > g.deadline:
                statuses.append(GoalStatus(g.goal.goal_id, "failed", now, "time_limit"))
                self.goal = g = None
            elif lost:
                statuses.append(GoalStatus(g.goal.goal_id, "failed", now, "no_odometry"))
                self.goal = g = None
        if g is not None and g.reached_at is None and pose is not None and self.sectors is not None:
            t = self.clock()
            d_path = np.min(np.hypot(g.path[:, 0] - pose.x, g.path[:, 1] - pose.y))
            if d_path > self.cfg.replan_m:
                new = self.goal_path(pose, g.goal)
                if new is not None:
                    g.path, g.progress = new, 0
            carrot, g.progress = lookahead_point(
                g.path, (pose.x, pose.y), self.cfg.lookahead_m, g.progress
            )
            carrot = subgoal_in_sight(
                g.path,
                (pose.x, pose.y),
                (g.goal.x, g.goal.y),
                carrot,
                g.progress,
                self.grid,
                self.cfg.carrot_clearance_m,
                self.cfg.lookahead_m,
            )
            subgoal = (float(carrot[0]), float(carrot[1]))
            gd, ga = goal_in_robot_frame(pose, subgoal)
            lay = self.layout
            people = ww = cf = mo = mc = None
            if lay.people_k or lay.conflict or lay.motions:
                pos = np.array([t.position for t in tracks]).reshape(-1, 2)
                vel = np.array([t.velocity for t in tracks]).reshape(-1, 2)
                if lay.people_k:
                    people = people_slots(lay, pose, pos, vel)
                along = self._walkways.follow if lay.conflict_walkways and self._walkways else None
                if lay.conflict:
                    cf = conflict_entries(
                        lay, g.path, g.progress, (pose.x, pose.y), pos, vel, along
                    )
                if lay.motions:
                    mo, mc = motion_observation(
                        (pose.x, pose.y, pose.yaw),
                        pos,
                        vel,
                        lay.people_range_m,
                        lay.conflict_norm_m,
                        along,
                        self.field.clearance_at,
                        lay.motion_contacts,
                    )
            if lay.walkway:
                ww = walkway_entries(lay, g.path, g.progress, (pose.x, pose.y), self._in_walkway)
            obs = build_observation(
                lay, self.sectors.minima, gd, ga, self.prev_action, people, ww, cf, mo, mc
            )
            stages["observe_us"] = (self.clock() - t) * 1e6
            t = self.clock()
            v, w = self._call_policy(obs)
            if abs(v) < self.cfg.v_deadband_mps:
                v = 0.0
            yielding = self._must_yield(pose, g, tracks, now)
            if yielding:
                self.yields += 1
                v, w = 0.0, 0.0
            rec = self._recovery_cmd(g, pose, now)
            if rec is not None and not (yielding and rec[0] > 0.0):
                v, w = rec  # backing up or turning; a creep forward waits while yielding
            policy_cmd = Twist(v, w, now)
            stages["policy_us"] = (self.clock() - t) * 1e6
        t = self.clock()
        decision = None
        events: list[Event] = []
        if self.cfg.use_supervisor:
            inputs = SafetyInputs(
                state=None if st is None else EstimatedState(pose, st.v, st.w, st.cov, st.stamp),
                clean=self.clean,
                sectors=self.sectors,
                scan_stamp=self.scan_stamp,
                people=tracks,
                odom_stamp=self.odom_stamp,
                goal=None if self.goal is None else (self.goal.goal.x, self.goal.goal.y),
                loop_duration=self.loop_duration,
                cmd_new=policy_cmd is not None,
                cmd_stamp=None if policy_cmd is None else now,
            )
            idle = policy_cmd is None
            decision = self.supervisor.decide(
                policy_cmd if not idle else Twist(0.0, 0.0, now), inputs, now
            )
            if self.cfg.evade and tracks and pose is not None and self.goal is not None:
                evasion = self._evade(pose, tracks, inputs, now, decision)
                if evasion is None:
                    self._evading = None
                else:
                    decision = evasion
                    idle = False
                    self.evasions += 1
            cmd = Twist(0.0, 0.0, now) if idle else decision.twist
            # Standing still with nothing to do (no goal, spraying) is not an intervention.
            events = [e for e in decision.events if not idle or e.action != ActionType.STOP]
            self.events.extend(events)
        else:
            cmd = (
                policy_cmd
                if policy_cmd is not None and policy_cmd.is_finite()
                else Twist(0.0, 0.0, now)
            )
        stages["shield_us"] = (self.clock() - t) * 1e6
        g = self.goal
        if g is not None and policy_cmd is not None and decision is not None:
            blocked = decision.rule in BLOCKING_RULES and decision.scale == 0.0
            wants_motion = abs(policy_cmd.v) > 0.0 or abs(policy_cmd.w) > 0.05
            if blocked and wants_motion and g.recovery is None:
                g.blocked_since = now if g.blocked_since is None else g.blocked_since
                if now - g.blocked_since >= self.cfg.recovery_after_s:
                    if g.recoveries >= self.cfg.max_recoveries:
                        statuses.append(GoalStatus(g.goal.goal_id, "failed", now, "blocked"))
                        self.goal = None
                    else:
                        g.recoveries += 1
                        self.recoveries += 1
                        g.recovery = ("backup", now + self.cfg.recovery_backup_s)
                        last, g.recovery_xy = g.recovery_xy, (pose.x, pose.y)
                        g.recovery_again = (
                            last is not None
                            and math.hypot(pose.x - last[0], pose.y - last[1]) < RECOVERY_AGAIN_M
                        )
                        g.blocked_since = None
            elif not blocked:
                g.blocked_since = None
        self.prev_action = twist_to_action(cmd.v, cmd.w, self.layout)
        self.loop_duration = self.clock() - t_start
        stages["tick_us"] = self.loop_duration * 1e6 + stages["scan_us"] + stages["odom_imu_us"]
        return TickOutput(cmd, policy_cmd, decision, statuses, pose, subgoal, stages, events)

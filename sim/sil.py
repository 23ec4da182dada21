"""Software-in-the-loop: the onboard :class:`~ugv_stack.runtime.Runtime` drives the simulated
robot through messages only (:class:`~ugv_stack.bridge.sim.SimRobot`).

:class:`SilSession` steps robot and runtime one control tick at a time and scores against
ground truth: the true path driven, safety interventions, the minimum distance between the
robot's footprint and a person while the robot moved, and every physical contact (with whether
the robot was moving then). :func:`run_mission` visits goals one after another with it; the
onboard service (``ugv-stack run --sim``) feeds it goals from the durable queue.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ugv_stack.bridge.sim import SimRobot
from ugv_stack.field import PERSON_RADIUS_M, FieldMap
from ugv_stack.messages import Goal, GoalStatus, Pose2D
from ugv_stack.mission import GoalSession, goal_outcome
from ugv_stack.runtime import Runtime, RuntimeConfig, TickOutput

CONTROL_DT = 0.1  # [s]
ROBOT_RADIUS_M = 0.105  # footprint radius for person distances [m]
MOVING_MPS = 0.02  # commanded speed above half of this counts as the robot moving [m/s]
WARMUP_S = 0.5  # sensors flow before the first goal [s]
CONTACT_OUTCOMES = ("person_contact", "crop_contact", "collision")


@dataclass
class GoalResult:
    goal_id: str
    crop_id: str
    outcome: (
        str  # sprayed | failed:<reason> | cancelled | person_contact | crop_contact | collision
    )
    time_s: float
    path_m: float
    final_error_m: float  # true distance to the spray point at the end [m]


@dataclass
class MissionResult:
    goals: list[GoalResult]
    trajectory: np.ndarray  # (n, 2) true robot positions [m]
    people_tracks: np.ndarray  # (n, k, 2)
    interventions: list[dict]  # rule, reason, x, y, t
    contacts: list[dict]  # kind, index, t, x, y, moving
    min_person_dist_moving_m: float
    min_person_dist_m: float
    sim_time_s: float
    wall_s: float
    ticks: int
    stage_us: dict[str, list[float]] = field(default_factory=dict)
    rule_ticks: dict[str, int] = field(default_factory=dict)
    pose_error_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per tick: runtime
    # field-frame position estimate vs the true position [m]


def _kind_outcome(kind: str) -> str:
    return {"plant": "crop_contact", "person": "person_contact"}.get(kind, "collision")


class SilSession(GoalSession):
    """Robot + runtime, one control tick at a time, scored against ground truth."""

    def __init__(
        self,
        fm: FieldMap,
        policy,
        *,
        start: Pose2D,
        seed: int = 0,
        mode: str = "dynamic",
        supervisor: bool = True,
        config: RuntimeConfig | None = None,
        gui: bool = False,
        record_stages: bool = False,
        lidar=None,
    ) -> None:
        cfg = config or RuntimeConfig()
        self.cfg = replace(cfg, use_supervisor=supervisor)
        self.fm = fm
        self.t_wall = time.perf_counter()
        self.robot = SimRobot(fm, seed=seed, mode=mode, gui=gui, lidar=lidar)
        self.robot.reset(start)
        self.runtime = Runtime(policy, fm, self.cfg)
        for m in self.robot.advance(WARMUP_S):
            self.runtime.handle(m)
        self.record_stages = record_stages
        self.traj: list[tuple[float, float]] = []
        self.pose_err: list[float] = []
        self.people: list[np.ndarray] = []
        self.interventions: list[dict] = []
        self.contacts: list[dict] = []
        self.results: list[GoalResult] = []
        self.stages: dict[str, list[float]] = {}
        self.min_moving = self.min_all = math.inf
        self.ticks = 0
        self._seen_contacts = 0
        self._init_goals()
        self._last = self.robot.truth()["pose"]
        self._cmd_v = 0.0
        self.last_output: TickOutput | None = None
        self.last_truth: dict | None = None

    @property
    def now(self) -> float:
        return self.robot.now

    def goal_clock(self) -> float:
        return self.robot.world.time

    def _finish(self, outcome: str) -> None:
        g = self._goal
        if g is None:
            return
        pose = self.robot.truth()["pose"]
        self.results.append(
            GoalResult(
                g.goal_id,
                g.crop_id,
                outcome,
                self.robot.world.time - self._goal_t0,
                self._goal_path,
                math.hypot(g.x - pose.x, g.y - pose.y),
            )
        )
        self._clear_goal()

    def step(
        self, stop_on_contact: bool = False
    ) -> tuple[TickOutput, list[GoalStatus], str | None]:
        """One control tick. Returns the runtime's output, its status changes and, when the
        current goal ended this tick, its outcome."""
        rt, robot = self.runtime, self.robot
        # The robot "moves" during this period if the command it is driving with does: being
        # pushed by a person who walks into a stopped robot is not the robot moving.
        moving = abs(self._cmd_v) > MOVING_MPS / 2
        for m in robot.advance(CONTROL_DT):
            rt.handle(m)
        out = rt.tick(robot.now)
        robot.send(out.cmd)
        self._cmd_v = out.cmd.v
        self.ticks += 1
        truth = robot.truth()
        pose = truth["pose"]
        self._goal_path += math.hypot(pose.x - self._last.x, pose.y - self._last.y)
        self._last = pose
        self.traj.append((pose.x, pose.y))
        if out.pose is not None:
            self.pose_err.append(math.hypot(out.pose.x - pose.x, out.pose.y - pose.y))
        ppl = np.asarray(truth["people"]).reshape(-1, 2)
        self.people.append(ppl)
        truth["moving"] = moving
        if len(ppl):
            d = float(np.min(np.hypot(ppl[:, 0] - pose.x, ppl[:, 1] - pose.y)))
            d -= PERSON_RADIUS_M + ROBOT_RADIUS_M
            self.min_all = min(self.min_all, d)
            if moving:
                self.min_moving = min(self.min_moving, d)
        for e in out.events:  # the runtime's interventions (idle standstill is not one)
            self.interventions.append(
                {
                    "rule": e.rule,
                    "reason": e.reason,
                    "x": pose.x,
                    "y": pose.y,
                    "t": robot.world.time,
                }
            )
        if self.record_stages:
            for k, v in out.stage_us.items():
                self.stages.setdefault(k, []).append(v)
        outcome = None
        for c in truth["contacts"][self._seen_contacts :]:
            self.contacts.append(
                {"kind": c.kind, "index": c.index, "t": c.t, "x": c.x, "y": c.y, "moving": moving}
            )
            if stop_on_contact and outcome is None:
                outcome = _kind_outcome(c.kind)
        self._seen_contacts = len(truth["contacts"])
        outcome = outcome or goal_outcome(out.statuses)
        if outcome is not None:
            self._finish(outcome)
        self.last_output, self.last_truth = out, truth
        return out, out.statuses, outcome

    def result(self) -> MissionResult:
        return MissionResult(
            list(self.results),
            np.asarray(self.traj).reshape(-1, 2),
            np.asarray(self.people) if self.people else np.zeros((0, 0, 2)),
            self.interventions,
            self.contacts,
            self.min_moving,
            self.min_all,
            self.robot.world.time,
            time.perf_counter() - self.t_wall,
            self.ticks,
            self.stages,
            dict(self.runtime.supervisor.rule_ticks),
            np.asarray(self.pose_err, dtype=np.float64),
        )

    def close(self) -> None:
        self.robot.close()


def run_mission(
    fm: FieldMap,
    goals: Sequence[Goal],
    policy,
    *,
    start: Pose2D,
    seed: int = 0,
    mode: str = "dynamic",
    supervisor: bool = True,
    config: RuntimeConfig | None = None,
    stop_on_contact: bool = False,
    on_tick: Callable[[TickOutput, dict], None] | None = None,
    gui: bool = False,
    record_stages: bool = False,
    lidar=None,
) -> MissionResult:
    """Drive ``goals`` in order from ``start``; see the module docstring."""
    s = SilSession(
        fm,
        policy,
        start=start,
        seed=seed,
        mode=mode,
        supervisor=supervisor,
        config=config,
        gui=gui,
        record_stages=record_stages,
        lidar=lidar,
    )
    try:
        for goal in goals:
            s.set_goal(goal)
            outcome = None if s.goal is not None else s.results[-1].outcome
            while outcome is None:
                out, _, outcome = s.step(stop_on_contact)
                if on_tick is not None:
                    on_tick(
                        out, {"goal": goal, "truth": s.last_truth, "moving": s.last_truth["moving"]}
                    )
            if stop_on_contact and outcome in CONTACT_OUTCOMES:
                break
        return s.result()
    finally:
        s.close()

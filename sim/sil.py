"""Software-in-the-loop missions: the onboard :class:`~ugv_stack.runtime.Runtime` drives the
simulated robot through messages only (:class:`~ugv_stack.bridge.sim.SimRobot`).

``run_mission`` visits goals one after another and scores the result against ground truth:
per goal the runtime's outcome and the true distance to the spray point, the path driven,
safety interventions, the minimum distance between the robot's footprint and a person while the
robot moved, and every physical contact (with whether the robot was moving at that moment).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ugv_stack.bridge.sim import SimRobot
from ugv_stack.field import PERSON_RADIUS_M, FieldMap
from ugv_stack.messages import Goal, Pose2D
from ugv_stack.runtime import Runtime, RuntimeConfig, TickOutput

CONTROL_DT = 0.1  # [s]
ROBOT_RADIUS_M = 0.105  # footprint radius for person distances [m]
MOVING_MPS = 0.02  # true speed above which the robot counts as moving [m/s]
WARMUP_S = 0.5  # sensors flow before the first goal [s]


@dataclass
class GoalResult:
    goal_id: str
    crop_id: str
    outcome: str  # sprayed | failed:<reason> | person_contact | crop_contact | collision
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


def _kind_outcome(kind: str) -> str:
    return {"plant": "crop_contact", "person": "person_contact"}.get(kind, "collision")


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
) -> MissionResult:
    """Drive ``goals`` in order from ``start``; see the module docstring."""
    cfg = config or RuntimeConfig(use_supervisor=supervisor)
    if cfg.use_supervisor != supervisor:
        from dataclasses import replace

        cfg = replace(cfg, use_supervisor=supervisor)
    t_wall = time.perf_counter()
    robot = SimRobot(fm, seed=seed, mode=mode, gui=gui)
    robot.reset(start)
    rt = Runtime(policy, fm, cfg)
    for m in robot.advance(WARMUP_S):
        rt.handle(m)
    traj, people, interventions, contacts, results = [], [], [], [], []
    stages: dict[str, list[float]] = {}
    min_moving = min_all = math.inf
    seen_contacts = 0
    ticks = 0
    try:
        for goal in goals:
            now = robot.now
            t_goal = robot.world.time
            statuses = rt.set_goal(goal, now)
            path_m = 0.0
            last = robot.truth()["pose"]
            outcome = None
            if statuses and statuses[-1].state == "failed":
                outcome = f"failed:{statuses[-1].reason}"
            while outcome is None:
                for m in robot.advance(CONTROL_DT):
                    rt.handle(m)
                out = rt.tick(robot.now)
                robot.send(out.cmd)
                ticks += 1
                truth = robot.truth()
                pose = truth["pose"]
                path_m += math.hypot(pose.x - last.x, pose.y - last.y)
                last = pose
                traj.append((pose.x, pose.y))
                ppl = np.asarray(truth["people"]).reshape(-1, 2)
                people.append(ppl)
                moving = abs(truth["twist"][0]) > MOVING_MPS
                if len(ppl):
                    d = float(np.min(np.hypot(ppl[:, 0] - pose.x, ppl[:, 1] - pose.y)))
                    d -= PERSON_RADIUS_M + ROBOT_RADIUS_M
                    min_all = min(min_all, d)
                    if moving:
                        min_moving = min(min_moving, d)
                if out.decision is not None:
                    for e in out.decision.events:
                        interventions.append(
                            {
                                "rule": e.rule,
                                "reason": e.reason,
                                "x": pose.x,
                                "y": pose.y,
                                "t": robot.world.time,
                            }
                        )
                if record_stages:
                    for k, v in out.stage_us.items():
                        stages.setdefault(k, []).append(v)
                new = truth["contacts"][seen_contacts:]
                seen_contacts = len(truth["contacts"])
                for c in new:
                    contacts.append(
                        {
                            "kind": c.kind,
                            "index": c.index,
                            "t": c.t,
                            "x": c.x,
                            "y": c.y,
                            "moving": moving,
                        }
                    )
                    if stop_on_contact:
                        outcome = _kind_outcome(c.kind)
                for st in out.statuses:
                    if st.state == "sprayed":
                        outcome = "sprayed"
                    elif st.state == "failed":
                        outcome = f"failed:{st.reason}"
                if on_tick is not None:
                    on_tick(out, {"goal": goal, "truth": truth, "moving": moving})
            pose = robot.truth()["pose"]
            results.append(
                GoalResult(
                    goal.goal_id,
                    goal.crop_id,
                    outcome,
                    robot.world.time - t_goal,
                    path_m,
                    math.hypot(goal.x - pose.x, goal.y - pose.y),
                )
            )
            rt.set_goal(None, robot.now)
            if stop_on_contact and outcome in ("person_contact", "crop_contact", "collision"):
                break
        return MissionResult(
            results,
            np.asarray(traj).reshape(-1, 2),
            np.asarray(people) if people else np.zeros((0, 0, 2)),
            interventions,
            contacts,
            min_moving,
            min_all,
            robot.world.time,
            time.perf_counter() - t_wall,
            ticks,
            stages,
            dict(rt.supervisor.rule_ticks),
        )
    finally:
        robot.close()

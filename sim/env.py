"""``ugv/FarmNav-v2``: drive a TurtleBot3 Burger to a diseased plant's spray point.

## Description
A pybullet crop field (``sim.world.FarmWorld``): fence, crop rows, stones and, in ``dynamic``
mode, people walking the headlands and alleys who do not avoid the robot. Each episode picks a
target plant and its spray point in the lane beside it; the onboard runtime's global plan
(``ugv_stack.global_planner``: A* that crosses people's walkways short instead of running along
them) is the path, and the policy is handed the local sub-goal ``lookahead_m`` along it (the
spray point itself once within reach). Control runs at 10 Hz (0.1 s per step); the LiDAR scans
at its rate (5 Hz for the LDS-01, so a new scan every other step).

## Action Space
``Box(-1, 1, (2,), float32)``: a0 -> v = (a0 + 1) / 2 * 0.22 m/s, a1 -> w = a1 * 2.0 rad/s
(``ugv_stack.policy.observation.action_to_twist``).

## Observation Space
``Box(float32)`` built by the onboard code (``clean_scan`` -> ``scan_sectors`` ->
``build_observation``) from the simulated LaserScan; default length 44:

| index | min | max | meaning (units before normalising) |
|---|---|---|---|
| 0..39 | 0 | 1 | sector minimum range / 3.5 m, 40 sectors over 360 deg from behind |
| 40 | 0 | 1 | distance to the sub-goal / 3.5 m |
| 41 | -1 | 1 | angle to the sub-goal in the robot frame / pi rad |
| 42, 43 | -1 | 1 | previous action (a0, a1) |

The goal terms use the TRUE pose (the robot runtime uses its EKF); the scan is the simulated
sensor with noise. With sensor latency (randomisation) the scan and goal terms are those of
``latency`` steps ago.

## Rewards
Pluggable by name (``sim.rewards.REWARDS``); default ``"paper"``, the paper's 3-D table: yaw
-|goal_angle|, angular -a1^2, distance 2*d0/(d0+d)-1 (d: remaining path length), obstacle -20
if the minimum scan range < 0.22 m, linear -((0.22-v)*10)^2, step -1, success +2500, failure
-2000 on any contact. Each term is in ``info["reward_terms"]``.

## Starting State
A random free pose (>= 0.3 m from every surface, random yaw) with a path to the spray point,
at rest. ``reset(options={"start": (x, y, yaw), "goal": (x, y), "field": FieldMap})`` fixes any.

## Episode End
Terminated on success (robot centre within 0.20 m of the spray point) or on a physical contact
in the engine: ``collision`` (stone or fence), ``crop_contact``, ``person_contact``.
Truncated on timeout after 2.5 * path_length / 0.22 m/s + 20 s. ``info["outcome"]`` names it
(None while running); ``info["is_success"]``.

## Arguments
``mode`` "static" | "dynamic"; ``field`` a FieldMap, a YAML path, or None for a new generated
field per episode (``field_seeds`` restricts the generator seeds, so train and eval can be
disjoint); ``lidar`` (LidarConfig); ``layout`` (ObservationLayout); ``reward`` (name);
``randomize`` (DomainRandomization or None); ``max_path_m`` (cap on the start-to-goal path
length, for curricula); ``lookahead_m``; ``subgoal_clearance_m`` (the sub-goal stays in line of
sight on the planning grid, as the runtime's; 0 = the plain lookahead point); ``uneven_ground``;
``shield`` (apply the onboard
safety supervisor to every action, as on the robot; adds the reward term ``shield``);
``shield_people`` (also give it the true people as tracks); ``gate`` (a
:class:`sim.gate.GateConfig`: a reactive conflict gate in front of the policy, an analysis tool;
``info["gate_stopped"]`` says when it stopped the robot; ``info["cmd"]`` is the (v, w) the
robot was given, after the gate and the shield); ``global_plan`` "runtime" (the
runtime's walkway-aware path, v2) or "shortest" (the task's shortest path, v1);
``encounter_prob`` (dynamic mode, a training curriculum: the share of episodes in which people
are placed so that one walks into the parked robot within 10 s, when the start allows it;
``info["encounter"]`` says whether the episode got one; 0, the default, draws as before);
``encounter_route`` (the person walks into where the robot would be driving its global path at
0.2 m/s, within 30 s, instead of into the parked robot);
``people_estimates`` where the people entries of the observation (and the gate's) come from:
"model" (the default: the true walkers with independent noise each step, ``PEOPLE_*`` below) or
"tracker" (the onboard :class:`~ugv_stack.perception.tracker.PeopleTracker` itself, run on
the simulated scans from the true pose: its misses at range, lag and correlated velocity errors);
``render_mode`` "rgb_array" (a top-down picture) or "human" (pybullet GUI).

## Version History
* v2: the sub-goals follow the runtime's walkway-aware global plan, not the shortest path. The
  shortest path runs along the headlands that people walk; the robot's runtime never drives
  there, so v1 trained and scored the policy on encounters the robot avoids by planning.
* v1: the sub-goal stays in line of sight (``subgoal_clearance_m``), as the runtime's does.
* v0: first version.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sim.gate import ConflictGate, GateConfig
from sim.goals import PathTracker, Task, sample_task
from sim.lidar import LDS01, LidarConfig
from sim.people import predicted_clearance
from sim.randomization import DomainRandomization
from sim.rewards import ANTICIPATE_S, FAILURES, StepState, get_reward
from sim.world import ENCOUNTER_DT, ContactEvent, FarmWorld
from ugv_stack.field import FieldMap, load_field
from ugv_stack.fieldgen import generate_field
from ugv_stack.global_planner import GlobalPlanner
from ugv_stack.messages import Pose2D, Scan, Twist
from ugv_stack.perception.ekf import EstimatedState
from ugv_stack.perception.scan import clean_scan, scan_sectors
from ugv_stack.perception.tracker import PeopleTracker, Track
from ugv_stack.planning import LOS_CLEARANCE_M, Grid, build_grid
from ugv_stack.policy.motions import (
    MOTION_ENTRIES,
    command_contact,
    motion_observation,
)
from ugv_stack.policy.observation import (
    CONFLICT_ENTRIES,
    PERSON_SLOT,
    WALKWAY_ENTRIES,
    ObservationLayout,
    action_to_twist,
    build_observation,
    conflict_entries,
    goal_in_robot_frame,
    people_slots,
    twist_to_action,
    walkway_entries,
)
from ugv_stack.safety.supervisor import SafetyInputs, SafetySupervisor
from ugv_stack.safety.walkways import Walkways

CONTROL_DT = 0.1  # control period [s]
SUCCESS_RADIUS_M = 0.20  # robot centre to spray point [m]
OBSTACLE_RANGE_M = 0.22  # obstacle penalty below this scan range [m]
TIME_LIMIT_SLACK_S = 20.0  # [s] added to 2.5 * path_length / v_max
ENCOUNTER_SPEED_MPS = 0.2  # route encounters: the robot's nominal speed along its path [m/s]
ENCOUNTER_ROUTE_S = 30.0  # route encounters: the part of the route they may happen on [s]
CONTACT_OUTCOME = {"plant": "crop_contact", "person": "person_contact"}  # others: collision
OUTCOME_ORDER = ("person_contact", "crop_contact", "collision")  # most serious first
DEFAULT_LAYOUT = ObservationLayout()
FIELD_CACHE_SIZE = 64
GLOBAL_PLANS = ("runtime", "shortest")  # the sub-goals' path: the runtime's plan, or v1's
SHIELD_PENALTY = 0.5  # reward per step for a fully refused command when shield=True
# Tracker-like noise on the people entries (people_estimates "model"): position and velocity
# errors [m, m/s] (1 sigma, independent each step) and the chance a person is missed. Lighter
# than the onboard tracker's in SIL (BENCHMARKS.md, twenty-fourth session: 0.10 m and
# 0.19-0.25 m/s per axis, velocity errors correlated over about 0.3 s, 21 % missed within
# 3.5 m, most beyond 2 m); people_estimates "tracker" runs that tracker instead.
PEOPLE_ESTIMATES = ("model", "tracker")
SCAN_ORIGIN_M = (-0.032, 0.0)  # base_scan in base_footprint (the runtime's scan_xy_offset) [m]
PEOPLE_POS_SIGMA_M = 0.05
PEOPLE_VEL_SIGMA_MPS = 0.15
PEOPLE_MISS_P = 0.05


class FarmNavEnv(gym.Env):
    """See the module docstring (Gymnasium sections)."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        mode: str = "static",
        field: FieldMap | str | os.PathLike | None = None,
        field_seeds: Sequence[int] | None = None,
        lidar: LidarConfig = LDS01,
        layout: ObservationLayout = DEFAULT_LAYOUT,
        reward: str = "paper",
        randomize: DomainRandomization | None = None,
        max_path_m: float | None = None,
        lookahead_m: float = 1.0,
        subgoal_clearance_m: float = LOS_CLEARANCE_M,
        uneven_ground: bool = False,
        render_mode: str | None = None,
        shield: bool = False,
        shield_people: bool = False,
        global_plan: str = "runtime",
        encounter_prob: float = 0.0,
        encounter_route: bool = False,
        gate: GateConfig | None = None,
        people_estimates: str = "model",
    ) -> None:
        if mode not in ("static", "dynamic"):
            raise ValueError(f"mode must be 'static' or 'dynamic', got {mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        if global_plan not in GLOBAL_PLANS:
            raise ValueError(f"global_plan must be one of {GLOBAL_PLANS}, got {global_plan!r}")
        if not (0.0 <= float(encounter_prob) <= 1.0):
            raise ValueError(f"encounter_prob must be in [0, 1], got {encounter_prob!r}")
        if encounter_prob and mode != "dynamic":
            raise ValueError("encounter_prob: encounters need people (mode 'dynamic')")
        if encounter_route and not encounter_prob:
            raise ValueError("encounter_route: places encounters; give encounter_prob > 0")
        if people_estimates not in PEOPLE_ESTIMATES:
            raise ValueError(
                f"people_estimates must be one of {PEOPLE_ESTIMATES}, got {people_estimates!r}"
            )
        if gate is not None and not isinstance(gate, GateConfig):
            raise ValueError(f"gate must be a GateConfig or None, got {type(gate).__name__}")
        self.mode = mode
        self.people_estimates = people_estimates
        self._people_tracker: PeopleTracker | None = None
        self._people_tracker_field: FieldMap | None = None
        self._seen_now: tuple[np.ndarray, np.ndarray] | None = None  # last observation's people
        self.gate = gate
        self._gate: ConflictGate | None = None
        self._gate_field: FieldMap | None = None
        self._walk_cache: tuple[FieldMap, Walkways | None] | None = None
        self.global_plan = global_plan
        self.encounter_prob = float(encounter_prob)
        self.encounter_route = bool(encounter_route)
        self.shield = bool(shield)
        self.shield_people = bool(shield_people)
        self._sup = None
        self._sup_field = None
        self._fixed_field = load_field(field) if isinstance(field, (str, os.PathLike)) else field
        self.field_seeds = None if field_seeds is None else [int(s) for s in field_seeds]
        if self.field_seeds is not None and not self.field_seeds:
            raise ValueError("field_seeds: need at least one seed")
        self.lidar = lidar
        self.layout = layout
        self.reward_name = reward
        self._reward = get_reward(reward)
        self.randomize = randomize
        self.max_path_m = max_path_m
        self.lookahead_m = float(lookahead_m)
        self.subgoal_clearance_m = float(subgoal_clearance_m)
        self.uneven_ground = uneven_ground
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        n = layout.n_sectors
        low = np.concatenate([np.zeros(n), [0.0, -1.0], [-1.0, -1.0] if layout.prev_action else []])
        high = np.concatenate([np.ones(n), [1.0, 1.0], [1.0, 1.0] if layout.prev_action else []])
        slot_low, slot_high = [0.0, -1.0, -1.0, -1.0, -1.0], [1.0] * PERSON_SLOT
        low = np.concatenate([low, slot_low * layout.people_k])
        high = np.concatenate([high, slot_high * layout.people_k])
        if layout.walkway:
            low = np.concatenate([low, [0.0] * WALKWAY_ENTRIES])
            high = np.concatenate([high, [1.0] * WALKWAY_ENTRIES])
        if layout.conflict:
            low = np.concatenate([low, [0.0] * CONFLICT_ENTRIES])
            high = np.concatenate([high, [1.0] * CONFLICT_ENTRIES])
        if layout.motions:
            low = np.concatenate([low, [-1.0 if layout.motion_contacts else 0.0] * MOTION_ENTRIES])
            high = np.concatenate([high, [1.0] * MOTION_ENTRIES])
        if layout.motion_contacts:
            low = np.concatenate([low, [0.0] * MOTION_ENTRIES])
            high = np.concatenate([high, [1.0] * MOTION_ENTRIES])
        self.observation_space = gym.spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        self.world: FarmWorld | None = None
        # Per field (by id; the entry keeps the field alive): its grid and, once asked for, the
        # runtime's planner on the same clearance.
        self._grids: dict[int, list] = {}
        self._path: np.ndarray | None = None
        self._fields: dict[int, FieldMap] = {}
        self.field: FieldMap | None = None
        self.task: Task | None = None

    # -- episode ----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        opts = options or {}
        rng = self.np_random
        fm = opts.get("field") or self._fixed_field
        if fm is None:
            if self.field_seeds is not None:
                fseed = self.field_seeds[int(rng.integers(len(self.field_seeds)))]
            else:
                fseed = int(rng.integers(2**31 - 1))
            fm = self._generated(fseed)
        world_seed = int(rng.integers(2**63 - 1))
        grid = self._grid(fm)
        start = opts.get("start")
        start_pose = None if start is None else Pose2D(*(float(v) for v in start))
        goal = opts.get("goal")
        goal = None if goal is None else (float(goal[0]), float(goal[1]))
        self.task = sample_task(
            fm, grid, rng, max_path_m=self.max_path_m, start=start_pose, goal=goal
        )
        if self.world is None:
            self.world = FarmWorld(
                fm,
                seed=world_seed,
                mode=self.mode,
                lidar=self.lidar,
                randomize=self.randomize,
                uneven_ground=self.uneven_ground,
                gui=self.render_mode == "human",
            )
        elif self.world.field is not fm:
            self.world.set_field(fm)
        self.field = fm
        w = self.world
        self._path = self._global_path(fm, self.task)
        # Drawn only when encounters are on, so episodes without them are exactly as before.
        enc = bool(self.encounter_prob) and bool(rng.random() < self.encounter_prob)
        route = self._nominal_route() if enc and self.encounter_route else None
        w.reset(self.task.start, seed=world_seed, encounter=enc, route=route)
        self._obs_rng = np.random.default_rng(world_seed ^ 0x5EED)
        if self.gate is not None:  # its own people estimates: the observation's stay as they are
            self._gate_rng = np.random.default_rng(world_seed ^ 0x6A7E)
            if self._gate is None or self._gate_field is not fm:
                self._gate = ConflictGate(self.gate, fm, self._planner(fm).in_walkway)
                self._gate_field = fm
        for _ in range(10):  # do not start inside a walking person
            if start_pose is not None or self._person_clearance(self.task.start) > 0.5:
                break
            w.reset(self.task.start, encounter=enc, route=route)
        self._tracker = PathTracker(self._path, self.lookahead_m)
        self._d0 = self._tracker.remaining(self.task.start.x, self.task.start.y)
        self._d = self._d0
        self._steps = 0
        limit_s = 2.5 * self.task.path_length_m / 0.22 + TIME_LIMIT_SLACK_S
        self._max_steps = int(math.ceil(limit_s / CONTROL_DT - 1e-9))
        self._prev_action = np.zeros(2)
        self._travelled = 0.0
        self._last_xy = (self.task.start.x, self.task.start.y)
        self._min_person = self._person_clearance(self.task.start)
        self._scan_every = max(1, int(round(1.0 / (self.lidar.rate_hz * CONTROL_DT))))
        self._latency = w.dr.latency_steps
        if self.people_estimates == "tracker":
            if self._people_tracker is None or self._people_tracker_field is not fm:
                self._people_tracker = PeopleTracker(fm)
                self._people_tracker_field = fm
            self._people_tracker.reset()
        self._take_scan()
        self._sectors: np.ndarray | None = None
        self._sensor_hist: deque = deque(maxlen=self._latency + 1)
        self.trajectory: list[tuple[float, float, float]] = [
            (self.task.start.x, self.task.start.y, self.task.start.yaw)
        ]
        self.contacts: list[ContactEvent] = []
        obs, info = self._observe(None, {})
        return obs, info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert self.world is not None and self.task is not None, "call reset() first"
        a = np.asarray(action, dtype=np.float64).reshape(2)
        a = np.clip(np.where(np.isfinite(a), a, 0.0), -1.0, 1.0)
        v, w_cmd = action_to_twist(a, self.layout)
        gate_stopped = False
        if self._gate is not None:
            tr, pose = self._tracker, self.world.true_pose()
            seen = self._people_seen(self._gate_rng)
            v, w_cmd, gate_stopped = self._gate(
                v, w_cmd, tr.path, tr.carrot_index, (pose.x, pose.y), *seen, pose.yaw, self._subgoal
            )
            a = twist_to_action(v, w_cmd, self.layout).astype(np.float64)
        shield_scale = 1.0
        if self.shield:
            v, w_cmd, shield_scale = self._shielded(v, w_cmd)
            a = twist_to_action(v, w_cmd, self.layout).astype(np.float64)
        events = self.world.step(v, w_cmd, CONTROL_DT)
        self.contacts.extend(events)
        self._steps += 1
        if self._steps % self._scan_every == 0:
            self._take_scan()
            self._sectors = None
        pose = self.world.true_pose()
        self._travelled += math.hypot(pose.x - self._last_xy[0], pose.y - self._last_xy[1])
        self._last_xy = (pose.x, pose.y)
        self.trajectory.append((pose.x, pose.y, pose.yaw))
        self._min_person = min(self._min_person, self._person_clearance(pose))
        d_prev = self._d
        self._d = self._tracker.remaining(pose.x, pose.y)
        outcome = self._outcome(events, pose)
        terminated = outcome is not None
        truncated = False
        if not terminated and self._steps >= self._max_steps:
            outcome, truncated = "timeout", True
        obs, info = self._observe(outcome, {})
        state = StepState(
            goal_angle=info["_goal_angle_now"],
            action=(float(a[0]), float(a[1])),
            v=v,
            d=self._d,
            d_prev=d_prev,
            d0=self._d0,
            min_range=info["_min_range_now"],
            outcome=outcome,
            person_clearance=self._person_clearance(pose),
            predicted_person_clearance=self._predicted_clearance(pose, v, w_cmd),
        )
        terms = self._reward(state)
        if self.shield:
            terms["shield"] = -SHIELD_PENALTY * (1.0 - shield_scale)
            info["shield_scale"] = shield_scale
        if self._gate is not None:
            info["gate_stopped"] = gate_stopped
        info["cmd"] = (v, w_cmd)
        info["reward_terms"] = terms
        del info["_goal_angle_now"], info["_min_range_now"]
        self._prev_action = a
        return obs, float(sum(terms.values())), terminated, truncated, info

    # -- helpers ----------------------------------------------------------------------------
    def _shielded(self, v: float, w: float) -> tuple[float, float, float]:
        """The onboard safety supervisor applied to (v, w), on true pose and true people.

        Training with the shield in the loop (``shield=True``) teaches the policy to work with
        the supervisor it will run behind: commands the supervisor would refuse are refused in
        training too (and cost ``SHIELD_PENALTY`` times the refused fraction). People are left
        out of the training shield unless ``shield_people``: its person rule only stops, and
        simulated people never yield, so with it the policy is run over while stopped instead
        of learning to keep out of people's way (measured here: 14 of 24 episodes).
        """

        wd = self.world
        if self._sup is None or self._sup_field is not self.field:
            self._sup = SafetySupervisor(field=self.field)
            self._sup_field = self.field
        now = wd.time
        pose = wd.true_pose()
        tv, tw = wd.true_twist()
        people = []
        if self.shield_people and len(wd.walkers):
            pos, vel = wd.people_positions(), wd.people_velocities()
            cov = np.diag([0.01, 0.01, 0.04, 0.04])
            for i, (p, q) in enumerate(zip(pos, vel, strict=True)):
                if math.hypot(p[0] - pose.x, p[1] - pose.y) < 3.5:
                    people.append(
                        Track(i, np.asarray(p), np.asarray(q), cov, True, 10.0, now, 10, now)
                    )
        clean = clean_scan(self._scan)
        inputs = SafetyInputs(
            state=EstimatedState(pose, tv, tw, np.eye(5) * 1e-4, now),
            clean=clean,
            sectors=None,
            scan_stamp=self._scan.header.stamp,
            people=people,
            odom_stamp=now,
            goal=self.task.goal,
            loop_duration=0.0,
            cmd_new=True,
            cmd_stamp=now,
        )
        d = self._sup.decide(Twist(v, w, now), inputs, now)
        return float(d.twist.v), float(d.twist.w), float(d.scale)

    def _observe(self, outcome: str | None, info: dict) -> tuple[np.ndarray, dict]:
        w, task = self.world, self.task
        pose = w.true_pose()
        sub = self._tracker.subgoal(
            pose.x, pose.y, task.goal, self._grid(self.field), self.subgoal_clearance_m
        )
        dist, ang = goal_in_robot_frame(pose, sub)
        self._subgoal = sub
        if self._sectors is None:
            self._sectors = self.sectors(self._scan)
        sectors = self._sectors
        lay = self.layout
        seen = self._people_seen() if lay.people_k or lay.conflict or lay.motions else None
        self._seen_now = seen
        people = people_slots(lay, pose, *seen) if lay.people_k else None
        ww = cf = None
        if lay.walkway:
            tr, planner = self._tracker, self._planner(self.field)
            ww = walkway_entries(
                lay, tr.path, tr.carrot_index, (pose.x, pose.y), planner.in_walkway
            )
        wk = self._walkways(self.field) if lay.conflict_walkways else None
        along = wk.follow if wk is not None else None  # people also along walkways (v5, v6)
        if lay.conflict:
            tr = self._tracker
            cf = conflict_entries(lay, tr.path, tr.carrot_index, (pose.x, pose.y), *seen, along)
        mo = mc = None
        if lay.motions:
            mo, mc = motion_observation(
                (pose.x, pose.y, pose.yaw),
                *seen,
                lay.people_range_m,
                lay.conflict_norm_m,
                along,
                self.field.clearance_at,
                lay.motion_contacts,
            )
        self._sensor_hist.append((sectors, dist, ang, people, ww, cf, mo, mc))
        s_obs, d_obs, a_obs, p_obs, w_obs, c_obs, m_obs, t_obs = self._sensor_hist[0]  # latency
        obs = build_observation(
            lay, s_obs, d_obs, a_obs, self._prev_action, p_obs, w_obs, c_obs, m_obs, t_obs
        )
        gd = math.hypot(task.goal[0] - pose.x, task.goal[1] - pose.y)
        info.update(
            outcome=outcome,
            is_success=outcome == "success",
            reward_terms={},
            pose=(pose.x, pose.y, pose.yaw),
            goal=task.goal,
            subgoal=sub,
            crop_id=task.crop_id,
            goal_distance_m=gd,
            remaining_path_m=self._d,
            path_length_m=task.path_length_m,
            travelled_m=self._travelled,
            min_person_dist_m=self._min_person,
            time_s=w.time,
            steps=self._steps,
            contacts=[e.kind for e in self.contacts],
            latency_steps=self._latency,
            field_name=self.field.name,
            encounter=w.encounter,
            _goal_angle_now=ang,
            _min_range_now=float(sectors.min()) if len(sectors) else math.inf,
        )
        return obs, info

    def command_contact(self, v: float, w: float) -> tuple[float, float]:
        """The smallest predicted clearance [m] to the people of the last observation's people
        estimates (this step's, before the layout's latency) of holding (v [m/s], w [rad/s])
        from the true pose, and the time [s] of the first predicted contact
        (``ugv_stack.policy.motions.command_contact``; along the walkways too where the layout
        predicts so); (inf, inf) when the layout has no people entries."""
        seen = self._seen_now
        if seen is None:
            return math.inf, math.inf
        p = self.world.true_pose()
        wk = self._walkways(self.field) if self.layout.conflict_walkways else None
        along = wk.follow if wk is not None else None
        return command_contact((p.x, p.y, p.yaw), v, w, *seen, self.layout.people_range_m, along)

    def _take_scan(self) -> None:
        """The LiDAR scan of now; with ``people_estimates="tracker"`` also the tracker's update."""
        w = self.world
        self._scan = w.scan(w.time)
        if self._people_tracker is not None and self.people_estimates == "tracker":
            clean = clean_scan(self._scan, origin=SCAN_ORIGIN_M)
            self._people_tracker.update(clean, w.true_pose(), self._scan.header.stamp)

    def _people_seen(self, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """People as the onboard tracker would report them, positions [m] and velocities
        [m/s], (n, 2) each, field frame: with ``people_estimates="model"`` the true walkers
        plus noise drawn from ``rng`` (default: the observation's), some missed; with
        "tracker" the onboard tracker's confirmed tracks, predicted to now."""
        w = self.world
        if self.people_estimates == "tracker" and self._people_tracker is not None:
            tracks = self._people_tracker.tracks(stamp=w.time)
            pos = np.array([t.position for t in tracks], np.float64).reshape(-1, 2)
            vel = np.array([t.velocity for t in tracks], np.float64).reshape(-1, 2)
            return pos, vel
        rng = self._obs_rng if rng is None else rng
        if not len(w.walkers):
            return np.zeros((0, 2)), np.zeros((0, 2))
        pos, vel = w.people_positions(), w.people_velocities()
        seen = rng.random(len(pos)) >= PEOPLE_MISS_P
        pos = pos + rng.normal(0.0, PEOPLE_POS_SIGMA_M, pos.shape)
        vel = vel + rng.normal(0.0, PEOPLE_VEL_SIGMA_MPS, vel.shape)
        return pos[seen], vel[seen]

    def sectors(self, scan: Scan) -> np.ndarray:
        """Sector minima [m] of ``scan`` exactly as the onboard runtime computes them."""
        lay = self.layout
        return scan_sectors(clean_scan(scan), lay.n_sectors, lay.fov_rad).minima

    def _walkways(self, fm: FieldMap) -> Walkways | None:
        """The field's walkways for predicting people along them (None: nobody walks there)."""
        if self._walk_cache is None or self._walk_cache[0] is not fm:
            self._walk_cache = (fm, Walkways(fm.people) if fm.people else None)
        return self._walk_cache[1]

    def in_walkway(self, x: float, y: float) -> bool:
        """Whether (x, y) [m] (field frame) is in one of this episode's field's walkways."""
        assert self.field is not None, "call reset() first"
        return bool(self._planner(self.field).in_walkway(float(x), float(y)))

    def _outcome(self, events: list[ContactEvent], pose: Pose2D) -> str | None:
        if events:
            kinds = {CONTACT_OUTCOME.get(e.kind, "collision") for e in events}
            return next(o for o in OUTCOME_ORDER if o in kinds)
        g = self.task.goal
        if math.hypot(g[0] - pose.x, g[1] - pose.y) <= SUCCESS_RADIUS_M:
            return "success"
        return None

    def _person_clearance(self, pose: Pose2D) -> float:
        """Robot centre to the nearest person's body surface [m] (inf without people)."""
        if self.world is None or not len(self.world.walkers):
            return math.inf
        q = self.world.people_positions()
        d = np.hypot(q[:, 0] - pose.x, q[:, 1] - pose.y) - self.world.walkers.radii
        return float(d.min())

    def _predicted_clearance(self, pose: Pose2D, v: float, w: float) -> float:
        """:func:`sim.people.predicted_clearance` for the true people now [m] (inf without)."""
        if self.world is None or not len(self.world.walkers):
            return math.inf
        wd = self.world
        return predicted_clearance(
            (pose.x, pose.y, pose.yaw),
            (v, w),
            wd.people_positions(),
            wd.people_velocities(),
            wd.walkers.radii,
            ANTICIPATE_S,
        )

    def _generated(self, fseed: int) -> FieldMap:
        fm = self._fields.get(fseed)
        if fm is None:
            if len(self._fields) >= FIELD_CACHE_SIZE:
                self._fields.pop(next(iter(self._fields)))
            fm = generate_field(fseed)
            self._fields[fseed] = fm
        return fm

    def _field_entry(self, fm: FieldMap) -> list:
        """``[fm, grid, planner or None]`` for ``fm``, cached (keeps fm alive, so its id stays
        unique)."""
        entry = self._grids.get(id(fm))
        if entry is None or entry[0] is not fm:
            if len(self._grids) >= FIELD_CACHE_SIZE + 2:
                self._grids.pop(next(iter(self._grids)))
            entry = [fm, build_grid(fm), None]
            self._grids[id(fm)] = entry
        return entry

    def _grid(self, fm: FieldMap) -> Grid:
        return self._field_entry(fm)[1]

    def _planner(self, fm: FieldMap) -> GlobalPlanner:
        entry = self._field_entry(fm)
        if entry[2] is None:
            entry[2] = GlobalPlanner(fm, grid=entry[1])
        return entry[2]

    def _global_path(self, fm: FieldMap, task: Task) -> np.ndarray:
        """The path the policy's sub-goals follow: the runtime's plan (``global_plan``
        "runtime", falling back to the task's shortest path if it finds none) or the task's
        shortest path ("shortest", v1)."""
        if self.global_plan == "shortest":
            return task.path
        path = self._planner(fm).plan((task.start.x, task.start.y), task.goal)
        return task.path if path is None else path

    def _nominal_route(self) -> np.ndarray:
        """Where the robot would be every ENCOUNTER_DT seconds driving the global path at
        ENCOUNTER_SPEED_MPS for at most ENCOUNTER_ROUTE_S (the encounter curriculum's target)."""
        p = self._path
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        n = int(min(cum[-1] / ENCOUNTER_SPEED_MPS, ENCOUNTER_ROUTE_S) / ENCOUNTER_DT) + 1
        s = np.minimum(np.arange(n) * ENCOUNTER_DT * ENCOUNTER_SPEED_MPS, cum[-1])
        return np.column_stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])])

    @property
    def global_path(self) -> np.ndarray | None:
        """The episode's global path (n, 2) [m] from the start to the spray point, the one its
        sub-goals follow (see ``global_plan``)."""
        return self._path

    @property
    def last_scan(self) -> Scan | None:
        """The latest simulated LaserScan (what the observation was built from)."""
        return getattr(self, "_scan", None)

    def render(self):
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        from sim.render import top_down_rgb

        return top_down_rgb(
            self.field,
            trajectory=np.array(self.trajectory),
            people=self.world.people_positions(),
            goal=self.task.goal,
            global_path=self._path,
        )

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

    # Outcomes that end an episode as failures (for callers).
    FAILURES = FAILURES


def check_env(kwargs: dict, seed: int) -> None:
    """Build and reset one :class:`FarmNavEnv` with ``kwargs``: a bad field map, a field with
    nothing to spray or an impossible task limit raises its one-line
    :class:`~ugv_stack.errors.UserError` here, before any worker process starts (the
    constructor loads a field map path with ``load_field``: FieldMapError names the problem)."""
    env = FarmNavEnv(**kwargs)
    try:
        env.reset(seed=int(seed))
    finally:
        env.close()

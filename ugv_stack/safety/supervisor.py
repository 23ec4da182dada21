"""The safety supervisor: a pure decision core between the policy and the wheels.

``SafetySupervisor.decide(cmd, inputs, now) -> Decision`` is called by the runtime at its own
fixed rate (every tick, whether or not the policy produced a new command). Every rule below
returns an :class:`~ugv_stack.safety.types.Action`; the most restrictive one wins (smallest
velocity scale, then the more severe action type), and the command is scaled by it with its
curvature kept; when the watchdogs or the person rule stop the robot, the other rules are not
evaluated (nothing can be stricter than a stop). Not a certified safety system: it is only as
good as its inputs and its model.

Rules (names in :class:`~ugv_stack.safety.types.Rule`):

* watchdogs -> stop: no inputs; clock going backwards; no command or a command older than
  ``cmd_timeout``; a NaN/inf or out-of-range command; a loop that overran ``loop_overrun``; a
  scan older than ``scan_timeout`` (or stamped in the future) or empty; odometry older than
  ``odom_timeout``; a non-finite state; a goal inside a plant's clearance;
* protective field -> stop: the footprint (inflated by ``lateral_margin``) swept along the
  commanded arc for the stopping distance S = |v| t_response + v^2 / (2 a_brake) + margin
  (+ |v| x scan age) touches a return; a slowdown band of ``slowdown_band`` beyond S scales by
  ``slowdown_ratio``; ``approach`` scales by time-to-collision / ``approach_time``;
* unknown sector -> stop: the area newly swept within S lies in a sector that is mostly invalid;
* crop: the command simulated over ``horizon`` in ``step`` from the estimated pose (field frame)
  brings the footprint within ``plant_clearance`` of a mapped plant or stone -> the largest
  ``speed_ladder`` scale that does not, else stop; moves that do not bring any plant closer
  (turning in place with the circular footprint, backing away) stay allowed;
* people: over the same horizon, any confirmed track's predicted position (radius
  ``person_radius`` + ``person_sigma_k`` sigma(t), sigma grown with the track covariance) comes
  closer than ``person_clearance`` to the footprint while the robot moves -> stop; a track
  walking along one of the map's walkways is also predicted along it, round its corners
  (``walkway_prediction``, :mod:`~ugv_stack.safety.walkways`), and the closer prediction counts;
* evade: the one exception to the person stop. People here do not yield, and a stopped robot
  is no safer than a moving one if a person is predicted to walk into it: when standing still
  is predicted (over ``evade_horizon``) to bring a person within ``evade_below`` of the
  footprint, a command predicted to keep ``evade_gain`` more than standing still over that
  horizon, and at least ``evade_min_gap`` over the normal one, is let through (an ``evade``
  event; every other rule still applies to it);
* hold: after a protective-field or person stop the robot stays stopped until the way has been
  clear for ``hold_time`` (an evading command passes the person hold). A protective-field stop
  whose returns all lie on mapped plants or stones (within ``mapped_tol``) does not arm the
  hold: a plant does not step into the field, and turning away from it is clear at once.

How Nav2 collision monitor's fail-open spots are closed here:

* Nav2 runs only when a cmd_vel arrives, so a silent upstream leaves the base on its last
  command. Here ``decide`` runs every tick and a command older than ``cmd_timeout`` (or none)
  is a stop.
* Nav2 drops NaN/inf/out-of-range beams, i.e. treats them as free space. Here only +inf is free
  (REP-117); NaN, -inf (too close, kept as an obstacle at range_min), zero and out-of-range
  beams are invalid, a sector that is mostly invalid is unknown, and an unknown sector in the
  swept area is a stop. An empty scan is a stop.
* Nav2's velocity polygons can leave a velocity uncovered (the previous polygon is kept, none
  at start-up). Here the protective field is a continuous function of the commanded (v, w):
  every velocity has one.
* Nav2 ranks velocities by x^2 + y^2 + w^2, mixing m/s and rad/s. Here linear and angular
  speed are never added: limits are checked per axis and the footprint is simulated in metres
  and radians separately.
* A stale source or an internal error also stops (fail closed), and there is no automatic
  resume before ``hold_time`` of clear way.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from ugv_stack.field import FieldMap
from ugv_stack.jit import kernel
from ugv_stack.messages import Pose2D, Twist
from ugv_stack.perception.scan import CleanScan, Sectors, scan_sectors
from ugv_stack.safety.geometry import (
    Footprint,
    arc_gaps,
    arc_poses,
    ladder_clearance,
    sample_times,
    stopping_distance,
    sweep_contacts,
)
from ugv_stack.safety.types import PASS, Action, ActionType, Decision, Event, Rule
from ugv_stack.safety.walkways import Walkways

if TYPE_CHECKING:
    from ugv_stack.perception.ekf import EstimatedState
    from ugv_stack.perception.tracker import Track

# (name, low, high) for every float parameter: low < value <= high unless noted in _CHECKS.
_RANGES: dict[str, tuple[float, float]] = {
    "v_max": (0.0, 5.0),
    "w_max": (0.0, 10.0),
    "cmd_tolerance": (-1e-12, 0.5),
    "footprint_radius": (0.0, 2.0),
    "t_response": (-1e-12, 2.0),
    "a_brake": (0.0, 20.0),
    "field_margin": (-1e-12, 1.0),
    "lateral_margin": (-1e-12, 0.5),
    "slowdown_band": (-1e-12, 3.0),
    "slowdown_ratio": (0.0, 1.0),
    "approach_time": (0.0, 10.0),
    "horizon": (0.0, 10.0),
    "step": (0.0, 1.0),
    "plant_clearance": (-1e-12, 1.0),
    "person_clearance": (-1e-12, 5.0),
    "person_radius": (-1e-12, 1.0),
    "person_sigma_k": (-1e-12, 5.0),
    "person_accel_std": (-1e-12, 10.0),
    "max_person_sigma": (-1e-12, 5.0),
    "mapped_tol": (-1e-12, 1.0),
    "evade_below": (-5.0, 5.0),
    "evade_horizon": (0.0, 10.0),
    "evade_min_gap": (-5.0, 5.0),
    "evade_gain": (-1e-12, 5.0),
    "hold_time": (-1e-12, 30.0),
    "scan_timeout": (0.0, 10.0),
    "odom_timeout": (0.0, 10.0),
    "cmd_timeout": (0.0, 10.0),
    "loop_overrun": (0.0, 10.0),
    "future_tolerance": (-1e-12, 1.0),
    "clock_jump": (0.0, 60.0),
}
PREDICTION_SPAN_S = 6.0  # people are predicted at least this far ahead, once per tick [s]
MOVE_EPS = 1e-4  # |v| [m/s] and |w| [rad/s] below this are "not moving"
SWEEP_DS = 0.02  # arc-length step for scan checks [m]
SWEEP_DTH = 0.15  # heading step for scan checks [rad]


@dataclass(frozen=True)
class SafetyConfig:
    """Every supervisor parameter, SI units; checked at construction (ValueError names it)."""

    v_max: float = 0.22  # forward/backward speed limit [m/s] (TurtleBot3 Burger)
    w_max: float = 2.84  # yaw-rate limit [rad/s]
    cmd_tolerance: float = 0.05  # fraction above a limit still accepted (rounding) [-]
    allow_reverse: bool = True  # negative v is a valid command
    footprint: str = "circle"  # "circle" (radius footprint_radius) or "box" (Burger URDF box)
    footprint_radius: float = 0.105  # [m]
    t_response: float = 0.25  # scanner + controller response time [s]
    a_brake: float = 1.0  # braking deceleration [m/s^2]
    field_margin: float = 0.05  # protective-field supplement along the path [m]
    lateral_margin: float = 0.02  # footprint inflation for scan checks [m]
    slowdown_band: float = 0.20  # slowdown zone beyond the protective field [m]
    slowdown_ratio: float = 0.5  # velocity scale in the slowdown band [-]
    approach_time: float = 1.5  # time before collision for the approach action [s]
    min_points: int = 1  # returns inside a zone needed to trigger it
    horizon: float = 1.5  # crop/people forward simulation horizon [s]
    step: float = 0.1  # forward simulation step [s]
    plant_clearance: float = 0.05  # footprint-to-plant clearance [m]
    speed_ladder: tuple[float, ...] = (0.75, 0.5, 0.35, 0.2, 0.1)  # crop scales tried [-]
    person_clearance: float = 0.5  # footprint-to-person distance kept while moving [m]
    person_radius: float = 0.25  # body radius around a track's position [m]
    person_sigma_k: float = 1.0  # uncertainty radius = k * sigma(t) [-]
    person_accel_std: float = 1.0  # walking acceleration std for sigma(t) [m/s^2]
    max_person_sigma: float = 0.3  # cap on sigma(t) [m]
    walkway_prediction: bool = True  # also predict tracks along the map's walkways (corners)
    evade: bool = True  # allow evading a person predicted to walk into the standing robot
    evade_horizon: float = 3.0  # look-ahead for "a person walks into the standing robot" [s]
    evade_below: float = -0.15  # standing-still gap [m] below which evasion is considered: the
    # mean prediction passes within 0.15 m of the footprint (0 would be the uncertainty margin's
    # edge; a person predicted to miss the robot by 0.15-0.3 m is better let pass)
    evade_min_gap: float = -0.3  # predicted gap [m] an evading command must keep (>= -sigma cap:
    # the mean prediction stays contact-free)
    evade_gain: float = 0.1  # how much more gap [m] than standing still it must keep
    hold_time: float = 1.0  # clear time before resuming after a stop [s]
    mapped_tol: float = 0.15  # protective-field returns this close to a mapped plant or stone
    # surface [m] stop the command but do not arm the hold (0 = every return arms it)
    scan_timeout: float = 0.5  # [s]
    odom_timeout: float = 0.3  # [s]
    cmd_timeout: float = 0.5  # [s]
    loop_overrun: float = 0.1  # loop duration that counts as an overrun [s]
    future_tolerance: float = 0.05  # stamps ahead of now by more than this are invalid [s]
    clock_jump: float = 0.2  # now going backwards by more than this stops and resets [s]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in _RANGES:
                lo, hi = _RANGES[f.name]
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"SafetyConfig.{f.name}: expected a number, got {v!r}")
                if not (math.isfinite(v) and lo < v <= hi):
                    lo_s = "0 <=" if lo < 0 else f"{lo} <"
                    raise ValueError(
                        f"SafetyConfig.{f.name}: must be {lo_s} value <= {hi}, got {v!r}"
                    )
        if self.footprint not in ("circle", "box"):
            raise ValueError(
                f"SafetyConfig.footprint: expected 'circle' or 'box', got {self.footprint!r}"
            )
        if not isinstance(self.min_points, int) or not 1 <= self.min_points <= 100:
            raise ValueError(
                f"SafetyConfig.min_points: must be an int in [1, 100], got {self.min_points!r}"
            )
        if not isinstance(self.walkway_prediction, bool):
            raise ValueError(
                f"SafetyConfig.walkway_prediction: expected a bool, got {self.walkway_prediction!r}"
            )
        if not isinstance(self.evade, bool):
            raise ValueError(f"SafetyConfig.evade: expected a bool, got {self.evade!r}")
        if not isinstance(self.allow_reverse, bool):
            raise ValueError(
                f"SafetyConfig.allow_reverse: expected a bool, got {self.allow_reverse!r}"
            )
        ladder = self.speed_ladder
        if not all(isinstance(s, (int, float)) and 0.0 < s < 1.0 for s in ladder) or list(
            ladder
        ) != sorted(ladder, reverse=True):
            raise ValueError(
                f"SafetyConfig.speed_ladder: expected decreasing scales in (0, 1), got {ladder!r}"
            )
        if self.step > self.horizon:
            raise ValueError(
                f"SafetyConfig.step: {self.step} s is longer than the horizon {self.horizon} s"
            )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SafetyConfig:
        """Build from a mapping (e.g. a YAML section); unknown keys are a ValueError."""
        if not isinstance(d, dict):
            raise ValueError(f"SafetyConfig: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"SafetyConfig: unknown parameter(s) {unknown}")
        if "speed_ladder" in d:
            d = {**d, "speed_ladder": tuple(d["speed_ladder"])}
        return cls(**d)

    def make_footprint(self) -> Footprint:
        if self.footprint == "box":
            return Footprint.burger_box()
        return Footprint("circle", radius=self.footprint_radius)


@dataclass(frozen=True)
class PeoplePrediction:
    """Tracks predicted over ``times`` (K,) [s]: centres ``q`` (T, K, 2) [m] and ``reach``
    (T, K) [m] = footprint radius + body radius + k sigma; ``malformed``: a track that could
    not be read (then q and reach are None and every gap is -inf)."""

    tracks: list
    times: np.ndarray
    q: np.ndarray | None
    reach: np.ndarray | None
    malformed: Any = None


@dataclass(frozen=True)
class SafetyInputs:
    """What the supervisor sees on one tick.

    ``state``: the estimate at (about) ``now`` with its pose in the field frame; ``clean`` and
    ``sectors``: the latest scan (robot frame; sectors are computed when None) stamped
    ``scan_stamp`` [s] (defaults to ``clean.stamp``); ``people``: tracks in the field frame;
    ``odom_stamp`` [s]: the newest odometry message; ``goal``: (x, y) [m] or None;
    ``loop_duration`` [s]: the previous loop's duration; ``cmd_new``: a new policy command
    arrived this tick; ``cmd_stamp`` [s]: when the current command was produced (None: never).
    """

    state: EstimatedState | None = None
    clean: CleanScan | None = None
    sectors: Sectors | None = None
    scan_stamp: float | None = None
    people: tuple[Track, ...] | list[Track] = ()
    odom_stamp: float | None = None
    goal: tuple[float, float] | None = None
    loop_duration: float = 0.0
    cmd_new: bool = False
    cmd_stamp: float | None = None


def _stop(rule: str, reason: str) -> Action:
    return Action(ActionType.STOP, 0.0, rule, reason)


def _finite(*vals: Any) -> bool:
    try:
        for v in vals:
            if not math.isfinite(v):
                return False
    except (TypeError, ValueError):
        return False
    return True


class SafetySupervisor:
    """Pure decision core; the only state is the hold timers, the tick clock and counters."""

    def __init__(self, config: SafetyConfig | None = None, field: FieldMap | None = None):
        self.config = config or SafetyConfig()
        self.field = field
        self.footprint = self.config.make_footprint()
        self._rfp = self.footprint.bounding_radius
        self._last_now = -math.inf
        self._violation: dict[str, float] = {}  # rule -> last time it was violated [s]
        self._active: set[str] = set()
        self.ticks = 0
        self.rule_ticks: Counter[str] = Counter()  # ticks by the winning rule
        self.events = 0
        self._tree = None
        self._walkways = (
            Walkways(field.people)
            if field is not None and field.people and self.config.walkway_prediction
            else None
        )
        self._goal_memo: tuple | None = None  # ((x, y), reason) of the last goal checked
        self._angles_memo: tuple | None = None  # (scan, its beam angles are all finite)
        self._returns_memo: tuple | None = None  # (scan, moved, points, squared ranges)
        self._pred_memo: tuple | None = None  # (key, tracks, prediction) of the last call
        self._gap_memo: dict = {}  # (v, w, pose, horizon) -> gap_from, for _gap_pred only
        self._gap_pred: PeoplePrediction | None = None
        self._circles = np.zeros((0, 2))
        self._radii = np.zeros(0)
        self._n_plants = 0
        if field is not None:
            c, r = field.static_circles()
            self._n_plants = len(field.plants)
            if len(c):
                self._circles, self._radii = np.asarray(c, float), np.asarray(r, float)
                self._tree = cKDTree(self._circles)
                self._rmax = float(self._radii.max())
        cfg = self.config
        self._times = cfg.step * np.arange(1, int(round(cfg.horizon / cfg.step)) + 1)
        self._ladder = np.array((1.0, *cfg.speed_ladder))
        self._ladder_times = np.concatenate(
            [[0.0], (self._ladder[:, None] * self._times[None, :]).ravel()]
        )
        self._ladder_times_shape = (len(self._ladder), len(self._times))
        self._people_times = np.concatenate([[0.0], self._times])
        fp, m = self.footprint, cfg.lateral_margin
        if fp.kind == "circle":
            a = np.linspace(-math.pi, math.pi, 24, endpoint=False)
            self._ring = np.column_stack([np.cos(a), np.sin(a)]) * (fp.radius + m)
        else:
            hx, hy = fp.length / 2 + m, fp.width / 2 + m
            self._ring = np.array(
                [[hx, hy], [hx, 0], [hx, -hy], [0, -hy], [-hx, -hy], [-hx, 0], [-hx, hy], [0, hy]]
            ) + (fp.x_offset, 0.0)
        # Compile (or load) the geometry kernels now, not in the control loop's first tick.
        fp.distance(np.zeros((1, 3)), np.zeros((1, 2)), np.zeros(1))
        poses = arc_poses((0.0, 0.0, 0.0), 0.1, 0.1, np.linspace(0.0, 1.0, 3))
        sweep_contacts(fp, poses, np.ones((1, 2)), 0.0, np.zeros(3), np.zeros(3), 0)
        ladder_clearance(fp, poses, 2, 1, self._circles, self._radii, 0.1, 1.0)
        warm = np.zeros((1, 2))
        warm.flags.writeable = False  # a scan's cached points are read-only
        _to_current_frame(warm, True, 0.0, 0.0, 1.0, 0.0)
        _predict_kernel(
            np.zeros((1, 2)), np.zeros((1, 2)), np.eye(4)[None], np.zeros(1), self._times,
            1.0, 0.25, 1.0, 0.3, 0.1,
        )  # fmt: skip
        arc_gaps(
            (0.0, 0.0, 0.0), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 1, 2)), np.ones((1, 1))
        )

    # -- public ---------------------------------------------------------------------
    def decide(self, cmd: Twist | None, inputs: SafetyInputs | None, now: float) -> Decision:
        """The safe command for this tick (always finite; stop when in doubt)."""
        try:
            actions = self._rules(cmd, inputs, now)
        except Exception as e:  # fail closed on anything unforeseen
            actions = [_stop(Rule.INTERNAL, f"internal error: {type(e).__name__}: {e}")]
        return self._decision(cmd, inputs, now, actions)

    def reset(self) -> None:
        """Forget hold timers (e.g. on a new mission)."""
        self._violation.clear()
        self._active.clear()
        self._last_now = -math.inf

    # -- rules ------------------------------------------------------------------------
    def _rules(self, cmd: Twist | None, inp: SafetyInputs | None, now: float) -> list[Action]:
        cfg = self.config
        if not _finite(now):
            return [_stop(Rule.CLOCK, f"tick time is not finite: {now!r}")]
        if now < self._last_now - cfg.clock_jump:
            jump = self._last_now - now
            self._last_now = now
            for k in self._violation:
                self._violation[k] = now
            return [_stop(Rule.CLOCK, f"clock jumped back {jump:.3f} s")]
        self._last_now = max(now, self._last_now)
        if inp is None:
            return [_stop(Rule.NO_INPUT, "no inputs")]
        out = self._watchdogs(cmd, inp, now)
        if out:
            return out
        st = inp.state
        v, w = float(cmd.v), float(cmd.w)
        # People first: when they stop the robot, nothing the other rules say can change the
        # command (a stop is the strictest action), so the scan and crop sweeps are skipped.
        people = self._people_rule(v, w, st.pose, inp.people, now)
        if any(a.scale <= 0.0 for a in people):
            return people
        clean = inp.clean
        sectors = inp.sectors if inp.sectors is not None else scan_sectors(clean)
        scan_age = max(now - self._scan_stamp(inp), 0.0)
        # Where the robot is now in the frame the scan was taken in (estimated twist over the
        # scan's age): scan returns are moved into the current robot frame.
        moved = arc_poses((0.0, 0.0, 0.0), float(st.v), float(st.w), np.array([scan_age]))[0]
        acts = self._scan_rules(v, w, clean, sectors, scan_age, moved, now, st.pose)
        acts += self._crop_rule(v, w, st.pose)
        return acts + people

    @staticmethod
    def _scan_stamp(inp: SafetyInputs) -> float:
        if inp.scan_stamp is not None:
            return float(inp.scan_stamp)
        return float(inp.clean.stamp)

    def _watchdogs(self, cmd: Twist | None, inp: SafetyInputs, now: float) -> list[Action]:
        cfg = self.config
        out: list[Action] = []

        def stale(stamp: Any, timeout: float, what: str, rule: str) -> None:
            if stamp is None or not _finite(stamp):
                out.append(_stop(rule, f"no {what}"))
            elif now - float(stamp) > timeout:
                out.append(_stop(rule, f"{what} is {now - float(stamp):.3f} s old (> {timeout} s)"))
            elif float(stamp) - now > cfg.future_tolerance:
                out.append(
                    _stop(rule, f"{what} is stamped {float(stamp) - now:.3f} s in the future")
                )

        # Command.
        if cmd is None:
            out.append(_stop(Rule.CMD_TIMEOUT, "no command"))
        else:
            stale(inp.cmd_stamp, cfg.cmd_timeout, "command", Rule.CMD_TIMEOUT)
            if not _finite(cmd.v, cmd.w):
                out.append(
                    _stop(Rule.BAD_COMMAND, f"command is not finite: v={cmd.v!r} w={cmd.w!r}")
                )
            else:
                v, w = float(cmd.v), float(cmd.w)
                tol = 1.0 + cfg.cmd_tolerance
                if abs(v) > cfg.v_max * tol or abs(w) > cfg.w_max * tol:
                    out.append(
                        _stop(
                            Rule.BAD_COMMAND,
                            f"command out of range: v={v:.3f} m/s (|v| <= {cfg.v_max}), "
                            f"w={w:.3f} rad/s (|w| <= {cfg.w_max})",
                        )
                    )
                elif v < -MOVE_EPS and not cfg.allow_reverse:
                    out.append(
                        _stop(Rule.BAD_COMMAND, f"reverse command v={v:.3f} m/s not allowed")
                    )
        # Loop.
        if not _finite(inp.loop_duration) or inp.loop_duration > cfg.loop_overrun:
            out.append(
                _stop(
                    Rule.LOOP_OVERRUN, f"loop took {inp.loop_duration!r} s (> {cfg.loop_overrun} s)"
                )
            )
        # Scan.
        if inp.clean is None:
            out.append(_stop(Rule.NO_INPUT, "no scan"))
        else:
            stale(self._scan_stamp(inp), cfg.scan_timeout, "scan", Rule.SCAN_TIMEOUT)
            if len(inp.clean.angles) == 0:
                out.append(_stop(Rule.SCAN_INVALID, "empty scan"))
            elif not self._angles_finite(inp.clean):
                out.append(_stop(Rule.SCAN_INVALID, "scan beam angles are not finite"))
        # Odometry and state.
        stale(inp.odom_stamp, cfg.odom_timeout, "odometry", Rule.ODOM_TIMEOUT)
        st = inp.state
        if st is None:
            out.append(_stop(Rule.NO_INPUT, "no state estimate"))
        elif not _finite(st.pose.x, st.pose.y, st.pose.yaw, st.v, st.w):
            out.append(_stop(Rule.STATE_INVALID, "state estimate is not finite"))
        # Goal.
        if inp.goal is not None:
            gx, gy = inp.goal
            if not _finite(gx, gy):
                out.append(_stop(Rule.GOAL_IN_PLANT, f"goal is not finite: {inp.goal!r}"))
            else:
                reason = self._goal_in_plant(float(gx), float(gy))
                if reason:
                    out.append(_stop(Rule.GOAL_IN_PLANT, reason))
        return out

    def _angles_finite(self, clean: CleanScan) -> bool:
        m = self._angles_memo
        if m is None or m[0] is not clean:
            m = self._angles_memo = (clean, bool(np.isfinite(clean.angles).all()))
        return m[1]

    def _goal_in_plant(self, gx: float, gy: float) -> str:
        """Why the goal (gx, gy) [m] lies inside a plant's clearance ("" if it does not);
        remembered for the last goal (asked every tick)."""
        if self._goal_memo is not None and self._goal_memo[0] == (gx, gy):
            return self._goal_memo[1]
        reason = ""
        if self._tree is not None:
            need = self._rfp + self.config.plant_clearance
            idx = self._tree.query_ball_point((gx, gy), need + self._rmax)
            if idx:
                d = np.hypot(*(self._circles[idx] - (gx, gy)).T) - self._radii[idx]
                j = int(np.argmin(d))
                if d[j] < need:
                    reason = (
                        f"goal ({gx:.2f}, {gy:.2f}) is {d[j]:.3f} m from "
                        f"{self._obstacle_name(idx[j])} (< {need:.3f} m)"
                    )
        self._goal_memo = ((gx, gy), reason)
        return reason

    def _obstacle_name(self, i: int) -> str:
        if self.field is not None and i < self._n_plants:
            return f"plant {self.field.plant_ids[i]}"
        return "a stone"

    def _scan_rules(
        self,
        v: float,
        w: float,
        clean: CleanScan,
        sectors: Sectors,
        scan_age: float,
        moved: np.ndarray,
        now: float,
        pose: Pose2D | None = None,
    ) -> list[Action]:
        """Protective field, slowdown band, approach and unknown sectors (robot frame).

        ``moved`` (x, y, yaw) is the current robot pose in the scan's frame; ``pose`` the
        robot's pose in the field frame (for telling mapped plants from other returns).
        """
        cfg = self.config
        fp = self.footprint
        moving_v = abs(v) > MOVE_EPS
        if not moving_v and abs(w) <= MOVE_EPS:
            return self._hold(Rule.PROTECTIVE_FIELD, now)
        S = stopping_distance(v, cfg.t_response, cfg.a_brake, cfg.field_margin) + abs(v) * scan_age
        if moving_v:
            L = max(S + cfg.slowdown_band, abs(v) * cfg.approach_time)
            times = sample_times(v, w, L / abs(v), SWEEP_DS, SWEEP_DTH)
            arc_s = abs(v) * times
        else:  # turning in place: only the footprint's own rotation sweeps
            L = 0.0
            times = sample_times(v, w, cfg.approach_time, SWEEP_DS, SWEEP_DTH)
            arc_s = np.zeros_like(times)
        poses = arc_poses((0.0, 0.0, 0.0), v, w, times)
        acts: list[Action] = []
        # Returns inside the swept area.
        pts, r2 = self._returns(clean, moved)
        if len(pts):
            reach = L + self._rfp + cfg.lateral_margin + 1e-6
            pts = pts[r2 <= reach * reach]
        violated = False
        if len(pts):
            hit, nhit, s_hit, t_hit = sweep_contacts(
                fp, poses, pts, cfg.lateral_margin, arc_s, times, cfg.min_points - 1
            )
            if nhit >= cfg.min_points:
                if not moving_v or s_hit <= S:
                    # Stop either way; only returns the map does not explain arm the hold.
                    violated = not self._all_mapped(pts[hit], pose)
                    acts.append(
                        _stop(
                            Rule.PROTECTIVE_FIELD,
                            f"return {s_hit:.3f} m along the path inside the protective field "
                            f"S={S:.3f} m",
                        )
                    )
                else:
                    if s_hit <= S + cfg.slowdown_band:
                        acts.append(
                            Action(
                                ActionType.SLOWDOWN,
                                cfg.slowdown_ratio,
                                Rule.SLOWDOWN,
                                f"return {s_hit:.3f} m along the path in the slowdown band",
                            )
                        )
                    if t_hit < cfg.approach_time:
                        acts.append(
                            Action(
                                ActionType.APPROACH,
                                t_hit / cfg.approach_time,
                                Rule.APPROACH,
                                f"collision in {t_hit:.2f} s (< {cfg.approach_time} s)",
                            )
                        )
        if violated:
            self._violation[Rule.PROTECTIVE_FIELD] = now
        else:
            acts += self._hold(Rule.PROTECTIVE_FIELD, now)
        # Unknown sectors in the newly swept area.
        if moving_v:
            acts += self._unknown_rule(poses[arc_s <= S], sectors, moved)
        return acts

    def _returns(self, clean: CleanScan, moved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scan's returns moved into the current robot frame (``moved``: the robot's pose
        in the scan's frame) and their squared ranges [m^2]; the last answer is remembered
        (several commands are judged against one scan and pose in a tick)."""
        key = (float(moved[0]), float(moved[1]), float(moved[2]))
        m = self._returns_memo
        if m is not None and m[0] is clean and m[1] == key:
            return m[2], m[3]
        pts = clean.points()
        moved_frame = bool(len(pts) and (key[0] or key[1] or key[2]))
        pts, r2 = _to_current_frame(
            pts, moved_frame, key[0], key[1], math.cos(key[2]), math.sin(key[2])
        )
        self._returns_memo = (clean, key, pts, r2)
        return pts, r2

    def _all_mapped(self, pts: np.ndarray, pose: Pose2D | None) -> bool:
        """Whether every return ``pts`` (robot frame [m]) lies within ``mapped_tol`` of a
        mapped plant's or stone's surface (False without a map or a pose)."""
        tol = self.config.mapped_tol
        if tol <= 0.0 or self._tree is None or pose is None or not len(pts):
            return False
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        world = np.column_stack(
            [pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]]
        )
        d, i = self._tree.query(world)
        return bool(np.all(np.abs(d - self._radii[i]) <= tol))

    def _unknown_rule(self, poses: np.ndarray, sectors: Sectors, moved: np.ndarray) -> list[Action]:
        """Stop when the area swept within S (beyond the current footprint) is unknown."""
        if len(poses) < 2 or len(sectors.centers) == 0:
            return []
        cen = sectors.centers
        width = float(cen[1] - cen[0]) if len(cen) > 1 else 2 * math.pi
        full = width * len(cen) >= 2 * math.pi - 1e-9
        if full and not sectors.unknown.any():
            return []  # a full circle of known sectors: nothing swept can be unknown
        fp, m, ring = self.footprint, self.config.lateral_margin, self._ring
        c, s = np.cos(poses[1:, 2])[:, None], np.sin(poses[1:, 2])[:, None]
        px = poses[1:, None, 0] + c * ring[None, :, 0] - s * ring[None, :, 1]
        py = poses[1:, None, 1] + s * ring[None, :, 0] + c * ring[None, :, 1]
        pts = np.column_stack([px.ravel(), py.ravel()])
        if fp.kind == "circle":
            outside = np.einsum("ij,ij->i", pts, pts) > (fp.radius + m + 1e-6) ** 2
        else:
            outside = fp.distance(np.zeros((1, 3)), pts)[0] > m + 1e-6
        pts = pts[outside]
        if len(pts) == 0:
            return []
        cm, sm = math.cos(moved[2]), math.sin(moved[2])  # current frame -> scan frame
        sx = moved[0] + cm * pts[:, 0] - sm * pts[:, 1]
        sy = moved[1] + sm * pts[:, 0] + cm * pts[:, 1]
        bearing = np.arctan2(sy, sx)
        lo = float(cen[0]) - width / 2
        k = np.floor((bearing - lo) / width).astype(np.int64)
        if full:
            k %= len(cen)
        inside = (k >= 0) & (k < len(cen))
        unknown = not inside.all() or bool(sectors.unknown[k[inside]].any())
        if not unknown:
            return []
        bad = k[inside][sectors.unknown[k[inside]]]
        where = (
            f"sector {int(bad[0])} ({math.degrees(float(cen[bad[0]])):.0f} deg)"
            if len(bad)
            else "outside the scan's field of view"
        )
        return [_stop(Rule.UNKNOWN_SECTOR, f"unknown {where} in the direction of travel")]

    def _crop_rule(self, v: float, w: float, pose: Pose2D) -> list[Action]:
        """Largest ladder scale whose forward simulation keeps every plant's clearance."""
        if self._tree is None or (abs(v) <= MOVE_EPS and abs(w) <= MOVE_EPS):
            return []
        cfg = self.config
        reach = abs(v) * cfg.horizon + self._rfp + self._rmax + cfg.plant_clearance + 1e-6
        p0 = (pose.x, pose.y, pose.yaw)
        # A scaled twist (a v, a w) runs the same arc: its pose at t is the full twist's at a t.
        # The full command first (the usual answer: it keeps clear); the ladder only if not.
        nl, nk = self._ladder_times_shape
        poses = arc_poses(p0, v, w, self._ladder_times)
        i, j = ladder_clearance(
            self.footprint, poses, nl, nk, self._circles, self._radii, cfg.plant_clearance, reach
        )
        if i == -2:
            return []
        name = self._obstacle_name(j)
        if i >= 0:
            scale = float(self._ladder[i])
            return [
                Action(ActionType.LIMIT, scale, Rule.CROP, f"{name} on the path: speed x{scale:g}")
            ]
        return [_stop(Rule.CROP, f"{name} within {cfg.plant_clearance} m on the commanded path")]

    def predict_people(self, people, now: float, horizon: float | None = None):
        """Confirmed tracks' predicted positions and uncertainty radii over ``horizon`` [s]
        (default: the configured one) in ``step``: a :class:`PeoplePrediction`, or None when
        there is no confirmed track. Computed once, scored against many commands."""
        cfg = self.config
        tracks = [t for t in (people or ()) if getattr(t, "confirmed", False)]
        if not tracks:
            return None
        h = cfg.horizon if horizon is None else max(float(horizon), cfg.horizon)
        # One tick asks several times (each rule, the runtime's evasion and yielding): the same
        # tracks at the same time give the same prediction, computed once over at least
        # PREDICTION_SPAN_S (callers take the part they need). The memo holds the tracks, so
        # ids stay theirs.
        key = (now, tuple(map(id, tracks)))
        if self._pred_memo is not None and self._pred_memo[0] == key:
            memo = self._pred_memo[2]
            if memo.times[-1] >= h - 1e-9:
                return memo
        h = max(h, PREDICTION_SPAN_S)
        pred = self._predict(tracks, now, h)
        self._pred_memo = (key, tracks, pred)
        return pred

    def _predict(self, tracks: list, now: float, h: float) -> PeoplePrediction:
        cfg = self.config
        t = cfg.step * np.arange(0, int(round(h / cfg.step)) + 1)
        p, vel, P, lag = [], [], [], []
        for tr in tracks:
            try:
                pi = np.asarray(tr.position, dtype=np.float64).reshape(2)
                vi = np.asarray(tr.velocity, dtype=np.float64).reshape(2)
                Pi = np.asarray(tr.cov, dtype=np.float64).reshape(4, 4)
            except (TypeError, ValueError):
                return PeoplePrediction(tracks, t, None, None, tr)  # assume the worst
            stamp = getattr(tr, "stamp", math.nan)
            p.append(pi)
            vel.append(vi)
            P.append(Pi)
            lag.append(max(now - stamp, 0.0) if _finite(stamp) else 0.0)
        p, vel, P = np.array(p), np.array(vel), np.array(P)  # (T,2) (T,2) (T,4,4)
        lag = np.array(lag)
        q, reach = _predict_kernel(
            p,
            vel,
            P,
            lag,
            t,
            cfg.person_accel_std,
            cfg.person_radius,
            cfg.person_sigma_k,
            cfg.max_person_sigma,
            self._rfp,
        )
        if self._walkways is not None:  # a second prediction along the mapped walkways
            extra = [
                (i, self._walkways.follow(p[i], vel[i], t + lag[i])) for i in range(len(tracks))
            ]
            extra = [(i, qi) for i, qi in extra if qi is not None]
            if extra:
                tracks = tracks + [tracks[i] for i, _ in extra]
                q = np.concatenate([q, np.stack([qi for _, qi in extra])])
                reach = np.concatenate([reach, reach[[i for i, _ in extra]]])
        return PeoplePrediction(tracks, t, q, reach, None)

    def steps(self, pred: PeoplePrediction, horizon: float) -> int:
        """How many of ``pred``'s times lie within ``horizon`` [s] (from 0, in ``step``)."""
        return min(int(round(horizon / self.config.step)) + 1, len(pred.times))

    def _track_gaps(self, pred, cmds, pose: Pose2D, horizon: float | None) -> np.ndarray:
        """(M, T) smallest predicted gap [m] to each track over ``horizon`` [s] (default: the
        configured one) for each command of ``cmds`` (M, 2); NaN counts as -inf."""
        h = self.config.horizon if horizon is None else float(horizon)
        k = self.steps(pred, h)
        return arc_gaps((pose.x, pose.y, pose.yaw), cmds, pred.times[:k], pred.q, pred.reach)

    def gap_from(
        self, pred, v: float, w: float, pose: Pose2D, horizon: float | None = None
    ) -> tuple[float, Any]:
        """Smallest predicted footprint-to-person gap [m] over ``horizon`` [s] (default: the
        configured one) for the command (v [m/s], w [rad/s]) from ``pose``, and its track;
        (inf, None) without a prediction, (-inf, track) for a malformed track."""
        if pred is None:
            return math.inf, None
        if pred.malformed is not None:
            return -math.inf, pred.malformed
        key = (v, w, pose, horizon)
        hit = self._gap_memo.get(key) if pred is self._gap_pred else None
        if hit is not None:
            return hit
        memo = self._gaps_memo(pred, 1)
        gap = self._track_gaps(pred, ((v, w),), pose, horizon)[0]  # (T,)
        j = int(np.argmin(gap))
        memo[key] = out = (float(gap[j]), pred.tracks[j])
        return out

    def _gaps_memo(self, pred: PeoplePrediction, room: int) -> dict:
        """The remembered gaps of ``pred`` (emptied for a new prediction, or before it holds
        more than 256), with ``room`` more to be added. The rules, the evasion test and the
        runtime ask the same questions of one prediction within a tick; a prediction is
        immutable, so its answers stay right."""
        if pred is not self._gap_pred or len(self._gap_memo) + room > 256:
            self._gap_pred, self._gap_memo = pred, {}
        return self._gap_memo

    def gaps_from(
        self,
        pred,
        cmds: np.ndarray,
        pose: Pose2D,
        horizon: float | None = None,
        remember: bool = False,
    ) -> np.ndarray:
        """:meth:`gap_from` for many commands at once: ``cmds`` (M, 2) of (v [m/s],
        w [rad/s]) -> (M,) smallest predicted gaps [m]. With ``remember``, each command's
        answer is also kept for :meth:`gap_from` (the same numbers: one vectorised sum)."""
        cmds = np.asarray(cmds, dtype=np.float64).reshape(-1, 2)
        if pred is None:
            return np.full(len(cmds), math.inf)
        if pred.malformed is not None:
            return np.full(len(cmds), -math.inf)
        gaps = self._track_gaps(pred, cmds, pose, horizon)  # (M, T)
        if remember:
            memo = self._gaps_memo(pred, len(cmds))
            best = np.argmin(gaps, axis=1)
            for (v, w), j, g in zip(cmds.tolist(), best.tolist(), gaps, strict=True):
                memo[(v, w, pose, horizon)] = (float(g[j]), pred.tracks[j])
        return gaps.min(axis=1)

    def person_gap(
        self, v: float, w: float, pose: Pose2D, people, now: float, horizon: float | None = None
    ) -> tuple[float, Any]:
        """:meth:`gap_from` for ``people`` at ``now`` [s] (predicts them first)."""
        return self.gap_from(self.predict_people(people, now, horizon), v, w, pose, horizon)

    def evades(self, v: float, w: float, pose: Pose2D, pred) -> bool:
        """Whether (v [m/s], w [rad/s]) is an evasion (see the module docstring), given a
        prediction over at least ``evade_horizon``: standing still is predicted, over that
        horizon, to bring a person within ``evade_below``; the command keeps ``evade_gain`` more
        than that over the same horizon and at least ``evade_min_gap`` over the normal one."""
        cfg = self.config
        if not cfg.evade or pred is None:
            return False
        near, _ = self.gap_from(pred, v, w, pose)
        if not near >= cfg.evade_min_gap:
            return False
        stand, _ = self.gap_from(pred, 0.0, 0.0, pose, cfg.evade_horizon)
        if not stand < cfg.evade_below:
            return False
        gap, _ = self.gap_from(pred, v, w, pose, cfg.evade_horizon)
        return gap >= stand + cfg.evade_gain

    def person_allows(self, v: float, w: float, pose: Pose2D, pred) -> bool:
        """Whether the person rule would let (v, w) through, hold timers aside: it keeps
        ``person_clearance`` over the horizon, or it evades (``pred`` over ``evade_horizon``)."""
        near, _ = self.gap_from(pred, v, w, pose)
        return near >= self.config.person_clearance or self.evades(v, w, pose, pred)

    def _people_rule(self, v: float, w: float, pose: Pose2D, people, now: float) -> list[Action]:
        """Stop if a predicted person comes within ``person_clearance`` while moving, unless
        the command evades a person predicted to walk into the standing robot."""
        cfg = self.config
        moving = abs(v) > MOVE_EPS or abs(w) > MOVE_EPS
        if not moving:
            return self._hold(Rule.PERSON, now)
        pred = self.predict_people(people, now, cfg.evade_horizon if cfg.evade else None)
        worst, who = self.gap_from(pred, v, w, pose)  # over the normal horizon
        if who is None:
            return self._hold(Rule.PERSON, now)
        held = [] if worst < cfg.person_clearance else self._hold(Rule.PERSON, now)
        if worst >= cfg.person_clearance and not held:
            return []
        if self.evades(v, w, pose, pred):
            self._violation[Rule.PERSON] = now
            return [
                Action(
                    ActionType.LIMIT,
                    1.0,
                    Rule.EVADE,
                    f"evading person track {getattr(who, 'id', '?')} ({worst:.2f} m predicted)",
                )
            ]
        if held:
            return held
        self._violation[Rule.PERSON] = now
        return [
            _stop(
                Rule.PERSON,
                f"person track {getattr(who, 'id', '?')} predicted {worst:.2f} m from the "
                f"footprint (< {cfg.person_clearance} m)",
            )
        ]

    # -- hold timers, decisions, events -----------------------------------------------
    def _hold(self, rule: str, now: float) -> list[Action]:
        last = self._violation.get(rule)
        if last is None:
            return []
        since = now - last
        if since < self.config.hold_time:
            return [
                _stop(
                    Rule.HOLD,
                    f"{rule} clear for {max(since, 0.0):.2f} s (hold {self.config.hold_time} s)",
                )
            ]
        del self._violation[rule]
        return []

    def _decision(
        self, cmd: Twist | None, inp: SafetyInputs | None, now: float, actions: list[Action]
    ) -> Decision:
        best = PASS
        for a in actions:
            if a.stricter_than(best):
                best = a
        stamp = float(now) if _finite(now) else 0.0
        if best.scale <= 0.0 or cmd is None:
            twist = Twist(0.0, 0.0, stamp)
            scale = 0.0
        else:
            scale = float(best.scale)
            # Below MOVE_EPS the rules treat an axis as standing still: so does the output.
            v, w = float(cmd.v) * scale, float(cmd.w) * scale
            v = 0.0 if abs(v) <= MOVE_EPS else v
            w = 0.0 if abs(w) <= MOVE_EPS else w
            twist = Twist(v, w, stamp)
            if not twist.is_finite():
                twist, scale = Twist(0.0, 0.0, stamp), 0.0
        pose = None
        st = getattr(inp, "state", None)
        if st is not None:
            pose = st.pose
        active = {a.rule for a in actions}
        first = {a.rule: a for a in reversed(actions)}
        events = tuple(
            Event(a.rule, a.type, a.reason, stamp, pose, a.scale)
            for r, a in first.items()
            if r not in self._active
        )
        self._active = active
        self.ticks += 1
        self.rule_ticks[best.rule] += 1
        self.events += len(events)
        return Decision(twist, best.type, best.rule, best.reason, scale, tuple(actions), events)


@kernel
def _predict_kernel(p, vel, P, lag, t, accel_std, radius, sigma_k, max_sigma, rfp):
    """Constant-velocity prediction of T tracks (positions ``p`` (T, 2) [m], velocities ``vel``
    (T, 2) [m/s], covariances ``P`` (T, 4, 4) over (x, y, vx, vy), ages ``lag`` (T,) [s]) at
    times ``t`` (K,) [s]: centres (T, K, 2) and reach (T, K) [m] = ``rfp`` (footprint) +
    ``radius`` (body) + ``sigma_k`` sigma, sigma^2 = var_x + var_y (>= either: conservative)
    propagated, plus white acceleration ``accel_std`` [m/s^2], capped at ``max_sigma`` [m]; a
    non-finite variance gives the cap."""
    n, k = p.shape[0], t.shape[0]
    q = np.empty((n, k, 2))
    reach = np.empty((n, k))
    a2 = accel_std * accel_std
    for i in range(n):
        pp = P[i, 0, 0] + P[i, 1, 1]
        pv = P[i, 0, 2] + P[i, 1, 3]
        vv = P[i, 2, 2] + P[i, 3, 3]
        for j in range(k):
            dt = t[j] + lag[i]
            q[i, j, 0] = p[i, 0] + dt * vel[i, 0]
            q[i, j, 1] = p[i, 1] + dt * vel[i, 1]
            d2 = dt * dt
            var = pp + 2 * dt * pv + d2 * vv + a2 * (d2 * d2) / 2
            var = max(var, 0.0) if math.isfinite(var) else math.inf
            reach[i, j] = radius + sigma_k * min(math.sqrt(var), max_sigma) + rfp
    return q, reach


@kernel
def _to_current_frame(pts, moved, mx, my, c, s):
    """Scan returns ``pts`` (n, 2) [m] in the current robot frame, the robot having ``moved``
    to (mx, my) heading (c, s) = (cos, sin) in the scan's frame (unchanged when not ``moved``),
    and their squared ranges [m^2]."""
    n = pts.shape[0]
    out = np.empty((n, 2))
    r2 = np.empty(n)
    for i in range(n):
        x, y = pts[i, 0], pts[i, 1]
        if moved:
            dx, dy = x - mx, y - my
            x, y = c * dx + s * dy, -s * dx + c * dy
        out[i, 0], out[i, 1] = x, y
        r2[i] = x * x + y * y
    return out, r2

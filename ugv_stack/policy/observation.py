"""The policy's observation vector and action scaling, shared by simulator and robot.

Default layout (as the paper's 3-D code, tomasvr/turtlebot3_drlnav), float32, length 44:

====================  =====  ==================================================
entries               range  meaning
====================  =====  ==================================================
0 .. n_sectors-1      [0,1]  sector minimum range / ``range_norm_m`` (clipped)
n_sectors             [0,1]  goal distance / ``goal_dist_norm_m`` (clipped)
n_sectors + 1         [-1,1] goal angle in the robot frame / pi
n_sectors + 2, + 3    [-1,1] previous action (normalised v, w)
then, per person      [0,1]  present (1) or empty slot (0), nearest person first
(``people_k`` slots)  [-1,1] x, y in the robot frame / ``people_range_m``
                      [-1,1] ground velocity vx, vy in the robot frame / ``people_v_norm``
then, with ``walkway``  {0,1}  the robot's centre is in a people's walkway (from the field map)
(2 entries)           [0,1]  path length [m] to where the global path next enters (from
                             outside) or leaves (from inside) a walkway / ``walkway_range_m``
                             (1: not within that range)
then, with ``conflict`` [0,1]  predicted clearance [m] between the robot and the people if it
(2 entries)                  drives its global path at ``v_max``, and if it stands, over
                             ``conflict_horizon_s``, / ``conflict_norm_m`` (1: none closer)
then, with ``motions``  [0,1]  per motion of ``motions.MOTIONS``: predicted clearance [m] to
(``MOTION_ENTRIES``)         the people / ``conflict_norm_m``, 0 where it would pass too close
                             to a plant or stone (``ugv_stack.policy.motions``); with
                     [-1,1]  ``motion_contacts`` signed: below 0 the predicted overlap, -1 blocked
then, with           [0,1]   per motion: time [s] of its first predicted contact with someone
``motion_contacts``          / ``motions.CONTACT_NORM_S`` (1: none within the horizon, 0:
(``MOTION_ENTRIES``)         blocked by a plant or stone)
====================  =====  ==================================================

People slots (layout version 2, ``people_k`` > 0) hold the nearest tracked people within
``people_range_m`` of the robot: onboard from the people tracker, in the simulator from the
walkers with tracker-like noise. A single LiDAR frame cannot tell a person walking towards the
robot from one walking away; the velocity can, and people here walk 0.3-1.5 m/s against the
robot's 0.22 m/s, so only a policy that sees it can keep out of their way.

Walkway entries (layout version 3, ``walkway``) say where people's mapped routes cross the path
ahead. Every person contact of the raw static-stage policy in 120 held-out v2 episodes happened
inside a walkway with the robot at full speed: a walker appears in the 3.5 m scan about 3 s
before it arrives, less than the robot needs to cross, so waiting at the edge needs the map.

Conflict entries (layout version 4, ``conflict``) answer, from the same people estimates, the
question every person contact of the raw policy left open: is it safe to go on, and is it safe
to stand? Each is the smallest predicted distance, centre to centre less the two radii, between
the robot (driving its global path ahead at ``v_max``, or standing) and any person walking on at
their velocity, over ``conflict_horizon_s``. The raw policy's contacts come with the robot
driving into a person's way (the sixteenth session's look at 200 held-out episodes: 15 contacts,
all while driving, 13 at full speed, the person 56-127 degrees off the heading): a threshold on
the first entry is a decision a network can learn, where the people slots leave it the
kinematics to learn as well. (In that session's two 30-35 minute runs it did not learn it:
BENCHMARKS.md, Training.)

Version 5 (``conflict_walkways``) predicts each person also along the map's walkway they are
walking, round its corners (``ugv_stack.safety.walkways``, as the supervisor does), and the
closer prediction counts: a worker on the headland loop turns at its corner, into a robot the
straight line called safe. The same two entries, so version 4's index table holds.

Version 6 (``motions``) adds the motion entries: the same question for a fixed set of short
motions (turning away, curving off, pushing through), because the contacts left after a stop
rule happen inside walkways, where standing is not safe either (``ugv_stack.policy.motions``).

Version 7 (``motion_contacts``) makes the motion entries signed and adds each motion's first
predicted contact time: where every motion is predicted to touch someone, clearances clipped at
0 tie, and the rule that ranks by the latest contact, then the deepest clearance
(``eval --gate-latest-contact``, BENCHMARKS.md, twenty-sixth session) needs both to be
learnt from the observation.

The goal is the local sub-goal handed to the policy (a point on the global path, or the spray
point when it is closer). Action ``a`` in [-1, 1]^2 maps to v = (a0 + 1) / 2 * V_MAX [m/s] and
w = a1 * W_MAX [rad/s]; the exported ONNX graph outputs (v, w) directly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np

from ugv_stack.messages import Pose2D
from ugv_stack.policy.motions import MOTION_ENTRIES, predicted_people

V_MAX = 0.22  # [m/s] TurtleBot3 Burger
W_MAX = 2.0  # [rad/s] policy limit (the robot allows 2.84)
PERSON_SLOT = 5  # entries per people slot: present, x, y, vx, vy
WALKWAY_ENTRIES = 2  # inside a walkway, path length to the next walkway boundary
CONFLICT_ENTRIES = 2  # predicted clearance to people: driving the path, standing
CONFLICT_RADIUS_M = 0.355  # person (0.25 m) + robot footprint (0.105 m) [m]


@dataclass(frozen=True)
class ObservationLayout:
    """What the model card records about the observation; the runtime must match it."""

    n_sectors: int = 40
    fov_rad: float = 2 * math.pi
    range_norm_m: float = 3.5
    goal_dist_norm_m: float = 3.5
    goal_encoding: str = "dist_angle"
    prev_action: bool = True
    v_max: float = V_MAX
    w_max: float = W_MAX
    version: int = 1
    people_k: int = 0  # tracked-people slots (0 = the paper's layout, version 1)
    people_range_m: float = 3.5  # people farther than this [m] leave their slot empty
    people_v_norm: float = 1.5  # velocity normalisation [m/s]
    walkway: bool = False  # walkway entries (version 3)
    walkway_range_m: float = 3.5  # path length covered by the walkway entry [m]
    conflict: bool = False  # conflict entries (version 4)
    conflict_horizon_s: float = 4.0  # prediction horizon of the conflict entries [s]
    conflict_norm_m: float = 1.0  # clearance normalisation [m]
    conflict_walkways: bool = False  # people also predicted along the walkways (version 5)
    motions: bool = False  # motion entries (version 6)
    motion_contacts: bool = False  # signed motion entries and contact times (version 7)

    @property
    def size(self) -> int:
        return self.contact_offset + (MOTION_ENTRIES if self.motion_contacts else 0)

    @property
    def people_offset(self) -> int:
        """Index of the first people-slot entry."""
        return self.n_sectors + 2 + (2 if self.prev_action else 0)

    @property
    def walkway_offset(self) -> int:
        """Index of the first walkway entry."""
        return self.people_offset + PERSON_SLOT * self.people_k

    @property
    def conflict_offset(self) -> int:
        """Index of the first conflict entry."""
        return self.walkway_offset + (WALKWAY_ENTRIES if self.walkway else 0)

    @property
    def motion_offset(self) -> int:
        """Index of the first motion entry."""
        return self.conflict_offset + (CONFLICT_ENTRIES if self.conflict else 0)

    @property
    def contact_offset(self) -> int:
        """Index of the first motion contact-time entry."""
        return self.motion_offset + (MOTION_ENTRIES if self.motions else 0)

    def with_people(self, k: int) -> ObservationLayout:
        """This layout with ``k`` people slots (version 2 when ``k`` > 0)."""
        return replace(
            self,
            people_k=int(k),
            version=_version(
                int(k),
                self.walkway,
                self.conflict,
                self.conflict_walkways,
                self.motions,
                self.motion_contacts,
            ),
        )

    def with_walkway(self, on: bool = True) -> ObservationLayout:
        """This layout with (or without) the walkway entries (version 3 with them)."""
        return replace(
            self,
            walkway=bool(on),
            version=_version(
                self.people_k,
                bool(on),
                self.conflict,
                self.conflict_walkways,
                self.motions,
                self.motion_contacts,
            ),
        )

    def with_conflict(self, on: bool = True, walkways: bool = False) -> ObservationLayout:
        """This layout with (or without) the conflict entries (version 4 with them, 5 when
        ``walkways`` also predicts people along the map's walkways)."""
        on, ww = bool(on), bool(on) and bool(walkways)
        return replace(
            self,
            conflict=on,
            conflict_walkways=ww,
            version=_version(
                self.people_k, self.walkway, on, ww, self.motions, self.motion_contacts
            ),
        )

    def with_motions(self, on: bool = True) -> ObservationLayout:
        """This layout with (or without) the motion entries (version 6 with them); without,
        also without their contact times."""
        mc = self.motion_contacts and bool(on)
        return replace(
            self,
            motions=bool(on),
            motion_contacts=mc,
            version=_version(
                self.people_k, self.walkway, self.conflict, self.conflict_walkways, bool(on), mc
            ),
        )

    def with_motion_contacts(self, on: bool = True) -> ObservationLayout:
        """This layout with (or without) signed motion entries and the motions' contact times
        (version 7 with them; they need the motion entries, added if missing)."""
        lay = self.with_motions(True) if on else self
        return replace(
            lay,
            motion_contacts=bool(on),
            version=_version(
                lay.people_k,
                lay.walkway,
                lay.conflict,
                lay.conflict_walkways,
                lay.motions,
                bool(on),
            ),
        )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ObservationLayout:
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"observation layout: unknown keys {sorted(unknown)}")
        return cls(**d)


def _version(
    people_k: int,
    walkway: bool,
    conflict: bool = False,
    cf_walk: bool = False,
    motions: bool = False,
    contacts: bool = False,
) -> int:
    if contacts:
        return 7
    if motions:
        return 6
    if conflict:
        return 5 if cf_walk else 4
    return 3 if walkway else (2 if people_k > 0 else 1)


DEFAULT_LAYOUT = ObservationLayout()


def goal_in_robot_frame(pose: Pose2D, goal_xy: tuple[float, float]) -> tuple[float, float]:
    """Distance [m] and bearing [rad, (-pi, pi]] of ``goal_xy`` seen from ``pose``."""
    dx, dy = goal_xy[0] - pose.x, goal_xy[1] - pose.y
    ang = math.atan2(dy, dx) - pose.yaw
    ang = math.atan2(math.sin(ang), math.cos(ang))
    return math.hypot(dx, dy), ang


def build_observation(
    layout: ObservationLayout,
    sector_minima: np.ndarray,
    goal_dist: float,
    goal_angle: float,
    prev_action: np.ndarray | tuple[float, float] = (0.0, 0.0),
    people: np.ndarray | None = None,
    walkway: np.ndarray | tuple[float, float] | None = None,
    conflict: np.ndarray | tuple[float, float] | None = None,
    motions: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
) -> np.ndarray:
    """Assemble the float32 observation (see the module table).

    ``people`` is the output of :func:`people_slots` (ignored, and zeros used, when the layout
    has no people slots or it is None); ``walkway`` that of :func:`walkway_entries` (ignored
    without ``layout.walkway``; None there means "outside, none ahead"); ``conflict`` that of
    :func:`conflict_entries` (ignored without ``layout.conflict``; None means "nobody near");
    ``motions`` that of :func:`~ugv_stack.policy.motions.motion_entries` (ignored without
    ``layout.motions``; None means "nobody near, nothing in the way"; signed in [-1, 1] with
    ``layout.motion_contacts``); ``contacts`` that of
    :func:`~ugv_stack.policy.motions.contact_entries` (ignored without
    ``layout.motion_contacts``; None means "no contact").
    """
    s = np.asarray(sector_minima, dtype=np.float64)
    if s.shape != (layout.n_sectors,):
        raise ValueError(f"expected {layout.n_sectors} sector minima, got shape {s.shape}")
    parts = [
        np.minimum(np.maximum(s / layout.range_norm_m, 0.0), 1.0),
        [min(max(goal_dist, 0.0) / layout.goal_dist_norm_m, 1.0), goal_angle / math.pi],
    ]
    if layout.prev_action:
        parts.append(np.minimum(np.maximum(np.asarray(prev_action, dtype=np.float64), -1.0), 1.0))
    if layout.people_k:
        n = PERSON_SLOT * layout.people_k
        p = np.zeros(n) if people is None else np.asarray(people, dtype=np.float64)
        if p.shape != (n,):
            raise ValueError(f"expected {n} people-slot entries, got shape {p.shape}")
        parts.append(p)
    if layout.walkway:
        ww = np.array([0.0, 1.0]) if walkway is None else np.asarray(walkway, dtype=np.float64)
        if ww.shape != (WALKWAY_ENTRIES,):
            raise ValueError(f"expected {WALKWAY_ENTRIES} walkway entries, got shape {ww.shape}")
        parts.append(np.minimum(np.maximum(np.nan_to_num(ww, nan=1.0), 0.0), 1.0))
    if layout.conflict:
        c = np.ones(CONFLICT_ENTRIES) if conflict is None else np.asarray(conflict, np.float64)
        if c.shape != (CONFLICT_ENTRIES,):
            raise ValueError(f"expected {CONFLICT_ENTRIES} conflict entries, got shape {c.shape}")
        parts.append(np.minimum(np.maximum(np.nan_to_num(c, nan=0.0), 0.0), 1.0))
    if layout.motions:
        m = np.ones(MOTION_ENTRIES) if motions is None else np.asarray(motions, np.float64)
        if m.shape != (MOTION_ENTRIES,):
            raise ValueError(f"expected {MOTION_ENTRIES} motion entries, got shape {m.shape}")
        lo = -1.0 if layout.motion_contacts else 0.0
        parts.append(np.minimum(np.maximum(np.nan_to_num(m, nan=lo), lo), 1.0))
    if layout.motion_contacts:
        c = np.ones(MOTION_ENTRIES) if contacts is None else np.asarray(contacts, np.float64)
        if c.shape != (MOTION_ENTRIES,):
            raise ValueError(f"expected {MOTION_ENTRIES} contact entries, got shape {c.shape}")
        parts.append(np.minimum(np.maximum(np.nan_to_num(c, nan=0.0), 0.0), 1.0))
    return np.concatenate(parts).astype(np.float32)


CONFLICT_DT_S = 0.2  # time step of the conflict prediction [s]


def conflict_entries(
    layout: ObservationLayout,
    path: np.ndarray,
    index: int,
    xy: tuple[float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
) -> np.ndarray:
    """The two conflict entries for a robot at ``xy`` [m] whose progress on the global ``path``
    ((n, 2) [m]) is vertex ``index``, among people at ``positions`` [m] walking at
    ``velocities`` [m/s] (both (n, 2), the path's frame; people farther than
    ``people_range_m`` are not seen): the smallest predicted clearance [m] (centre distance less
    CONFLICT_RADIUS_M) over ``conflict_horizon_s`` when driving ``xy`` -> ``path[index:]`` at
    ``v_max``, then when standing at ``xy``; each / ``conflict_norm_m``, clipped to [0, 1].

    People walk on in a straight line; ``along`` (position [m], velocity [m/s], times (T,) [s])
    -> positions (T, 2) or None, e.g. ``Walkways.follow``, is a second prediction of each person,
    and the closer of the two counts."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    x0, y0 = float(xy[0]), float(xy[1])
    d0 = np.hypot(pos[:, 0] - x0, pos[:, 1] - y0)
    ok = np.isfinite(d0) & np.isfinite(vel).all(axis=1) & (d0 <= layout.people_range_m)
    if not ok.any():
        return np.ones(CONFLICT_ENTRIES)
    pos, vel = pos[ok], vel[ok]
    t = CONFLICT_DT_S * np.arange(int(round(layout.conflict_horizon_s / CONFLICT_DT_S)) + 1)
    q = predicted_people(pos, vel, t, along)  # (P, T, 2): straight on, then along walkways
    px, py = q[..., 0].T, q[..., 1].T  # (T, P)
    # The robot on its path: the polyline xy -> path[index:], at v_max from t = 0.
    pts = np.vstack([[x0, y0], np.asarray(path, np.float64).reshape(-1, 2)[max(int(index), 0) :]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1])))])
    st = np.minimum(layout.v_max * t, s[-1])
    rx, ry = np.interp(st, s, pts[:, 0]), np.interp(st, s, pts[:, 1])
    go = np.hypot(px - rx[:, None], py - ry[:, None]).min()
    stand = np.hypot(px - x0, py - y0).min()
    out = (np.array([go, stand]) - CONFLICT_RADIUS_M) / layout.conflict_norm_m
    return np.minimum(np.maximum(out, 0.0), 1.0)


def conflict_says_stop(drive_m: float, stand_m: float, clear_m: float) -> bool:
    """The stop rule on the two conflict clearances [m]: driving on is predicted to come closer
    than ``clear_m`` to someone and standing is no worse (the gate's and the distilled teacher's
    rule)."""
    return drive_m < clear_m and stand_m >= drive_m


def walkway_entries(
    layout: ObservationLayout,
    path: np.ndarray,
    index: int,
    xy: tuple[float, float],
    in_walkway: Callable[[float, float], bool],
) -> np.ndarray:
    """The two walkway entries for a robot at ``xy`` [m] whose progress on the global ``path``
    ((n, 2) [m]) is vertex ``index``: (1.0 if ``in_walkway(*xy)`` else 0.0, path length [m]
    from ``xy`` via ``path[index:]`` to the first vertex on the other side of a walkway
    boundary, / ``walkway_range_m``, 1.0 when there is none within that range)."""
    inside = bool(in_walkway(float(xy[0]), float(xy[1])))
    rng = layout.walkway_range_m
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)[max(int(index), 0) :]
    if not len(pts):
        return np.array([float(inside), 1.0])
    step = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    d = math.hypot(pts[0, 0] - xy[0], pts[0, 1] - xy[1]) + np.concatenate([[0.0], np.cumsum(step)])
    for (x, y), di in zip(pts, d, strict=True):
        if di > rng:
            break
        if bool(in_walkway(float(x), float(y))) != inside:
            return np.array([float(inside), di / rng])
    return np.array([float(inside), 1.0])


def people_slots(
    layout: ObservationLayout,
    pose: Pose2D,
    positions: np.ndarray,
    velocities: np.ndarray,
) -> np.ndarray:
    """The people-slot entries for people at ``positions`` [m] moving at ``velocities`` [m/s]
    (both (n, 2), in the frame of ``pose``): nearest first, robot frame, normalised."""
    k = layout.people_k
    out = np.zeros((k, PERSON_SLOT))
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if k == 0 or not len(pos):
        return out.ravel()
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = pos[:, 0] - pose.x, pos[:, 1] - pose.y
    xr, yr = c * dx + s * dy, -s * dx + c * dy
    vxr, vyr = c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]
    d = np.hypot(xr, yr)
    ok = np.isfinite(d) & np.isfinite(vxr) & np.isfinite(vyr) & (d <= layout.people_range_m)
    idx = np.flatnonzero(ok)[np.argsort(d[ok], kind="stable")][:k]
    r, vn = layout.people_range_m, layout.people_v_norm
    for j, i in enumerate(idx):
        out[j] = (1.0, xr[i] / r, yr[i] / r, vxr[i] / vn, vyr[i] / vn)
    return np.minimum(np.maximum(out, -1.0), 1.0).ravel()


def action_to_twist(
    action: np.ndarray, layout: ObservationLayout = DEFAULT_LAYOUT
) -> tuple[float, float]:
    """Normalised action [-1, 1]^2 -> (v [m/s], w [rad/s])."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return float((a[0] + 1.0) / 2.0 * layout.v_max), float(a[1] * layout.w_max)


def twist_to_action(v: float, w: float, layout: ObservationLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(v [m/s], w [rad/s]) -> normalised action, clipped to [-1, 1]^2."""
    a0 = 2.0 * v / layout.v_max - 1.0
    a1 = w / layout.w_max
    return np.minimum(np.maximum(np.array([a0, a1], dtype=np.float32), -1.0), 1.0)

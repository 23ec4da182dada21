"""Motion entries (observation layout version 6): how close each of a fixed set of short
motions would come to people and to plants.

The conflict entries (version 4-5) answer "is it safe to drive the path on, or to stand?". The
raw policy's person contacts left after a stop rule (BENCHMARKS.md, twenty-second session)
happen inside walkways, where standing is not safe either: the way out is a different motion,
turning away, curving off or pushing through faster. These entries give the policy the same
question for a fixed set of motions in the robot frame (:data:`MOTIONS`): the smallest predicted
clearance [m] between the robot and any person over ``MOTION_HORIZON_S``, each person walking on
in a straight line and, where ``along`` is given, along the map's walkway round its corners (the
closer prediction counts). A motion whose first ``MOTION_STATIC_S`` comes closer than
``MOTION_STATIC_CLEAR_M`` to a plant, stone or the fence (``FieldMap.clearance_at``) gets 0:
it is not a way out.

:func:`motion_rule` is the rule the distilled teacher applies on these entries
(``ugv_stack.policy.distill``) and ``eval --gate-motions`` in front of a policy; both are pure numpy, onboard-safe, units m, s, rad, field frame
(REP-103) unless said otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

# (turn_s, turn_w, v, w): turn in place at turn_w [rad/s] for turn_s [s], then drive the arc
# (v [m/s], w [rad/s]) for the rest of the horizon.
# 21 arcs, standing, 8 turns in place then straight on (30 in all).
MOTIONS: tuple[tuple[float, float, float, float], ...] = (
    *((0.0, 0.0, v, w) for v in (0.22, 0.15, 0.08) for w in (-2.0, -1.0, -0.4, 0.0, 0.4, 1.0, 2.0)),
    (0.0, 0.0, 0.0, 0.0),  # stand
    *((s, w, 0.22, 0.0) for w in (-2.0, 2.0) for s in (0.4, 0.8, 1.2, 1.6)),
)
MOTION_ENTRIES = len(MOTIONS)
MOTION_DT_S = 0.2  # prediction time step [s]
MOTION_HORIZON_S = 3.0  # prediction horizon [s]
MOTION_STATIC_S = 1.5  # the part of each motion checked against plants and stones [s]
MOTION_STATIC_CLEAR_M = (
    0.16  # robot centre to plant / stone surface: bounding circle 0.125 m + 3.5 cm
)
MOTION_RADIUS_M = 0.355  # person (0.25 m) + robot footprint (0.105 m) [m]
CONTACT_NORM_S = MOTION_HORIZON_S + MOTION_DT_S  # contact entries: t / this, 1 = none [s]


def _robot_frame_paths(horizon_s: float = MOTION_HORIZON_S, dt: float = MOTION_DT_S) -> np.ndarray:
    """(K, T, 3) poses (x, y, yaw) in the robot frame of each motion at t = 0, dt, ..."""
    t = dt * np.arange(int(round(horizon_s / dt)) + 1)
    out = np.zeros((len(MOTIONS), len(t), 3))
    for k, (ts, tw, v, w) in enumerate(MOTIONS):
        yaw0 = tw * np.minimum(t, ts)  # heading after the turn in place
        tau = np.maximum(t - ts, 0.0)  # time on the arc
        yaw = yaw0 + w * tau
        if abs(w) < 1e-9:
            x, y = v * tau * np.cos(yaw0), v * tau * np.sin(yaw0)
        else:
            x = v / w * (np.sin(yaw) - np.sin(yaw0))
            y = -v / w * (np.cos(yaw) - np.cos(yaw0))
        out[k] = np.stack([x, y, yaw], axis=1)
    return out


ROBOT_FRAME_PATHS = _robot_frame_paths()
FIRST_COMMANDS = np.array(
    [(0.0, tw) if ts > 0 else (v, w) for ts, tw, v, w in MOTIONS], dtype=np.float64
)  # (K, 2): the (v [m/s], w [rad/s]) each motion starts with


def motion_paths(pose: tuple[float, float, float]) -> np.ndarray:
    """(K, T, 2) positions [m], field frame, of every motion from ``pose`` (x, y, yaw)."""
    x0, y0, th = (float(p) for p in pose)
    c, s = math.cos(th), math.sin(th)
    rx, ry = ROBOT_FRAME_PATHS[..., 0], ROBOT_FRAME_PATHS[..., 1]
    return np.stack([x0 + c * rx - s * ry, y0 + s * rx + c * ry], axis=-1)


def predicted_people(
    positions: np.ndarray,
    velocities: np.ndarray,
    times: np.ndarray,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
) -> np.ndarray:
    """(P, T, 2) predicted positions [m] of people at ``positions`` [m] walking ``velocities``
    [m/s] at ``times`` [s]: each in a straight line, plus, where ``along`` gives one, along its
    walkway (so P >= n)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    preds = [pos[:, None, :] + t[None, :, None] * vel[:, None, :]]
    if along is not None:
        alt = [along(pos[i], vel[i], t) for i in range(len(pos))]
        alt = [np.asarray(q, np.float64).reshape(1, len(t), 2) for q in alt if q is not None]
        preds.extend(alt)
    return np.concatenate(preds, axis=0)


def _clearance_series(
    paths: np.ndarray,
    pose: tuple[float, float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    people_range_m: float,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None,
    growth_mps: float,
) -> np.ndarray | None:
    """(K, T) predicted clearance [m] (centre distance less ``MOTION_RADIUS_M``, less
    ``growth_mps * t``) of each of the paths (K, T, 2) [m] at t = 0, MOTION_DT_S, ... to the
    nearest person seen within ``people_range_m`` of ``pose``; None with nobody seen."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    d0 = np.hypot(pos[:, 0] - float(pose[0]), pos[:, 1] - float(pose[1]))
    ok = np.isfinite(d0) & np.isfinite(vel).all(axis=1) & (d0 <= people_range_m)
    if not ok.any():
        return None
    t = MOTION_DT_S * np.arange(paths.shape[1])
    q = predicted_people(pos[ok], vel[ok], t, along)  # (P, T, 2)
    dx = paths[:, None, :, 0] - q[None, :, :, 0]  # (K, P, T)
    dy = paths[:, None, :, 1] - q[None, :, :, 1]
    return (np.hypot(dx, dy) - growth_mps * t).min(axis=1) - MOTION_RADIUS_M


def _first_contact_s(series: np.ndarray) -> np.ndarray:
    """(K,) time [s] of the first step of each row of ``series`` (K, T) below 0; inf if none."""
    hit = series < 0.0
    return np.where(hit.any(axis=1), MOTION_DT_S * hit.argmax(axis=1), math.inf)


def motion_contacts(
    pose: tuple[float, float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    people_range_m: float,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
    clearance_at: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    growth_mps: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Per motion of :data:`MOTIONS` from ``pose`` (x [m], y [m], yaw [rad]), people as in
    :func:`motion_entries`: (K,) the smallest predicted clearance [m] (inf with nobody seen;
    -inf where the motion's first ``MOTION_STATIC_S`` comes closer than
    ``MOTION_STATIC_CLEAR_M`` to a plant, stone or the fence) and (K,) the time [s] of its first
    predicted contact (clearance below 0; inf where none, 0 where a plant blocks it)."""
    paths = motion_paths(pose)  # (K, T, 2)
    clear = np.full(MOTION_ENTRIES, math.inf)
    contact = np.full(MOTION_ENTRIES, math.inf)
    series = _clearance_series(
        paths, pose, positions, velocities, people_range_m, along, growth_mps
    )
    if series is not None:
        clear, contact = series.min(axis=1), _first_contact_s(series)
    if clearance_at is not None:
        n = int(round(MOTION_STATIC_S / MOTION_DT_S)) + 1
        sc = np.asarray(clearance_at(paths[:, :n, 0], paths[:, :n, 1]), np.float64)
        blocked = sc.reshape(MOTION_ENTRIES, n).min(axis=1) < MOTION_STATIC_CLEAR_M
        clear = np.where(blocked, -math.inf, clear)
        contact = np.where(blocked, 0.0, contact)
    return clear, contact


def motion_entries(
    pose: tuple[float, float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    people_range_m: float,
    norm_m: float,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
    clearance_at: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    growth_mps: float = 0.0,
) -> np.ndarray:
    """(K,) entries in [0, 1]: per motion of :data:`MOTIONS` from ``pose`` (x [m], y [m], yaw
    [rad]), the smallest predicted clearance [m] to the people at ``positions`` [m] walking
    ``velocities`` [m/s] (those within ``people_range_m`` of the robot), centre distance less
    ``MOTION_RADIUS_M``, / ``norm_m``, clipped; 1 with nobody seen. ``clearance_at(x, y)`` ->
    static clearance [m] (arrays): a motion that comes closer than ``MOTION_STATIC_CLEAR_M``
    within ``MOTION_STATIC_S`` gets 0. ``growth_mps`` [m/s]: the clearance at time t is taken
    ``growth_mps * t`` smaller, a margin for the estimates' velocity error (0: none, the
    observation's). :func:`motion_contacts` gives the same clearances unclipped, with the
    time of each motion's first predicted contact."""
    clear, _ = motion_contacts(
        pose, positions, velocities, people_range_m, along, clearance_at, growth_mps
    )
    return np.minimum(np.maximum(clear / norm_m, 0.0), 1.0)


def arc_path(
    pose: tuple[float, float, float], v: float, w: float, horizon_s: float = MOTION_HORIZON_S
) -> np.ndarray:
    """(T, 2) positions [m], field frame, of holding the command (v [m/s], w [rad/s]) from
    ``pose`` (x [m], y [m], yaw [rad]) at t = 0, MOTION_DT_S, ... ``horizon_s``."""
    t = MOTION_DT_S * np.arange(int(round(horizon_s / MOTION_DT_S)) + 1)
    x0, y0, th = (float(p) for p in pose)
    yaw = th + w * t
    if abs(w) < 1e-9:
        return np.stack([x0 + v * t * math.cos(th), y0 + v * t * math.sin(th)], axis=1)
    x = x0 + v / w * (np.sin(yaw) - math.sin(th))
    y = y0 - v / w * (np.cos(yaw) - math.cos(th))
    return np.stack([x, y], axis=1)


def signed_entries(clear_m: np.ndarray, norm_m: float) -> np.ndarray:
    """Layout 7's motion entries: :func:`motion_contacts`' clearances / ``norm_m``, clipped to
    [-1, 1] (below 0: the predicted overlap; -1 blocked by a plant; 1 nobody seen)."""
    return np.minimum(np.maximum(np.asarray(clear_m, np.float64) / norm_m, -1.0), 1.0)


def contact_entries(contact_s: np.ndarray) -> np.ndarray:
    """Layout 7's contact entries: :func:`motion_contacts`' first-contact times [s] /
    ``CONTACT_NORM_S``, in [0, 1) where a contact is predicted, 1 where none is."""
    t = np.asarray(contact_s, np.float64)
    return np.where(np.isfinite(t), np.minimum(np.maximum(t, 0.0) / CONTACT_NORM_S, 1.0), 1.0)


def contact_times(entries: np.ndarray) -> np.ndarray:
    """The first-contact times [s] back from :func:`contact_entries` (inf for none), on the
    prediction's MOTION_DT_S steps (a float32 observation rounds them)."""
    e = np.asarray(entries, np.float64)
    t = np.round(e * CONTACT_NORM_S / MOTION_DT_S) * MOTION_DT_S
    return np.where(t >= CONTACT_NORM_S - 0.5 * MOTION_DT_S, math.inf, t)


def motion_observation(
    pose: tuple[float, float, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    people_range_m: float,
    norm_m: float,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None,
    clearance_at: Callable[[np.ndarray, np.ndarray], np.ndarray] | None,
    contacts: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The observation's motion entries and, with ``contacts`` (layout 7), signed, with the
    contact entries; what the simulator and the runtime both fill (arguments as
    :func:`motion_entries`)."""
    if not contacts:
        e = motion_entries(pose, positions, velocities, people_range_m, norm_m, along, clearance_at)
        return e, None
    clear, tc = motion_contacts(pose, positions, velocities, people_range_m, along, clearance_at)
    return signed_entries(clear, norm_m), contact_entries(tc)


def command_contact(
    pose: tuple[float, float, float],
    v: float,
    w: float,
    positions: np.ndarray,
    velocities: np.ndarray,
    people_range_m: float,
    along: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
    growth_mps: float = 0.0,
) -> tuple[float, float]:
    """The smallest predicted clearance [m] (centre distance less ``MOTION_RADIUS_M``) to the
    people seen within ``people_range_m`` while holding (v [m/s], w [rad/s]) from ``pose`` for
    ``MOTION_HORIZON_S``, people predicted (and ``growth_mps`` applied) as in
    :func:`motion_entries`, and the time [s] of the first predicted contact (clearance below
    0); (inf, inf) with nobody seen."""
    path = arc_path(pose, v, w)[None]
    series = _clearance_series(path, pose, positions, velocities, people_range_m, along, growth_mps)
    if series is None:
        return math.inf, math.inf
    return float(series.min()), float(_first_contact_s(series)[0])


def best_motion(
    entries_m: np.ndarray,
    subgoal_rf: tuple[float, float],
    cap_m: float,
    contact_s: np.ndarray | None = None,
) -> tuple[int, float]:
    """The motion to take when the path ahead is not clear: the index of the largest clearance
    ``entries_m`` [m] (capped at ``cap_m``: beyond it they are all clear), ties broken by the
    motion ending nearest the sub-goal ``subgoal_rf`` (x, y) [m], robot frame; and its
    clearance [m]. With ``contact_s`` (:func:`motion_contacts`' first-contact times [s]) the
    motions with the latest predicted contact (none: inf) come first, then the rule above:
    where every motion is predicted to touch someone, clearances clipped at 0 cannot tell them
    apart, but the one that touches latest leaves the most time to find a way out."""
    e = np.minimum(np.asarray(entries_m, np.float64), cap_m)
    end = ROBOT_FRAME_PATHS[:, -1, :2]
    miss = np.hypot(end[:, 0] - subgoal_rf[0], end[:, 1] - subgoal_rf[1])
    score = e * 100.0 - miss  # clearance first: 1 cm of it outweighs 1 m of progress
    if contact_s is not None:
        tc = np.asarray(contact_s, np.float64)
        score = np.where(tc >= tc.max(), score, -math.inf)
    k = int(np.argmax(score))
    return k, float(entries_m[k])


def motion_rule(
    drive_m: float,
    entries_m: np.ndarray,
    subgoal_rf: tuple[float, float],
    clear_m: float,
    cap_m: float,
    command_m: float | None = None,
    contact_s: np.ndarray | None = None,
    command_contact_s: float | None = None,
) -> int | None:
    """The motion teacher's decision: None (keep the policy's command) while driving the path
    on is predicted to keep ``clear_m`` [m] (``drive_m``), else the index of :func:`best_motion`
    if it is clearer than the path, else None. With ``command_m`` (the policy's own command's
    clearance from :func:`command_contact`) that command must keep ``clear_m`` too, and the best motion must
    be clearer than it: a policy that turns on the spot where someone will walk is not kept
    because the path would be clear. With ``contact_s`` and ``command_contact_s`` (the motions'
    and the command's first predicted contact [s], :func:`motion_contacts`,
    :func:`command_contact`; needs ``command_m``) motions rank by the latest contact first, and
    the best one is taken if it touches later than the command, or as late and is clearer.
    Shared by ``distill --motions`` and ``eval --gate-motions``."""
    if drive_m >= clear_m and (command_m is None or command_m >= clear_m):
        return None
    if contact_s is not None:
        if command_m is None or command_contact_s is None:
            raise ValueError("motion_rule: contact_s needs command_m and command_contact_s")
        k, clear = best_motion(entries_m, subgoal_rf, cap_m, contact_s)
        tk = float(contact_s[k])
        later = tk > command_contact_s
        return k if later or (tk == command_contact_s and clear > command_m) else None
    k, clear = best_motion(entries_m, subgoal_rf, cap_m)
    return k if clear > (drive_m if command_m is None else command_m) else None

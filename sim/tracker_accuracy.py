"""How well the onboard people tracker sees the walkers, in software-in-the-loop.

The training environment's people entries come from a noise model (``sim.env.PEOPLE_*``,
``people_estimates="model"``) or from the tracker itself (``"tracker"``). This measures the
tracker as the robot runs it: the full onboard runtime (EKF, scan-to-map localisation, the
tracker on the simulated LDS-01 scans) drives SIL episodes (``bench sil``'s episodes, supervisor
on), and every control tick each true walker within ``range_m`` of the robot is matched to the
nearest confirmed track (``tracks(stamp=now)``, what the policy and the supervisor get) within
``assoc_m``. Errors are track minus truth, field frame: position [m], velocity [m/s]; a walker
with no track that near is a miss; a track near nobody is a false track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

RANGE_M = 3.5  # walkers this close to the robot count [m] (the LDS-01's range)
ASSOC_M = 0.75  # a track this close to a walker is that walker's [m]
RANGE_BINS_M = (0.0, 1.0, 2.0, 3.0, 3.5)  # miss rate per robot-to-walker distance bin [m]
BEAM_BINS = ((0, 0), (1, 2), (3, 5), (6, 10_000))  # miss rate per count of beams on the walker
LAGS = (1, 3, 5, 10)  # velocity-error autocorrelation at these lags [control ticks of 0.1 s]
MAX_TICKS = 1200  # an episode stops after this many ticks (120 s) at the latest


@dataclass
class Samples:
    """Per (tick, walker in range): episode, walker index, tick, distance [m], beams on the
    walker (-1: not counted), and the errors (NaN when missed)."""

    episode: list[int] = field(default_factory=list)
    walker: list[int] = field(default_factory=list)
    tick: list[int] = field(default_factory=list)
    dist: list[float] = field(default_factory=list)
    beams: list[int] = field(default_factory=list)
    pos_err: list[tuple[float, float]] = field(default_factory=list)
    vel_err: list[tuple[float, float]] = field(default_factory=list)
    ticks: int = 0
    false_tracks: int = 0

    def extend(self, other: Samples) -> None:
        for k in ("episode", "walker", "tick", "dist", "beams", "pos_err", "vel_err"):
            getattr(self, k).extend(getattr(other, k))
        self.ticks += other.ticks
        self.false_tracks += other.false_tracks


def sample_tick(
    s: Samples,
    episode: int,
    tick: int,
    robot_xy: tuple[float, float],
    people: np.ndarray,
    people_vel: np.ndarray,
    track_pos: np.ndarray,
    track_vel: np.ndarray,
    range_m: float = RANGE_M,
    assoc_m: float = ASSOC_M,
    beams: np.ndarray | None = None,
) -> None:
    """Add one tick: true walkers ``people`` / ``people_vel`` (n, 2) and confirmed tracks
    ``track_pos`` / ``track_vel`` (m, 2), field frame [m, m/s]; ``beams`` (n,) how many LiDAR
    beams reach each walker (``FarmWorld.beams_on_people``), if counted."""
    s.ticks += 1
    rx, ry = robot_xy
    used: set[int] = set()
    for j in range(len(people)):
        d = math.hypot(people[j, 0] - rx, people[j, 1] - ry)
        if d > range_m:
            continue
        s.episode.append(episode)
        s.walker.append(j)
        s.tick.append(tick)
        s.dist.append(d)
        s.beams.append(int(beams[j]) if beams is not None else -1)
        nan = (math.nan, math.nan)
        if len(track_pos):
            e = np.hypot(track_pos[:, 0] - people[j, 0], track_pos[:, 1] - people[j, 1])
            m = int(np.argmin(e))
            if e[m] < assoc_m:
                used.add(m)
                s.pos_err.append(tuple(float(v) for v in track_pos[m] - people[j]))
                s.vel_err.append(tuple(float(v) for v in track_vel[m] - people_vel[j]))
                continue
        s.pos_err.append(nan)
        s.vel_err.append(nan)
    for m in range(len(track_pos)):
        if m in used or math.hypot(track_pos[m, 0] - rx, track_pos[m, 1] - ry) > range_m:
            continue
        near = len(people) and np.hypot(*(people - track_pos[m]).T).min() <= assoc_m
        if not near:
            s.false_tracks += 1


def _autocorr(err: np.ndarray, key: list[tuple[int, int, int]], ok: np.ndarray, lag: int):
    """Correlation of each axis of ``err`` with itself ``lag`` ticks later, same walker."""
    index = {k: n for n, k in enumerate(key)}
    a, b = [], []
    for n, (ep, wk, t) in enumerate(key):
        m = index.get((ep, wk, t + lag))
        if m is not None and ok[n] and ok[m]:
            a.append(err[n])
            b.append(err[m])
    if len(a) < 3:
        return None
    a, b = np.asarray(a), np.asarray(b)
    out = []
    for i in range(2):  # None for an axis whose error does not vary (no correlation defined)
        flat = a[:, i].std() == 0.0 or b[:, i].std() == 0.0
        out.append(None if flat else round(float(np.corrcoef(a[:, i], b[:, i])[0, 1]), 3))
    return out


def _miss_runs(key: list[tuple[int, int, int]], ok: np.ndarray) -> list[int]:
    """Lengths [ticks] of the runs of consecutive misses of one walker."""
    runs, cur, prev = [], 0, None
    for n, (ep, wk, t) in enumerate(key):
        if prev is not None and (prev[0], prev[1], prev[2] + 1) != (ep, wk, t) and cur:
            runs.append(cur)
            cur = 0
        cur = cur + 1 if not ok[n] else cur
        if ok[n] and cur:
            runs.append(cur)
            cur = 0
        prev = (ep, wk, t)
    if cur:
        runs.append(cur)
    return runs


def summarise(s: Samples) -> dict:
    """The figures: miss rate (overall and per distance bin), error statistics, correlation."""
    n = len(s.dist)
    if n == 0:
        raise ValueError("no walker came within range of the robot in these episodes")
    d = np.asarray(s.dist)
    pe, ve = np.asarray(s.pos_err), np.asarray(s.vel_err)
    ok = np.isfinite(pe[:, 0])
    key = list(zip(s.episode, s.walker, s.tick, strict=True))
    bins = []
    for lo, hi in zip(RANGE_BINS_M[:-1], RANGE_BINS_M[1:], strict=True):
        b = (d >= lo) & (d < hi) if hi < RANGE_BINS_M[-1] else (d >= lo) & (d <= hi)
        rate = float(1.0 - ok[b].mean()) if b.any() else None
        bins.append({"from_m": lo, "to_m": hi, "samples": int(b.sum()), "miss_rate": rate})
    runs = _miss_runs(key, ok)
    nb = np.asarray(s.beams)
    by_beams = []
    for lo, hi in BEAM_BINS:
        b = (nb >= lo) & (nb <= hi)
        rate = float(1.0 - ok[b].mean()) if b.any() else None
        by_beams.append(
            {
                "beams_from": lo,
                "beams_to": hi,
                "share": round(float(b.mean()), 4),
                "miss_rate": None if rate is None else round(rate, 4),
            }
        )

    def stats(e: np.ndarray) -> dict:
        e = e[ok]
        if not len(e):
            return {"rms": None, "std_xy": None, "mean_xy": None, "p90": None}
        norm = np.hypot(e[:, 0], e[:, 1])
        return {
            "rms": round(float(np.sqrt(np.mean(norm**2))), 4),
            "std_xy": [round(float(v), 4) for v in e.std(axis=0)],
            "mean_xy": [round(float(v), 4) for v in e.mean(axis=0)],
            "p90": round(float(np.percentile(norm, 90)), 4),
        }

    return {
        "samples": n,
        "ticks": s.ticks,
        "miss_rate": round(float(1.0 - ok.mean()), 4),
        "miss_rate_by_range": bins,
        # Misses by how many beams reach the walker past the crops: 0 means hidden, no tracker
        # could see them; only counted ticks (beams >= 0) fall in a bin.
        "miss_rate_by_beams": by_beams,
        "mean_miss_run_ticks": round(float(np.mean(runs)), 2) if runs else 0.0,
        "position_error_m": stats(pe),
        "velocity_error_mps": stats(ve),
        "velocity_error_autocorr": {str(k): _autocorr(ve, key, ok, k) for k in LAGS},
        "false_tracks_per_tick": round(s.false_tracks / max(1, s.ticks), 4),
    }


def run_episode(index: int, seed: int, policy, range_m: float, assoc_m: float) -> Samples:
    """One ``bench sil`` episode (run ``seed``, episode ``index``), supervisor on, sampled."""
    from sim.sil import SilSession
    from ugv_stack.commands.bench_sil import episode_setup
    from ugv_stack.commands.onboard import runtime_config
    from ugv_stack.messages import Goal

    fm, task, _, world_seed = episode_setup(seed, index)
    s = SilSession(
        fm,
        policy,
        start=task.start,
        seed=world_seed,
        mode="dynamic",
        config=runtime_config(None),
    )
    out = Samples()
    try:
        s.set_goal(Goal(f"ep{index}", task.goal[0], task.goal[1], crop_id=task.crop_id))
        outcome = None if s.goal is not None else "ended"
        tick = 0
        while outcome is None and tick < MAX_TICKS:
            _, _, outcome = s.step(stop_on_contact=True)
            tick += 1
            truth = s.last_truth
            tracks = s.runtime.tracker.tracks(stamp=s.robot.now)
            sample_tick(
                out,
                index,
                tick,
                (truth["pose"].x, truth["pose"].y),
                np.asarray(truth["people"], np.float64).reshape(-1, 2),
                np.asarray(truth["people_velocities"], np.float64).reshape(-1, 2),
                np.array([t.position for t in tracks], np.float64).reshape(-1, 2),
                np.array([t.velocity for t in tracks], np.float64).reshape(-1, 2),
                range_m,
                assoc_m,
                s.robot.world.beams_on_people(),
            )
    finally:
        s.close()
    return out


def plot(summary: dict, path) -> None:
    """Miss rate per distance bin and the velocity error's autocorrelation, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    bins = summary["miss_rate_by_range"]
    labels = [f"{x['from_m']:g}-{x['to_m']:g}" for x in bins]
    a.bar(labels, [x["miss_rate"] or 0.0 for x in bins], color="tab:purple")
    model = summary.get("model", {}).get("miss_p")
    if model is not None:
        a.axhline(model, color="k", ls="--", label=f"noise model ({model:.0%})")
        a.legend()
    a.set_xlabel("robot to walker [m]")
    a.set_ylabel("share of ticks with no track")
    a.set_title("Missed walkers")
    ac = summary["velocity_error_autocorr"]
    lags = [int(k) for k, v in ac.items() if v is not None]
    for i, (mark, axis) in enumerate((("o-", "x"), ("s-", "y"))):
        vals = [math.nan if ac[str(k)][i] is None else ac[str(k)][i] for k in lags]
        b.plot([0, *lags], [1.0, *vals], mark, label=axis)
    b.set_xlabel("lag [ticks of 0.1 s]")
    b.set_ylabel("autocorrelation")
    vel = summary["velocity_error_mps"]["rms"]
    b.plot([0, *lags], [1.0, *[0.0] * len(lags)], "k--", label="noise model (independent)")
    b.set_title(f"Velocity error autocorrelation (rms {vel} m/s)")
    b.legend()
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

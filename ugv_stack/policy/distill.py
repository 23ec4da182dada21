"""Distil a policy and the conflict gate into one network, by DAgger (Ross et al., 2011).

The teacher is an exported policy with a stop rule on top, both functions of the observation:
stand still (v = 0, w = 0) when the robot is outside people's walkways, driving its path on is
predicted to come within ``gate_m`` of someone and standing is no worse; otherwise the policy's
command. The student sees what the rule needs: the teacher's observation plus the walkway
entries and the conflict entries with people also predicted along the walkways (layout version
5). Round 0 lets the teacher drive; each later round lets the student drive and the teacher label
what it sees; the student is refitted on everything collected so far. Its first layer starts as
the teacher's, with zero weights on the new entries, so round 1 begins as the teacher's policy.

Why: a stop rule in front of the shipped policy sprays more than any policy trained here
(``eval --gate-m``, BENCHMARKS.md), but a rule is not the policy the robot runs. Learning it by
reinforcement did not work in any run (the contacts are rare and come late); copying a teacher
whose decisions depend only on the observation does, where copying the whole onboard stack did
not (its stops depend on timers and state the observation does not carry).

With ``motions`` (layout version 6) the teacher does more than stop: where driving the path on
is predicted to come within ``gate_m`` of someone, it takes the first command of the clearest of
a fixed set of motions (:func:`ugv_stack.policy.motions.motion_rule`; standing is one of them,
turning away and curving off others), if that is clearer than the path, inside walkways too; the
student also sees the motion entries the rule reads.

Every setting is in :class:`DistillConfig`. Torch is imported here: training only.
"""

from __future__ import annotations

import csv
import math
import multiprocessing as mp
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ugv_stack.errors import UserError
from ugv_stack.policy.card import check_layout, runtime_layout
from ugv_stack.policy.motions import FIRST_COMMANDS, MOTION_ENTRIES, contact_times, motion_rule
from ugv_stack.policy.nets import Actor
from ugv_stack.policy.observation import ObservationLayout, conflict_says_stop, twist_to_action
from ugv_stack.policy.splits import TRAIN_FIELD_SEEDS

MODELS = Path(__file__).resolve().parent / "models"
TEACHER_MODEL = MODELS / "td3_farm.onnx"  # the shipped TD3 static stage (the runtime's default)
STUDENT_MODEL = MODELS / "dagger_farm.onnx"  # its shipped layout-5 student (stop rule)
# The shipped layout-7 student (latest-contact motion rule): the best raw policy on the benchmark.
CONTACT_STUDENT_MODEL = MODELS / "dagger_lc_farm.onnx"
STOP = np.array([-1.0, 0.0], np.float32)  # the normalised action for v = 0, w = 0
EPISODE_SEED_SPAN = 1_000_000  # training episode seeds stay below this (evaluation's do not)
ROUND_SEED_STRIDE = 50_021  # episode seeds of consecutive rounds start this far apart


@dataclass
class DistillConfig:
    """All of a distillation run's settings."""

    teacher: str  # exported ONNX policy (with its card)
    gate_m: float = 0.3  # the rule's stop threshold on the predicted driving clearance [m]
    motions: bool = False  # the motion teacher and layout 6 (False: the stop rule, layout 5)
    cap_m: float = 0.5  # motion teacher: clearances beyond this [m] count as equally clear
    episodes: int = 300  # episodes per round
    rounds: int = 4  # DAgger rounds after the teacher's own (round 0)
    epochs: int = 20  # passes over all data collected so far, after each round
    lr: float = 3e-4  # Adam learning rate
    batch_size: int = 512
    stop_weight: float = 5.0  # loss weight of the samples where the teacher overrides (3-7 %)
    hidden: tuple[int, ...] = (128, 128)
    seed: int = 0
    workers: int = 2
    field: str | None = None  # one field map; None: generated training fields
    people_estimates: str = "model"  # the observation's people: "model" or "tracker" (FarmNavEnv)
    check_command: bool = False  # motion teacher: also act where the policy's own command is not
    # clear (motions.motion_rule's command_m)
    latest_contact: bool = False  # with check_command: rank motions by their first predicted
    # contact, then their signed clearance (layout 7; eval --gate-latest-contact)

    def validate(self) -> None:
        for name in ("episodes", "epochs", "batch_size", "workers"):
            if int(getattr(self, name)) < 1:
                raise UserError(
                    f"--{name.replace('_', '-')}: must be >= 1, got {getattr(self, name)}"
                )
        if self.episodes > ROUND_SEED_STRIDE:
            raise UserError(
                f"--episodes: at most {ROUND_SEED_STRIDE} per round, got {self.episodes}"
            )
        if self.rounds < 0:
            raise UserError(f"--rounds: must be >= 0, got {self.rounds}")
        for name in ("gate_m", "cap_m", "stop_weight"):
            v = getattr(self, name)
            if not (v > 0 and np.isfinite(v)):
                raise UserError(f"--{name.replace('_', '-')}: must be a finite number > 0, got {v}")
        if not Path(self.teacher).is_file():
            raise UserError(f"--teacher: {self.teacher}: model file not found")
        if self.check_command and not self.motions:
            raise UserError("--check-command: only with --motions (the motion teacher's)")
        if self.latest_contact and not self.check_command:
            raise UserError(
                "--latest-contact: only with --check-command (it compares the command's)"
            )
        if self.people_estimates not in ("model", "tracker"):
            raise UserError(
                f"--people-estimates: 'model' or 'tracker', got {self.people_estimates!r}"
            )
        if self.field and not Path(self.field).is_file():
            raise UserError(f"--field: {self.field}: file not found")
        if self.field:  # a file that is not a field map fails here, before any run directory
            from ugv_stack.field import load_field

            load_field(self.field)


def student_layout(
    teacher: ObservationLayout, motions: bool = False, contacts: bool = False
) -> ObservationLayout:
    """The teacher's layout plus walkway entries and walkway-aware conflict entries (version 5)
    and, with ``motions``, the motion entries (version 6), with ``contacts`` signed and with
    their contact times (version 7); the teacher's observation is its first ``teacher.size``
    entries."""
    if teacher.conflict:
        raise UserError("--teacher: its observation has conflict entries already; distil adds them")
    lay = teacher.with_walkway(True).with_conflict(True, walkways=True).with_motions(motions)
    return lay.with_motion_contacts(True) if contacts else lay


def teacher_action(
    obs: np.ndarray,
    policy_action: np.ndarray,
    lay: ObservationLayout,
    gate_m: float,
    cap_m: float = 0.5,
    command_m: float | None = None,
    command_contact_s: float | None = None,
) -> tuple[np.ndarray, bool]:
    """The teacher's normalised action for the student's observation ``obs`` given the
    policy's own (normalised) action on its part of it: (action, overridden). Layout 5: the
    outside-walkway stop rule; layout 6: the clearest motion where the path is not clear (or,
    given ``command_m`` [m], the policy's command's predicted clearance, where that is not);
    layout 7 with ``command_contact_s`` [s] (the command's first predicted contact): the same,
    motions ranked by their first contact first (``motions.motion_rule``'s contact_s)."""
    drive, stand = obs[lay.conflict_offset : lay.conflict_offset + 2] * lay.conflict_norm_m
    if lay.motions:
        e = obs[lay.motion_offset : lay.motion_offset + MOTION_ENTRIES] * lay.conflict_norm_m
        n = lay.n_sectors
        dist, ang = float(obs[n]) * lay.goal_dist_norm_m, float(obs[n + 1]) * math.pi
        sub = (dist * math.cos(ang), dist * math.sin(ang))
        tc = None
        if lay.motion_contacts and command_contact_s is not None:
            o = lay.contact_offset
            tc = contact_times(obs[o : o + MOTION_ENTRIES])
        ct = command_contact_s if tc is not None else None
        k = motion_rule(float(drive), e, sub, gate_m, cap_m, command_m, tc, ct)
        if k is None:
            return policy_action.astype(np.float32), False
        return twist_to_action(*FIRST_COMMANDS[k], lay), True
    inside = obs[lay.walkway_offset] >= 0.5
    if not inside and conflict_says_stop(drive, stand, gate_m):
        return STOP.copy(), True
    return policy_action.astype(np.float32), False


def init_from_teacher(actor: Actor, teacher_onnx: str, n_teacher: int) -> bool:
    """Copy the teacher's ONNX weights into ``actor`` so that it computes the teacher's action
    whatever the new inputs say; False (and ``actor`` untouched) where the layers do not match.

    The student may be wider than the teacher (net2net): each weight matrix keeps the teacher's
    block; the teacher's units get zero weights from the new inputs and new units, and the new
    units keep their random weights in and get zero weights out of the last layer, so they
    start silent and learn from there."""
    import onnx
    from onnx import numpy_helper

    init = {i.name: numpy_helper.to_array(i) for i in onnx.load(teacher_onnx).graph.initializer}
    sd = actor.state_dict()
    new = {}
    for k, v in sd.items():
        w = init.get(f"actor.{k}")
        if (
            w is None
            or w.ndim != v.ndim
            or any(a > b for a, b in zip(w.shape, v.shape, strict=True))
        ):
            return False
        w = torch.as_tensor(np.array(w), dtype=v.dtype)
        if k == "net.0.weight" and w.shape[1] != n_teacher:
            return False
        out = v.clone()
        if w.ndim == 2:
            # The teacher's units (all of the output layer's) ignore what is new.
            out[: w.shape[0], w.shape[1] :] = 0.0
            out[: w.shape[0], : w.shape[1]] = w
        else:
            out[: w.shape[0]] = w
        new[k] = out
    actor.load_state_dict(new)
    return True


def _env(cfg: DistillConfig, lay: ObservationLayout):
    from sim.env import FarmNavEnv

    kw = {"mode": "dynamic", "layout": lay, "reward": "progress"}
    kw["people_estimates"] = cfg.people_estimates
    if cfg.field:
        kw["field"] = cfg.field
    else:
        kw["field_seeds"] = TRAIN_FIELD_SEEDS
    return FarmNavEnv(**kw)


def _episodes(args) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """One worker's episodes: observations, the teacher's labels, whether each label overrides
    the policy (the rule's stop or motion), and the outcomes."""
    cfg, lay, seeds, student_state = args
    from ugv_stack.policy.onnx_runner import OnnxPolicy

    torch.set_num_threads(1)
    teacher = OnnxPolicy(cfg.teacher, expected_layout=None)
    tl = teacher.layout
    student = None
    if student_state is not None:
        student = Actor(lay.size, 2, tuple(cfg.hidden))
        student.load_state_dict(student_state)
        student.eval()
    env = _env(cfg, lay)
    xs, ys, stops, outcomes = [], [], [], []
    for s in seeds:
        obs, info = env.reset(seed=int(s))
        while True:
            v, w = teacher(obs[: tl.size])
            pa = np.array([2.0 * v / tl.v_max - 1.0, w / tl.w_max], np.float32)
            cm = ct = None
            if cfg.check_command:
                cm, ct = env.command_contact(v, w)
            if not cfg.latest_contact:
                ct = None
            label, stopped = teacher_action(obs, pa, lay, cfg.gate_m, cfg.cap_m, cm, ct)
            if student is None:
                act = label
            else:
                with torch.no_grad():
                    act = student(torch.from_numpy(obs[None])).numpy()[0]
            xs.append(obs)
            ys.append(label)
            stops.append(stopped)
            obs, _, term, trunc, info = env.step(np.clip(act, -1.0, 1.0))
            if term or trunc:
                break
        outcomes.append(str(info["outcome"]))
    env.close()
    return np.asarray(xs, np.float32), np.asarray(ys, np.float32), np.asarray(stops, bool), outcomes


def collect(cfg, lay, seeds, student_state, bar=None):
    """Run ``seeds`` in ``cfg.workers`` processes; returns (obs, labels, stops, outcomes)."""
    chunks = [list(c) for c in np.array_split(seeds, max(1, cfg.workers) * 6) if len(c)]
    parts = []
    if cfg.workers <= 1:
        for c in chunks:
            parts.append(_episodes((cfg, lay, c, student_state)))
            if bar is not None:
                bar.update(len(c))
    else:
        with mp.get_context("spawn").Pool(cfg.workers) as pool:
            for part in pool.imap(_episodes, [(cfg, lay, c, student_state) for c in chunks]):
                parts.append(part)
                if bar is not None:
                    bar.update(len(part[3]))
    xs, ys, stops = (np.concatenate([p[k] for p in parts]) for k in range(3))
    return xs, ys, stops, [o for p in parts for o in p[3]]


def fit(
    actor: Actor,
    xs: np.ndarray,
    ys: np.ndarray,
    stops: np.ndarray,
    cfg: DistillConfig,
    seed: int,
) -> float:
    """``cfg.epochs`` passes of MSE on the normalised action, the rule's overrides (``stops``)
    weighing ``cfg.stop_weight``; the last pass's mean loss."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    x, y = torch.from_numpy(xs), torch.from_numpy(ys)
    weight = torch.where(torch.from_numpy(stops), float(cfg.stop_weight), 1.0)
    loss_sum = 0.0
    actor.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(len(x), generator=gen)
        loss_sum = 0.0
        for i in range(0, len(x), cfg.batch_size):
            j = perm[i : i + cfg.batch_size]
            loss = ((actor(x[j]) - y[j]).pow(2).sum(1) * weight[j]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(j)
    actor.eval()
    return loss_sum / len(x)


def episode_seeds(seed: int, rnd: int, n: int) -> list[int]:
    """Round ``rnd``'s episode seeds: disjoint across rounds, below the evaluation seeds."""
    base = seed * 100_003 + rnd * ROUND_SEED_STRIDE
    return [(base + i) % EPISODE_SEED_SPAN for i in range(n)]


def _save(
    out: Path,
    rows: list[dict],
    actor: Actor,
    cfg: DistillConfig,
    lay: ObservationLayout,
    tcard: dict,
    warm: bool,
    command: str,
    samples: int,
    wall: float,
) -> None:
    """Write ``rounds.csv`` and the exportable ``student.pt`` as they stand (after each
    round, so that an interrupted run leaves its last round's student)."""
    from ugv_stack.policy.train import git_commit

    with (out / "rounds.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    hyper = {**asdict(cfg), "hidden": list(cfg.hidden), "layer_norm": False}
    teacher_training = tcard.get("training", {})
    ck = {
        "algo": "dagger",
        "mode": "dynamic",
        "agent": {"actor": actor.state_dict()},
        "config": hyper,
        "spec": {"command": command, "seed": cfg.seed, "preset": None, "init": cfg.teacher},
        "episode": sum(r["episodes"] for r in rows),
        "env_steps": int(samples),
        "wall_s": wall,
        "lineage_wall_s": float(teacher_training.get("lineage_wall_s") or 0.0) + wall,
        "n_obs": lay.size,
        "layout": lay.to_dict(),
        "git_commit": git_commit(),
        "success_rate_100": None,
        "teacher": {"model": cfg.teacher, "training": teacher_training, "warm_start": warm},
    }
    tmp = out / "student.pt.tmp"
    torch.save(ck, tmp)
    tmp.replace(out / "student.pt")


def distill(cfg: DistillConfig, out: Path, command: str = "", progress: bool = True) -> dict:
    """Run the rounds, write ``out/student.pt`` (exportable) and ``out/rounds.csv``; returns
    the summary."""
    from ugv_stack.policy.card import read_card
    from ugv_stack.policy.onnx_runner import OnnxPolicy

    cfg.validate()
    teacher = OnnxPolicy(cfg.teacher, expected_layout=None)
    lay = student_layout(teacher.layout, cfg.motions, cfg.latest_contact)
    check_layout({"observation": lay.to_dict()}, runtime_layout(lay, "student layout"))
    tcard = read_card(cfg.teacher)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    actor = Actor(lay.size, 2, tuple(cfg.hidden))
    warm = init_from_teacher(actor, cfg.teacher, teacher.layout.size)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes * (cfg.rounds + 1), unit="ep", file=sys.stderr)
    t0 = time.monotonic()
    xs = np.zeros((0, lay.size), np.float32)
    ys = np.zeros((0, 2), np.float32)
    stops = np.zeros(0, bool)
    rows = []
    for rnd in range(cfg.rounds + 1):
        state = None if rnd == 0 else {k: v.clone() for k, v in actor.state_dict().items()}
        seeds = episode_seeds(cfg.seed, rnd, cfg.episodes)
        x, y, st, outcomes = collect(cfg, lay, seeds, state, bar)
        xs, ys, stops = (
            np.concatenate([xs, x]),
            np.concatenate([ys, y]),
            np.concatenate([stops, st]),
        )
        loss = fit(actor, xs, ys, stops, cfg, cfg.seed * 1000 + rnd)
        n = len(outcomes)
        row = {
            "round": rnd,
            "driver": "teacher" if rnd == 0 else "student",
            "episodes": n,
            "success_rate": sum(o == "success" for o in outcomes) / n,
            "person_contact_rate": sum(o == "person_contact" for o in outcomes) / n,
            "crop_contact_rate": sum(o == "crop_contact" for o in outcomes) / n,
            "collision_rate": sum(o == "collision" for o in outcomes) / n,
            "samples": len(xs),
            "stop_share": float(stops.mean()),
            "loss": loss,
            "wall_s": time.monotonic() - t0,
        }
        rows.append(row)
        _save(out, rows, actor, cfg, lay, tcard, warm, command, len(xs), row["wall_s"])
        if bar is not None:
            bar.set_postfix(round=rnd, success=f"{row['success_rate']:.1%}", loss=f"{loss:.4f}")
    if bar is not None:
        bar.close()
    wall = time.monotonic() - t0
    _save(out, rows, actor, cfg, lay, tcard, warm, command, len(xs), wall)
    _plot(rows, out / "rounds.png")
    return {
        "out": str(out),
        "checkpoint": str(out / "student.pt"),
        "layout_version": lay.version,
        "warm_start": warm,
        "wall_s": round(wall, 1),
        "rounds": rows,
    }


def _plot(rows: list[dict], path: Path) -> None:
    """Success and person contacts per round (round 0: the teacher drove)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = [row["round"] for row in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(r, [100 * row["success_rate"] for row in rows], "o-", label="success")
    ax.plot(r, [100 * row["person_contact_rate"] for row in rows], "s-", label="person contact")
    ax.set_xlabel("round (0: the teacher drives, then the student)")
    ax.set_ylabel("% of the round's episodes")
    ax.set_xticks(r)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""The training loop shared by TD3 and DDPG (torch; imported only by ``ugv-stack train``).

Environments step in a worker process while the learner updates (see :mod:`vecenv`); every
finished episode becomes a row of ``metrics.csv``; checkpoints ``{algo}_{mode}_{episode}.pt``
land in ``OUT/checkpoints`` every ``checkpoint_every`` episodes and on Ctrl-C, with ``last.pt``
always the newest. ``--resume`` continues a run (counters, optimiser and RNG state; the replay
buffer too when it was saved); ``--init`` starts a new run from another run's weights (the paper's
static -> dynamic transfer).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ugv_stack.errors import UserError
from ugv_stack.policy.buffer import NStepAdder, ReplayBuffer
from ugv_stack.policy.card import CONFLICT_LIMITS
from ugv_stack.policy.ddpg import DDPG, DDPGConfig
from ugv_stack.policy.nets import checkpoint_layer_norm, widen_observation
from ugv_stack.policy.noise import GaussianNoise, OrnsteinUhlenbeckNoise
from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout
from ugv_stack.policy.splits import TRAIN_FIELD_SEEDS
from ugv_stack.policy.td3 import TD3, TD3Config
from ugv_stack.policy.vecenv import VecEnv

ALGOS = {"td3": (TD3, TD3Config), "ddpg": (DDPG, DDPGConfig)}


@dataclass
class TrainSpec:
    """What a training run was asked to do (recorded in every checkpoint and the model card)."""

    algo: str = "td3"
    mode: str = "static"
    preset: str = "fast"
    seed: int = 0
    out: str = "runs/train"
    episodes: int | None = None
    steps: int | None = None
    minutes: float | None = None
    field: str | None = None  # a field YAML; None = generated fields from the training pool
    init: str | None = None
    resume: str | None = None
    checkpoint_every: int = 100
    reward: str | None = None  # None: the preset's reward ("progress" for fast, "paper" for paper)
    max_path_m: float | None = None
    people: int = 0  # people slots in the observation (0 = the paper's layout)
    walkway: bool = False  # walkway entries in the observation (layout version 3)
    conflict: bool = False  # conflict entries in the observation (layout version 4)
    conflict_range_m: float | None = None  # people seen this far for them (None: the layout's)
    conflict_horizon_s: float | None = None  # their prediction horizon (None: the layout's)
    conflict_walkways: bool = False  # people also predicted along the walkways (version 5)
    encounters: float = 0.0  # share of episodes in which a person walks into the parked robot
    encounter_route: bool = False  # ... into the robot driving its route, instead
    save_buffer: bool = False
    n_workers: int = 1
    overrides: dict = dc_field(default_factory=dict)  # hyperparameter overrides, name -> value
    env_kwargs: dict = dc_field(default_factory=dict)
    command: str = ""


def make_farm_env(**kwargs: Any):
    """Environment factory for worker processes (imports the simulator there)."""
    import sim  # noqa: F401  (registers the environment)
    from sim.env import FarmNavEnv

    return FarmNavEnv(**kwargs)


PRESET_REWARD = {"fast": "progress", "paper": "paper"}
WARMUPS = ("random", "heuristic")


def spec_layout(spec: TrainSpec) -> ObservationLayout:
    """The observation layout a run trains on: the default, with ``spec.people`` slots, the
    walkway entries if ``spec.walkway`` and the conflict entries if ``spec.conflict``."""
    lay = DEFAULT_LAYOUT.with_people(spec.people).with_walkway(spec.walkway)
    if not spec.conflict:
        return lay
    lay = lay.with_conflict(True, walkways=spec.conflict_walkways)
    if spec.conflict_range_m is not None:
        lay = replace(lay, people_range_m=float(spec.conflict_range_m))
    if spec.conflict_horizon_s is not None:
        lay = replace(lay, conflict_horizon_s=float(spec.conflict_horizon_s))
    return lay


def farm_env_kwargs(spec: TrainSpec) -> dict:
    reward = spec.reward or PRESET_REWARD.get(spec.preset, "paper")
    kw: dict[str, Any] = {"mode": spec.mode, "reward": reward}
    if spec.field:
        kw["field"] = spec.field
    else:
        kw["field_seeds"] = TRAIN_FIELD_SEEDS
    if spec.max_path_m:
        kw["max_path_m"] = spec.max_path_m
    if spec.people or spec.walkway or spec.conflict:
        kw["layout"] = spec_layout(spec)
    if spec.encounters:
        kw["encounter_prob"] = spec.encounters
        if spec.encounter_route:
            kw["encounter_route"] = True
    kw.update(spec.env_kwargs)
    return kw


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def algo_config(spec: TrainSpec):
    """The algorithm's hyperparameters for ``spec``: its preset with ``--set`` overrides
    applied and checked (one-line UserErrors naming the flag)."""
    if spec.algo not in ALGOS:
        raise UserError(f"--algo: unknown algorithm {spec.algo!r}; expected td3 or ddpg")
    _, cfg_cls = ALGOS[spec.algo]
    try:
        cfg = cfg_cls.preset(spec.preset)
    except ValueError as e:
        raise UserError(f"--preset: {e}") from None
    for k, v in spec.overrides.items():
        if not hasattr(cfg, k):
            raise UserError(f"--set: {spec.algo} has no hyperparameter {k!r}")
        setattr(cfg, k, _override(k, getattr(cfg, k), v))
    if cfg.batch_size > cfg.buffer_size:
        raise UserError(
            f"--set: batch_size {cfg.batch_size} is larger than buffer_size {cfg.buffer_size}"
        )
    return cfg


# Hyperparameters that must be > 0; every other number must be >= 0 (0 = off, e.g. expl_noise
# or grad_clip; learning_starts 0 = learn from the first full batch).
_POSITIVE = {
    "actor_lr", "critic_lr", "tau", "gamma", "buffer_size", "batch_size", "hidden",
    "policy_delay", "n_envs", "reward_scale", "updates_per_step", "n_step",
}  # fmt: skip
_AT_MOST_ONE = {"tau", "gamma"}  # in (0, 1]


def _integral(x: Any) -> bool:
    """An integer, or a float with an integral value (1e5); not a bool."""
    if isinstance(x, bool):
        return False
    return isinstance(x, int) or (isinstance(x, float) and x.is_integer())


def _override(k: str, cur: Any, v: Any) -> Any:
    """The ``--set`` value ``v`` (parsed JSON) for hyperparameter ``k`` (current value ``cur``,
    whose type it must have), checked: a mistake is one line naming ``k``."""

    def expected(want: str) -> UserError:
        return UserError(f"--set {k}: expected {want}, got {v!r}")

    if isinstance(cur, tuple):
        if not isinstance(v, list | tuple) or not v or not all(_integral(x) for x in v):
            raise expected("a non-empty list of integers, e.g. [128,128]")
        val: Any = tuple(int(x) for x in v)
    elif isinstance(cur, bool):
        if not isinstance(v, bool):
            raise expected("true or false")
        return v
    elif isinstance(cur, int):
        if not _integral(v):
            raise expected("an integer")
        val = int(v)
    elif isinstance(cur, float):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise expected("a number")
        val = float(v)
        if not math.isfinite(val):
            raise UserError(f"--set {k}: must be finite, got {v!r}")
    elif isinstance(cur, str):
        return str(v)  # a name; its allowed values are checked where it is used
    elif isinstance(cur, dict):
        if not isinstance(v, dict):
            raise expected("a JSON object")
        return v
    else:
        return v
    nums = val if isinstance(val, tuple) else (val,)
    if k in _POSITIVE and not all(x > 0 for x in nums):
        raise UserError(f"--set {k}: must be > 0, got {v!r}")
    if any(x < 0 for x in nums):
        raise UserError(f"--set {k}: must be >= 0, got {v!r}")
    if k in _AT_MOST_ONE and not val <= 1:
        raise UserError(f"--set {k}: must be in (0, 1], got {v!r}")
    return val


def load_checkpoint(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: checkpoint not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise UserError(f"{p}: not a ugv-stack checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or "agent" not in ck or "algo" not in ck:
        raise UserError(f"{p}: not a ugv-stack checkpoint (missing agent state)")
    return ck


class Trainer:
    """Runs one training job; ``run()`` returns the path of the last checkpoint."""

    def __init__(
        self,
        spec: TrainSpec,
        env_fns: Sequence[Callable[[], Any]] | None = None,
        progress: bool = True,
    ) -> None:
        self.spec = spec
        self.out = Path(spec.out)
        self.ck_dir = self.out / "checkpoints"
        self.ck_dir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        resume = load_checkpoint(spec.resume) if spec.resume else None
        init = load_checkpoint(spec.init) if spec.init and resume is None else None
        if resume is not None:
            old = TrainSpec(**resume["spec"])
            spec.algo, spec.mode, spec.preset, spec.seed = old.algo, old.mode, old.preset, old.seed
            spec.overrides = old.overrides or spec.overrides
            spec.people = old.people
            spec.walkway = old.walkway
            spec.conflict = old.conflict
            spec.conflict_range_m = old.conflict_range_m
            spec.conflict_horizon_s = old.conflict_horizon_s
            spec.conflict_walkways = old.conflict_walkways
            spec.encounters = old.encounters
            spec.encounter_route = old.encounter_route
            spec.env_kwargs = dict(old.env_kwargs or {})  # e.g. --shield: as it was
        self.cfg = algo_config(spec)
        self.layout = spec_layout(spec)
        if resume is not None:
            for k, v in resume["config"].items():
                if hasattr(self.cfg, k):
                    setattr(self.cfg, k, tuple(v) if k == "hidden" else v)
            self.cfg.layer_norm = checkpoint_layer_norm(resume)
        elif init is not None and "layer_norm" not in spec.overrides:
            # the networks --init continues: with LayerNorm or without, as that run had them
            self.cfg.layer_norm = checkpoint_layer_norm(init)
        n_envs = self.cfg.n_envs
        if self.cfg.warmup not in WARMUPS:
            raise UserError(
                f"--set warmup: expected one of {list(WARMUPS)}, got {self.cfg.warmup!r}"
            )
        # the heuristic reads the farm observation, so custom environments warm up randomly
        self.warmup_policy = None
        if self.cfg.warmup == "heuristic" and env_fns is None:
            from ugv_stack.policy.heuristic import HeadingPolicy

            self.warmup_policy = HeadingPolicy(self.layout)
        if env_fns is None:
            import functools

            kw = farm_env_kwargs(spec)
            from sim.rewards import get_reward

            try:
                get_reward(kw["reward"])  # here, not as a traceback in a worker process
            except ValueError as e:
                raise UserError(f"--reward: {e}") from None
            from sim.env import check_env

            check_env(kw, spec.seed)  # a bad field is one line here, not a worker's traceback
            env_fns = [functools.partial(make_farm_env, **kw) for _ in range(n_envs)]
        self.env_fns = list(env_fns)
        n_envs = len(self.env_fns)
        self.rng = np.random.default_rng(spec.seed)
        self.episode = 0
        self.env_steps = 0
        self.wall_prev = 0.0
        if resume is not None:
            self.episode, self.env_steps = resume["episode"], resume["env_steps"]
            self.wall_prev = resume["wall_s"]
            self.rng.bit_generator.state = resume["np_rng"]
        seeds = [spec.seed * 1000 + i + 7919 * self.episode for i in range(n_envs)]
        torch.set_num_threads(1)
        self.envs = VecEnv(self.env_fns, seeds, n_workers=spec.n_workers)
        n_obs = self.envs.obs.shape[1]
        self.n_act = 2
        agent_cls, _ = ALGOS[spec.algo]
        self.agent = agent_cls(n_obs, self.n_act, self.cfg, seed=spec.seed)
        self.init_weights = False
        self.lineage_base = 0.0  # wall time [s] of the runs this one started from (--init)
        if resume is not None:
            self.agent.load_state_dict(resume["agent"])
            self.lineage_base = float(resume.get("lineage_base_s", 0.0))
        elif init is not None:
            ck = init
            if ck["algo"] != spec.algo:
                raise UserError(f"--init: checkpoint is {ck['algo']}, not {spec.algo}")
            n_old = int(ck.get("n_obs", n_obs))
            state = ck["agent"]
            # A smaller layout that this one extends at its end (people slots, walkway entries):
            # the new inputs start at zero weight.
            lay = self.layout
            prefixes = {lay.people_offset, lay.walkway_offset, lay.conflict_offset}
            if n_old < n_obs and n_old in prefixes:
                state = widen_observation(state, n_old, n_obs)
            try:
                self.agent.load_state_dict(state, weights_only=True)
            except RuntimeError:
                raise UserError(
                    "--init: checkpoint network shapes do not match this preset"
                ) from None
            self.init_weights = True
            self.lineage_base = float(ck.get("lineage_wall_s", ck.get("wall_s", 0.0)))
        n_step = self.cfg.n_step
        try:
            self.buffer = ReplayBuffer(self.cfg.buffer_size, n_obs, self.n_act, n_step > 1)
        except (MemoryError, ValueError):  # numpy: MemoryError, or ValueError when too big
            self.envs.close()
            raise UserError(
                f"--set buffer_size: {self.cfg.buffer_size} transitions do not fit in memory"
            ) from None
        self.nstep = NStepAdder(self.buffer, n_envs, n_step, self.cfg.gamma) if n_step > 1 else None
        if resume is not None and (Path(spec.resume).parent / "buffer.npz").is_file():
            try:
                self.buffer.load(Path(spec.resume).parent / "buffer.npz")
            except ValueError as e:
                self.envs.close()
                raise UserError(f"--resume: {e}") from None
        shape = (n_envs, self.n_act)
        if spec.algo == "ddpg":
            self.noise = OrnsteinUhlenbeckNoise(
                self.cfg.ou_sigma, shape, self.rng, self.cfg.ou_theta
            )
        else:
            self.noise = GaussianNoise(self.cfg.expl_noise, shape, self.rng)
        self.metrics_path = self.out / "metrics.csv"
        self.rows: list[dict] = []
        if resume is not None and self.metrics_path.is_file():
            with self.metrics_path.open() as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["episode"]) <= self.episode]
        self.recent = deque(
            ((r["outcome"], float(r["reward"])) for r in self.rows[-100:]), maxlen=100
        )
        self._fields: list[str] | None = None
        (self.out / "config.json").write_text(
            json.dumps(
                {"spec": asdict(spec), "hyperparameters": self.cfg.to_dict()}, indent=2, default=str
            )
        )

    # -- bookkeeping ------------------------------------------------------------------------
    def _write_row(self, row: dict) -> None:
        new = self._fields is None
        if new:
            base = ["episode", "env_steps", "wall_s", "env", "outcome", "reward", "steps"]
            base += ["path_length_m", "travelled_m", "encounter"]
            self._fields = base + [f"r_{k}" for k in sorted(row["terms"])]
        flat = {k: row.get(k, "") for k in self._fields if not k.startswith("r_")}
        flat.update(
            {f"r_{k}": round(v, 4) for k, v in row["terms"].items() if f"r_{k}" in self._fields}
        )
        mode = "a" if self.metrics_path.exists() and (self.rows or not new) else "w"
        if new and mode == "a":
            with self.metrics_path.open() as f:
                self._fields = next(csv.reader(f), self._fields)
        with self.metrics_path.open(mode, newline="") as f:
            w = csv.DictWriter(f, fieldnames=self._fields, extrasaction="ignore")
            if mode == "w":
                w.writeheader()
            w.writerow(flat)
        self.rows.append({k: str(v) for k, v in flat.items()})

    def checkpoint(self, wall_s: float, tag: str | None = None) -> Path:
        name = tag or f"{self.spec.algo}_{self.spec.mode}_{self.episode}"
        ck = {
            "algo": self.spec.algo,
            "mode": self.spec.mode,
            "agent": self.agent.state_dict(),
            "config": self.cfg.to_dict(),
            "spec": asdict(self.spec),
            "episode": self.episode,
            "env_steps": self.env_steps,
            "wall_s": wall_s,
            "lineage_base_s": self.lineage_base,
            "lineage_wall_s": self.lineage_base + wall_s,
            "init": self.spec.init,
            "np_rng": self.rng.bit_generator.state,
            "n_obs": self.agent.n_obs,
            "layout": self.layout.to_dict(),
            "git_commit": git_commit(),
            "success_rate_100": self.success_rate(),
        }
        path = self.ck_dir / f"{name}.pt"
        tmp = path.with_suffix(".tmp")
        torch.save(ck, tmp)
        os.replace(tmp, path)
        last = self.ck_dir / "last.pt"
        torch.save(ck, last.with_suffix(".tmp"))
        os.replace(last.with_suffix(".tmp"), last)
        if self.spec.save_buffer:
            self.buffer.save(self.ck_dir / "buffer.npz")
        return path

    def success_rate(self) -> float:
        if not self.recent:
            return 0.0
        return sum(o == "success" for o, _ in self.recent) / len(self.recent)

    def _done(self, wall_s: float, steps_this_run: int) -> bool:
        s = self.spec
        if s.episodes is not None and self.episode >= s.episodes:
            return True
        if s.steps is not None and self.env_steps >= s.steps:
            return True
        return s.minutes is not None and wall_s - self.wall_prev >= s.minutes * 60

    def _warmup_actions(self, obs: np.ndarray) -> np.ndarray:
        """Actions before learning starts: uniform in [-1, 1]^2, or the heading heuristic's
        (it drives to the sub-goal) plus Gaussian noise, so the first transitions in the
        buffer include reaching the goal and the critic learns its value at once."""
        if self.warmup_policy is None:
            return self.rng.uniform(-1, 1, size=(len(obs), self.n_act)).astype(np.float32)
        from ugv_stack.policy.observation import twist_to_action

        act = np.stack([twist_to_action(*self.warmup_policy(o), self.layout) for o in obs])
        act = act + self.rng.normal(0.0, self.cfg.warmup_noise, act.shape)
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    # -- the loop -----------------------------------------------------------------------------
    def run(self, on_step: Callable[[Trainer, float], bool | None] | None = None) -> Path:
        """Train until the budget is spent; returns the last checkpoint's path.

        ``on_step(trainer, wall_s)``, if given, runs after every vector step with the training
        wall time [s]; time spent inside it (an evaluation, say) is excluded from the wall clock
        and the ``minutes`` budget, and returning True ends the run.
        """
        cfg, spec = self.cfg, self.spec
        t0 = time.monotonic()
        paused = 0.0  # [s] spent in on_step, not training
        bar = None
        if self.progress:
            from tqdm import tqdm

            total = spec.episodes if spec.episodes is not None else None
            bar = tqdm(
                total=total, initial=self.episode, unit="ep", dynamic_ncols=True, file=sys.stderr
            )
        obs = self.envs.obs
        update_credit = 0.0
        last_ck = None
        steps_this_run = 0
        try:
            while not self._done(self.wall_prev + time.monotonic() - t0 - paused, steps_this_run):
                # learning needs a full batch in the buffer, whatever learning_starts says
                warm = self.buffer.size < max(cfg.learning_starts, cfg.batch_size)
                if warm and not self.init_weights:
                    act = self._warmup_actions(obs)
                else:
                    act = self.agent.act(obs, 0.0, self.rng)
                    act = np.clip(act + self.noise.sample(), -1, 1).astype(np.float32)
                self.envs.step_async(act)
                if not warm:  # learn while the simulator steps
                    update_credit += cfg.updates_per_step * len(obs)
                    while update_credit >= 1.0:
                        b = self.buffer.sample(cfg.batch_size, self.rng)
                        self.agent.update({k: torch.from_numpy(v) for k, v in b.items()})
                        update_credit -= 1.0
                nxt, rew, term, trunc, finals, episodes = self.envs.step_wait()
                if self.nstep is not None:
                    self.nstep.add(obs, act, rew, finals, term, trunc)
                else:
                    self.buffer.add(obs, act, rew, finals, term.astype(np.float32))
                self.env_steps += len(obs)
                steps_this_run += len(obs)
                obs = nxt
                for i, summary in episodes:
                    self.noise.reset(i)
                    self.episode += 1
                    wall = self.wall_prev + time.monotonic() - t0 - paused
                    row = dict(
                        summary,
                        episode=self.episode,
                        env_steps=self.env_steps,
                        wall_s=round(wall, 2),
                        env=i,
                    )
                    row["reward"] = round(row["reward"], 3)
                    self._write_row(row)
                    self.recent.append((summary["outcome"], summary["reward"]))
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(
                            succ100=f"{self.success_rate():.0%}",
                            rew100=f"{np.mean([r for _, r in self.recent]):.0f}",
                            steps=self.env_steps,
                        )
                    if self.episode % spec.checkpoint_every == 0:
                        last_ck = self.checkpoint(wall)
                    if self._done(wall, steps_this_run):
                        break
                if on_step is not None:
                    h0 = time.monotonic()
                    stop = on_step(self, self.wall_prev + h0 - t0 - paused)
                    paused += time.monotonic() - h0
                    if stop:
                        break
        except KeyboardInterrupt:
            print("\ninterrupted: writing a checkpoint", file=sys.stderr)
        finally:
            wall = self.wall_prev + time.monotonic() - t0 - paused
            last_ck = self.checkpoint(wall)
            self.envs.close()
            if bar is not None:
                bar.close()
            try:
                from ugv_stack.policy.plots import plot_training

                plot_training(self.rows, self.out, f"{spec.algo} {spec.mode}")
            except Exception as e:  # noqa: BLE001 - plots are a convenience
                print(f"warning: plots not written: {e}", file=sys.stderr)
        return last_ck


def parse_overrides(items: Sequence[str] | None) -> dict:
    """``--set NAME=VALUE`` items as a dict; a VALUE that is not JSON stays a string (checked
    later by :func:`algo_config`)."""
    overrides = {}
    for item in items or []:
        if "=" not in item:
            raise UserError(f"--set: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            overrides[k] = json.loads(v)
        except json.JSONDecodeError:
            overrides[k] = v
    return overrides


def spec_from_args(a) -> TrainSpec:
    overrides = parse_overrides(a.set)
    if a.episodes is None and a.steps is None and a.minutes is None and not a.resume:
        raise UserError("give a budget: --episodes N, --steps N or --minutes M")
    if not 0 <= a.people <= 8:
        raise UserError(f"--people: expected 0 to 8 slots, got {a.people}")
    for name in ("episodes", "steps"):
        v = getattr(a, name)
        if v is not None and v <= 0:
            raise UserError(f"--{name}: must be > 0, got {v}")
    if a.field and not Path(a.field).is_file():
        raise UserError(f"--field: {a.field}: file not found")
    if a.encounters and (a.mode or "static") != "dynamic" and not a.resume:
        raise UserError("--encounters: encounters need people; give --mode dynamic")
    if a.encounter_route and not a.encounters:
        raise UserError("--encounter-route: places the encounters of --encounters P; give P > 0")
    if (a.conflict_range_m or a.conflict_horizon_s or a.conflict_walkways) and not a.conflict:
        raise UserError(
            "--conflict-range-m / --conflict-horizon-s / --conflict-walkways: set the conflict "
            "entries; give --conflict"
        )
    for flag, v, key, why in (  # the bounds the runtime will check the model's card against
        ("--conflict-range-m", a.conflict_range_m, "people_range_m", "the people tracker's range"),
        ("--conflict-horizon-s", a.conflict_horizon_s, "conflict_horizon_s", "what runtimes load"),
    ):
        hi = CONFLICT_LIMITS[key]
        if v and v > hi:
            unit = flag.rsplit("-", 1)[1]
            raise UserError(f"{flag}: at most {hi:g} {unit} ({why}), got {v:g}")
    if a.resume and a.init:
        raise UserError(
            "--resume continues a run (its weights, optimiser and settings); --init starts a "
            "new run from a checkpoint's weights: give one of them"
        )
    if a.resume and (a.algo or a.mode or a.shield):  # settings --resume cannot change
        old = load_checkpoint(a.resume)["spec"]
        for flag, given in (("algo", a.algo), ("mode", a.mode)):
            if given and given != old.get(flag):
                raise UserError(
                    f"--{flag} {given}: {a.resume} is a {old.get(flag)} run; --resume continues "
                    f"it as it was (start a new run with --init to change --{flag})"
                )
        if a.shield and not (old.get("env_kwargs") or {}).get("shield"):
            raise UserError(
                f"--shield: {a.resume} was trained without the shield; --resume continues it as "
                "it was (start a new run with --init to add --shield)"
            )
    return TrainSpec(
        algo=a.algo or "td3",
        mode=a.mode or "static",
        preset=a.preset,
        seed=a.seed,
        out=a.out,
        episodes=a.episodes,
        steps=a.steps,
        minutes=a.minutes,
        field=a.field,
        init=a.init,
        resume=a.resume,
        checkpoint_every=a.checkpoint_every,
        reward=a.reward,
        max_path_m=a.max_path_m,
        people=a.people,
        walkway=a.walkway,
        conflict=a.conflict,
        conflict_range_m=a.conflict_range_m,
        conflict_horizon_s=a.conflict_horizon_s,
        conflict_walkways=a.conflict_walkways,
        encounters=a.encounters,
        encounter_route=a.encounter_route,
        save_buffer=a.save_buffer,
        n_workers=a.workers,
        overrides=overrides,
        env_kwargs={"shield": True} if a.shield else {},
        command="ugv-stack " + " ".join(shlex.quote(x) for x in sys.argv[1:]),
    )


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(a) -> int:
    import signal

    # Ctrl-C and SIGTERM (systemd, docker stop) both end the run with a checkpoint; SIGINT is
    # re-armed because a shell starting us in the background may have set it to ignored.
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    spec = spec_from_args(a)
    tr = Trainer(spec, progress=not a.no_progress)
    path = tr.run()
    rate = tr.success_rate()
    summary = {
        "checkpoint": str(path),
        "episodes": tr.episode,
        "env_steps": tr.env_steps,
        "success_rate_100": rate,
        "wall_s": round(torch.load(path, weights_only=False)["wall_s"], 1),
    }
    if a.json:
        print(json.dumps(summary))
    else:
        print(
            f"{spec.algo} {spec.mode}: {tr.episode} episodes, {tr.env_steps} steps, "
            f"trailing-100 success {rate:.1%}, checkpoint {path}"
        )
    return 0 if math.isfinite(rate) else 1

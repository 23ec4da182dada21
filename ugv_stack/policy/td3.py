"""TD3 (Fujimoto et al. 2018): clipped double Q, delayed policy updates, target smoothing.

One readable file in the CleanRL manner: the hyperparameters, then the agent and its update.
The training loop shared with DDPG lives in :mod:`ugv_stack.policy.train`.

Presets (see also BENCHMARKS.md):

* ``paper`` — the paper's table for TD3: actor lr 5e-4, critic lr 5e-3, tau 0.001, buffer 100k,
  batch 64 (network width and the rest as tomasvr/turtlebot3_drlnav, the paper's code base).
* ``fast`` (default) — tuned for a 2-core CPU and a one-hour budget: narrower nets (2x128, about
  400 updates/s here versus 200/s at 256 wide), batch 256 so each update sees more data, lr 1e-3
  / 1e-3 and tau 0.005 so values propagate in tens of thousands rather than millions of updates,
  a 1M buffer, the environment's dense ``progress`` reward scaled by 0.1 (10 per metre along
  the global path, +/-100 at the end; the paper's table rewards full speed at once and heading
  only slowly: after 6 minutes with it the robot still drove about 3x the path length near
  full speed and timed out), and 0.5 updates per environment step with 4 environments stepping
  in a second process while the learner updates (sim and learner overlapped). It also adds a
  penalty on the actor's pre-tanh outputs beyond +/-3 (``sat_penalty``): without it the random
  warm-up left the actor on some seeds so deep in tanh saturation (pre-tanh about -16 for v)
  that its gradient was exactly zero and the robot stood still for the rest of the run. And
  LayerNorm after every hidden layer of the actor and the critics (``layer_norm``): with the
  penalty alone, the static stage still stalled on some seeds (seeds 1 and 3: 3 % and 0 % of
  the last 100 training episodes succeeded after 6 minutes, with LayerNorm 20 % and 53 %;
  BENCHMARKS.md). Checkpoints without it (every run before it, the shipped model's lineage)
  stay plain under ``--init`` and ``--resume``.

``warmup = "heuristic"`` (off in both presets) fills the warm-up with the heading heuristic's
actions plus noise instead of uniform random ones; on seed 3 it did not help within 5 minutes
(BENCHMARKS.md).

``n_step`` (1 in both presets: plain one-step TD) sums that many discounted rewards before
bootstrapping (:class:`ugv_stack.policy.buffer.NStepAdder`; DDPG has it too), so a contact's
penalty reaches the commands that led to it in fewer updates. In two dynamic stages from the same
static checkpoint, 3-step returns kept one from collapsing where one-step returns had, and were
level on the other seed (BENCHMARKS.md): not yet enough to make it a default.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from ugv_stack.policy.nets import Actor, Critic, policy_loss, soft_update


@dataclass
class TD3Config:
    """Every TD3 hyperparameter, in one place."""

    actor_lr: float = 1e-3  # actor Adam learning rate
    critic_lr: float = 1e-3  # critic Adam learning rate
    tau: float = 0.005  # target network Polyak factor
    gamma: float = 0.99  # discount per 0.1 s control step
    n_step: int = 1  # steps summed in each return before bootstrapping (1 = plain TD)
    buffer_size: int = 1_000_000  # replay capacity [transitions]
    batch_size: int = 256  # minibatch size
    hidden: tuple[int, ...] = (128, 128)  # actor and critic hidden widths
    layer_norm: bool = True  # LayerNorm after each hidden Linear (actor and critics)
    policy_delay: int = 2  # actor and targets update every N critic updates
    target_noise: float = 0.2  # target policy smoothing noise std (normalised action)
    noise_clip: float = 0.5  # clip of the smoothing noise
    expl_noise: float = 0.1  # Gaussian exploration noise std (normalised action)
    learning_starts: int = 5_000  # warm-up before learning [env steps] ...
    warmup: str = "random"  # ... acting "random"ly or by the "heuristic" policy plus noise
    warmup_noise: float = 0.3  # Gaussian noise std on the heuristic's normalised action
    updates_per_step: float = 0.5  # gradient updates per environment step
    n_envs: int = 4  # environments stepping in parallel
    reward_scale: float = 0.1  # rewards are multiplied by this before learning
    grad_clip: float = 10.0  # max grad norm (0 = off)
    sat_penalty: float = 1.0  # weight of the actor's tanh-saturation penalty (0 = off) ...
    sat_bound: float = 3.0  # ... on pre-tanh outputs beyond +/- this (tanh(3) = 0.995)
    extra: dict = field(default_factory=dict)

    @classmethod
    def preset(cls, name: str) -> TD3Config:
        if name == "fast":
            return cls()
        if name == "paper":
            return cls(
                actor_lr=5e-4,
                critic_lr=5e-3,
                tau=0.001,
                buffer_size=100_000,
                batch_size=64,
                hidden=(512, 512),
                learning_starts=25_000,
                updates_per_step=1.0,
                n_envs=1,
                reward_scale=1.0,
                grad_clip=0.0,
                sat_penalty=0.0,
                layer_norm=False,
            )
        raise ValueError(f"unknown TD3 preset {name!r}; expected 'fast' or 'paper'")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class TD3:
    """The TD3 learner: ``act``, ``update``, ``state_dict`` / ``load_state_dict``."""

    algo = "td3"

    def __init__(self, n_obs: int, n_act: int, cfg: TD3Config, seed: int = 0) -> None:
        self.cfg = cfg
        self.n_obs, self.n_act = n_obs, n_act
        torch.manual_seed(seed)
        self.actor = Actor(n_obs, n_act, cfg.hidden, cfg.layer_norm)
        self.critic1 = Critic(n_obs, n_act, cfg.hidden, cfg.layer_norm)
        self.critic2 = Critic(n_obs, n_act, cfg.hidden, cfg.layer_norm)
        self.actor_t = copy.deepcopy(self.actor)
        self.critic1_t = copy.deepcopy(self.critic1)
        self.critic2_t = copy.deepcopy(self.critic2)
        # fused Adam: one kernel per step instead of a loop over parameters (the same update)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(
            list(self.critic1.parameters()) + list(self.critic2.parameters()),
            lr=cfg.critic_lr,
            fused=True,
        )
        self.n_updates = 0
        self.gen = torch.Generator().manual_seed(seed + 1)

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
        a = self.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        if noise > 0:
            a = a + rng.normal(0.0, noise, size=a.shape)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        obs, act, rew, nxt, done = (batch[k] for k in ("obs", "act", "rew", "next_obs", "done"))
        with torch.no_grad():
            noise = (torch.randn(act.shape, generator=self.gen) * cfg.target_noise).clamp(
                -cfg.noise_clip, cfg.noise_clip
            )
            next_act = (self.actor_t(nxt) + noise).clamp(-1.0, 1.0)
            q_next = torch.min(self.critic1_t(nxt, next_act), self.critic2_t(nxt, next_act))
            disc = batch.get("disc", cfg.gamma)  # gamma^m for m-step returns
            target = rew * cfg.reward_scale + disc * (1.0 - done) * q_next
        q1, q2 = self.critic1(obs, act), self.critic2(obs, act)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(
                list(self.critic1.parameters()) + list(self.critic2.parameters()), cfg.grad_clip
            )
        self.critic_opt.step()
        self.n_updates += 1
        out = {"critic_loss": critic_loss.item(), "q": q1.mean().item()}
        if self.n_updates % cfg.policy_delay == 0:
            actor_loss = policy_loss(self.actor, self.critic1, obs, cfg.sat_penalty, cfg.sat_bound)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
            self.actor_opt.step()
            soft_update(self.actor_t, self.actor, cfg.tau)
            soft_update(self.critic1_t, self.critic1, cfg.tau)
            soft_update(self.critic2_t, self.critic2, cfg.tau)
            out["actor_loss"] = actor_loss.item()
        return out

    def state_dict(self) -> dict:
        mods = ("actor", "critic1", "critic2", "actor_t", "critic1_t", "critic2_t")
        d = {m: getattr(self, m).state_dict() for m in mods}
        d["actor_opt"] = self.actor_opt.state_dict()
        d["critic_opt"] = self.critic_opt.state_dict()
        d["n_updates"] = self.n_updates
        d["gen"] = self.gen.get_state()
        return d

    def load_state_dict(self, d: dict, weights_only: bool = False) -> None:
        for m in ("actor", "critic1", "critic2", "actor_t", "critic1_t", "critic2_t"):
            getattr(self, m).load_state_dict(d[m])
        if not weights_only:
            self.actor_opt.load_state_dict(d["actor_opt"])
            self.critic_opt.load_state_dict(d["critic_opt"])
            self.n_updates = d["n_updates"]
            self.gen.set_state(d["gen"])

"""DDPG (Lillicrap et al. 2016) with Ornstein-Uhlenbeck exploration noise.

One actor, one critic, their target copies updated every step. Presets: ``paper`` (actor lr
1e-4, critic lr 1e-3, tau 0.001, buffer 100k, batch 64, as the paper's table) and ``fast``
(the same CPU-friendly sizes as TD3's ``fast``, so the two compare on equal budgets).
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from ugv_stack.policy.nets import Actor, Critic, policy_loss, soft_update


@dataclass
class DDPGConfig:
    """Every DDPG hyperparameter, in one place."""

    actor_lr: float = 1e-4  # actor Adam learning rate
    critic_lr: float = 1e-3  # critic Adam learning rate
    tau: float = 0.005  # target network Polyak factor
    gamma: float = 0.99  # discount per 0.1 s control step
    n_step: int = 1  # steps summed in each return before bootstrapping (1 = plain TD)
    buffer_size: int = 1_000_000  # replay capacity [transitions]
    batch_size: int = 256  # minibatch size
    hidden: tuple[int, ...] = (128, 128)  # actor and critic hidden widths
    layer_norm: bool = False  # LayerNorm after each hidden Linear (actor and critics)
    ou_sigma: float = 0.2  # Ornstein-Uhlenbeck noise scale (normalised action)
    ou_theta: float = 0.15  # Ornstein-Uhlenbeck mean reversion per step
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
    def preset(cls, name: str) -> DDPGConfig:
        if name == "fast":
            return cls()
        if name == "paper":
            return cls(
                actor_lr=1e-4,
                critic_lr=1e-3,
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
            )
        raise ValueError(f"unknown DDPG preset {name!r}; expected 'fast' or 'paper'")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class DDPG:
    """The DDPG learner: ``act``, ``update``, ``state_dict`` / ``load_state_dict``."""

    algo = "ddpg"

    def __init__(self, n_obs: int, n_act: int, cfg: DDPGConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.n_obs, self.n_act = n_obs, n_act
        torch.manual_seed(seed)
        self.actor = Actor(n_obs, n_act, cfg.hidden, cfg.layer_norm)
        self.critic = Critic(n_obs, n_act, cfg.hidden, cfg.layer_norm)
        self.actor_t = copy.deepcopy(self.actor)
        self.critic_t = copy.deepcopy(self.critic)
        # fused Adam, as TD3's
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.n_updates = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
        a = self.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        obs, act, rew, nxt, done = (batch[k] for k in ("obs", "act", "rew", "next_obs", "done"))
        with torch.no_grad():
            disc = batch.get("disc", cfg.gamma)  # gamma^m for m-step returns
            target = rew * cfg.reward_scale + disc * (1.0 - done) * self.critic_t(
                nxt, self.actor_t(nxt)
            )
        q = self.critic(obs, act)
        critic_loss = F.mse_loss(q, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
        self.critic_opt.step()
        actor_loss = policy_loss(self.actor, self.critic, obs, cfg.sat_penalty, cfg.sat_bound)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
        self.actor_opt.step()
        soft_update(self.actor_t, self.actor, cfg.tau)
        soft_update(self.critic_t, self.critic, cfg.tau)
        self.n_updates += 1
        return {
            "critic_loss": critic_loss.item(),
            "actor_loss": actor_loss.item(),
            "q": q.mean().item(),
        }

    def state_dict(self) -> dict:
        d = {m: getattr(self, m).state_dict() for m in ("actor", "critic", "actor_t", "critic_t")}
        d["actor_opt"] = self.actor_opt.state_dict()
        d["critic_opt"] = self.critic_opt.state_dict()
        d["n_updates"] = self.n_updates
        return d

    def load_state_dict(self, d: dict, weights_only: bool = False) -> None:
        for m in ("actor", "critic", "actor_t", "critic_t"):
            getattr(self, m).load_state_dict(d[m])
        if not weights_only:
            self.actor_opt.load_state_dict(d["actor_opt"])
            self.critic_opt.load_state_dict(d["critic_opt"])
            self.n_updates = d["n_updates"]

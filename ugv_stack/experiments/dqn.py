"""DQN, Double DQN and Dueling Double DQN (D3QN) for the paper's discrete crop-field grids.

One readable file in the CleanRL manner: the hyperparameters, the replay buffer, the
networks, then the agent and its update. The episode loop is
:func:`ugv_stack.experiments.grid_run.train_grid`.

Variants (``DQNConfig.variant``):

* ``"dqn"`` (Mnih et al. 2015): target ``r + gamma * max_a Q'(s', a)``.
* ``"double"`` (van Hasselt et al. 2016, the paper's D2QN): the online network picks
  ``a* = argmax_a Q(s', a)``, the target network evaluates it: ``r + gamma * Q'(s', a*)``.
* ``"dueling"`` (Wang et al. 2016, the paper's D3QN): dueling value and advantage streams,
  ``Q = V + A - mean_a(A)``, trained with the Double-DQN target.

Targets cut the bootstrap only on ``terminated`` (goal or crop: ``r`` alone); a timeout is a
truncation and still bootstraps from the real next observation (CleanRL habit).

Preset ``paper`` (the defaults) is the paper's table ``tab:dqn_hyperparameters``: lr 1e-3,
gamma 0.99, epsilon from 1.0 multiplied by 0.995 after every episode down to 0.01, replay
100,000, batch 64, hard target copy every 1000 environment steps, 10,000 episodes. Where the
paper is silent, the choices are:

* ``hidden = (64, 64)``: the paper says "two hidden layers with ReLU" without widths. The
  input is one-hot (64 or 150 cells), so the first layer is a per-cell embedding; 64 units is
  as wide as the 8x8's state count and keeps one update cheap on a CPU core.
* ``loss = "mse"``: the paper's equation is the mean squared error (CleanRL's DQN uses MSE as
  well; Stable-Baselines3 uses Huber, available as ``loss = "huber"``).
* ``learning_starts = 64`` and ``train_frequency = 1``: the paper's Algorithm 1 does one
  gradient step per environment step as soon as the memory holds a mini-batch.
* ``grad_clip = 0`` (off): the paper mentions no clipping.
* The dueling streams are single linear layers on the shared two-layer trunk (the authors'
  code also puts linear V and A heads on its shared hidden layer).
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

VARIANTS = ("dqn", "double", "dueling")


@dataclass
class DQNConfig:
    """Every DQN hyperparameter, in one place (defaults = the ``paper`` preset)."""

    variant: str = "dqn"  # "dqn" | "double" (D2QN) | "dueling" (D3QN: dueling + double target)
    learning_rate: float = 1e-3  # Adam learning rate
    gamma: float = 0.99  # discount per move
    epsilon_start: float = 1.0  # exploration rate in the first episode
    epsilon_decay: float = 0.995  # epsilon *= this after every episode ...
    epsilon_min: float = 0.01  # ... down to this
    buffer_size: int = 100_000  # replay capacity [transitions]
    batch_size: int = 64  # minibatch size [transitions]
    target_update_steps: int = 1000  # hard copy online -> target every N env steps
    episodes: int = 10_000  # training episodes
    hidden: tuple[int, ...] = (64, 64)  # hidden ReLU layer widths (paper: two layers, no widths)
    loss: str = "mse"  # "mse" (the paper's equation) | "huber"
    learning_starts: int = 64  # env steps before the first update (paper: "enough samples")
    train_frequency: int = 1  # env steps per gradient step (paper: every step)
    grad_clip: float = 0.0  # max gradient norm (0 = off; the paper has none)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown DQN variant {self.variant!r}; expected one of {VARIANTS}")
        if self.loss not in ("mse", "huber"):
            raise ValueError(f"unknown loss {self.loss!r}; expected 'mse' or 'huber'")
        self.hidden = tuple(int(h) for h in self.hidden)

    @classmethod
    def preset(cls, name: str, **overrides) -> DQNConfig:
        """Named presets: ``paper`` (the paper's table; the defaults)."""
        if name == "paper":
            return cls(**overrides)
        raise ValueError(f"unknown DQN preset {name!r}; expected 'paper'")

    def epsilon(self, episode: int) -> float:
        """Exploration rate during episode ``episode`` (0-based)."""
        return max(self.epsilon_min, self.epsilon_start * self.epsilon_decay**episode)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class ReplayBuffer:
    """Pre-allocated ring buffer of (obs, action, reward, next_obs, terminated) in numpy.

    ``obs_dtype`` may be compact (uint8 for one-hot observations); :meth:`sample` returns
    float32 torch tensors.
    """

    def __init__(
        self, capacity: int, obs_shape: tuple[int, ...], obs_dtype=np.float32, seed: int = 0
    ) -> None:
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros((self.capacity, *obs_shape), dtype=obs_dtype)
        self.act = np.zeros(self.capacity, dtype=np.int64)
        self.rew = np.zeros(self.capacity, dtype=np.float32)
        self.term = np.zeros(self.capacity, dtype=np.float32)
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def add(self, obs, action: int, reward: float, next_obs, terminated: bool) -> None:
        i = self.pos
        self.obs[i] = obs
        self.next_obs[i] = next_obs
        self.act[i] = action
        self.rew[i] = reward
        self.term[i] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        idx = self.rng.integers(0, self.size, size=batch_size)
        return {
            "obs": torch.from_numpy(self.obs[idx].astype(np.float32, copy=False)),
            "act": torch.from_numpy(self.act[idx]),
            "rew": torch.from_numpy(self.rew[idx]),
            "next_obs": torch.from_numpy(self.next_obs[idx].astype(np.float32, copy=False)),
            "term": torch.from_numpy(self.term[idx]),
        }


def dueling_combine(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
    """Q = V + A - mean_a(A), per sample: ``value`` (B, 1), ``advantage`` (B, n_act)."""
    return value + advantage - advantage.mean(dim=-1, keepdim=True)


class QNetwork(nn.Module):
    """obs (B, n_obs) -> Q (B, n_act): ReLU MLP, with dueling V / A heads when ``dueling``."""

    def __init__(self, n_obs: int, n_act: int, hidden: tuple[int, ...], dueling: bool) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = n_obs
        for h in hidden:
            layers += [nn.Linear(last, h), nn.ReLU()]
            last = h
        self.trunk = nn.Sequential(*layers)
        self.dueling = dueling
        if dueling:
            self.value = nn.Linear(last, 1)
            self.advantage = nn.Linear(last, n_act)
        else:
            self.head = nn.Linear(last, n_act)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = self.trunk(obs)
        if self.dueling:
            return dueling_combine(self.value(z), self.advantage(z))
        return self.head(z)


class DQNAgent:
    """The learner: ``act``, ``update``, ``sync_target``, ``state_dict`` / ``load_state_dict``."""

    def __init__(self, n_obs: int, n_act: int, cfg: DQNConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.n_obs, self.n_act = n_obs, n_act
        torch.manual_seed(seed)
        self.q = QNetwork(n_obs, n_act, cfg.hidden, dueling=cfg.variant == "dueling")
        self.q_target = copy.deepcopy(self.q)
        for p in self.q_target.parameters():
            p.requires_grad_(False)
        # fused: the same Adam update in one kernel; the per-parameter Python loop of the default
        # implementation costs more than the maths at this network size
        self.opt = torch.optim.Adam(self.q.parameters(), lr=cfg.learning_rate, fused=True)
        self.n_updates = 0

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(obs, a) for a batch (B, n_obs) -> (B,) ints."""
        return self.q(torch.as_tensor(obs, dtype=torch.float32)).argmax(dim=-1).numpy()

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
        """Epsilon-greedy action for one observation (n_obs,)."""
        if rng.random() < epsilon:
            return int(rng.integers(self.n_act))
        with torch.no_grad():
            return int(self.q(torch.from_numpy(obs)).argmax())

    @torch.no_grad()
    def td_target(
        self, rew: torch.Tensor, next_obs: torch.Tensor, term: torch.Tensor
    ) -> torch.Tensor:
        """y = r + gamma * (1 - terminated) * Q_next: DQN max_a Q'(s', a); Double / Dueling
        Q'(s', argmax_a Q(s', a))."""
        q_next_t = self.q_target(next_obs)
        if self.cfg.variant == "dqn":
            q_next = q_next_t.max(dim=1).values
        else:  # double and dueling: the online network picks, the target network evaluates
            a_star = self.q(next_obs).argmax(dim=1, keepdim=True)
            q_next = q_next_t.gather(1, a_star).squeeze(1)
        return rew + self.cfg.gamma * (1.0 - term) * q_next

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step on the TD error of ``batch`` (keys obs, act, rew, next_obs, term)."""
        cfg = self.cfg
        obs, act = batch["obs"], batch["act"]
        target = self.td_target(batch["rew"], batch["next_obs"], batch["term"])
        q = self.q(obs).gather(1, act.unsqueeze(1)).squeeze(1)
        loss = F.mse_loss(q, target) if cfg.loss == "mse" else F.smooth_l1_loss(q, target)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), cfg.grad_clip)
        self.opt.step()
        self.n_updates += 1
        return {"loss": float(loss.detach()), "q": float(q.detach().mean())}

    def sync_target(self) -> None:
        """Hard copy: theta^- <- theta."""
        self.q_target.load_state_dict(self.q.state_dict())

    def state_dict(self) -> dict:
        return {
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "opt": self.opt.state_dict(),
            "n_updates": self.n_updates,
            "config": self.cfg.to_dict(),
        }

    def load_state_dict(self, d: dict, weights_only: bool = False) -> None:
        self.q.load_state_dict(d["q"])
        self.q_target.load_state_dict(d["q_target"])
        if not weights_only:
            self.opt.load_state_dict(d["opt"])
            self.n_updates = int(d["n_updates"])

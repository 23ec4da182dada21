"""Actor and critic networks (torch; imported only by training and export).

The actor maps the raw observation to a normalised action in [-1, 1]^2 through ``tanh``; the
exported graph adds the affine map to (v [m/s], w [rad/s]) as fixed buffers (CleanRL habit).
"""

from __future__ import annotations

import torch
from torch import nn


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...], layer_norm: bool = False) -> nn.Sequential:
    """Linear -> [LayerNorm] -> ReLU per hidden width, then a linear output layer."""
    layers: list[nn.Module] = []
    last = n_in
    for h in hidden:
        layers += [nn.Linear(last, h), *([nn.LayerNorm(h)] if layer_norm else []), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, n_out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """obs (B, n_obs) -> action (B, n_act) in [-1, 1]."""

    def __init__(
        self, n_obs: int, n_act: int, hidden: tuple[int, ...], layer_norm: bool = False
    ) -> None:
        super().__init__()
        self.net = mlp(n_obs, n_act, hidden, layer_norm)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


def saturation_penalty(z: torch.Tensor, bound: float) -> torch.Tensor:
    """Mean of max(|z| - bound, 0)^2 over the actor's pre-tanh outputs ``z``: zero inside
    [-bound, bound], so it changes nothing there, and it pulls a saturated output back.

    Without it an actor can drive ``tanh`` so deep into saturation (|z| ~ 16 seen here after
    the warm-up on some seeds: standing still and spinning) that its gradient is exactly zero
    and it never learns again, whatever the critic later says.
    """
    return torch.relu(z.abs() - bound).pow(2).mean()


def policy_loss(
    actor: Actor, critic: Critic, obs: torch.Tensor, sat_penalty: float, sat_bound: float
) -> torch.Tensor:
    """The deterministic policy-gradient loss -mean Q(obs, actor(obs)), plus ``sat_penalty``
    times :func:`saturation_penalty` of the actor's pre-tanh outputs (0 = none); shared by TD3
    and DDPG."""
    z = actor.net(obs)  # pre-tanh
    loss = -critic(obs, torch.tanh(z)).mean()
    if sat_penalty:
        loss = loss + sat_penalty * saturation_penalty(z, sat_bound)
    return loss


class Critic(nn.Module):
    """(obs, action) -> Q (B, 1)."""

    def __init__(
        self, n_obs: int, n_act: int, hidden: tuple[int, ...], layer_norm: bool = False
    ) -> None:
        super().__init__()
        self.net = mlp(n_obs + n_act, 1, hidden, layer_norm)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=1))


class ScaledActor(nn.Module):
    """The exported graph: raw observation -> (v [m/s], w [rad/s]).

    ``cmd = action * scale + offset`` with ``scale = [v_max / 2, w_max]`` and
    ``offset = [v_max / 2, 0]``, so a = -1 is standstill and a = 1 full speed.
    """

    def __init__(self, actor: Actor, v_max: float, w_max: float) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("scale", torch.tensor([v_max / 2.0, w_max], dtype=torch.float32))
        self.register_buffer("offset", torch.tensor([v_max / 2.0, 0.0], dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs) * self.scale + self.offset


def checkpoint_layer_norm(ck: dict) -> bool:
    """Whether a checkpoint's networks have LayerNorm (those written before the option: no)."""
    return bool(ck.get("config", {}).get("layer_norm", False))


def widen_observation(agent_state: dict, n_old: int, n_new: int) -> dict:
    """Agent weights for an observation extended from ``n_old`` to ``n_new`` entries at its end.

    The first layer of every actor and critic (and their targets) gets zero weights for the new
    entries, so the widened networks compute exactly what the old ones did until training
    moves those weights; critics take ``cat(obs, action)``, so their new columns go before the
    action's. Used by ``--init`` when the new run's layout adds people slots.
    """
    out = {}
    for name, sd in agent_state.items():
        if not (name.startswith("actor") or name.startswith("critic")) or "opt" in name:
            out[name] = sd
            continue
        sd = dict(sd)
        w = sd["net.0.weight"]
        pad = torch.zeros(w.shape[0], n_new - n_old, dtype=w.dtype)
        sd["net.0.weight"] = torch.cat([w[:, :n_old], pad, w[:, n_old:]], dim=1)
        out[name] = sd
    return out


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- tau * source + (1 - tau) * target."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.mul_(1.0 - tau).add_(s, alpha=tau)

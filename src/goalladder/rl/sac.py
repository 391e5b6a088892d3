"""Soft Actor-Critic as PEBBLE runs it, on the low-dimensional state.

Faithful to PEBBLE's SAC (tanh-squashed Gaussian actor with log-std rescaled into
[log_std_min, log_std_max], twin critics, learned temperature starting at 0.1 with target
entropy -|A|, critic target updated every 2 steps with tau 0.005). Speed comes from three
things that do not change the maths: the two critics are one batched network (one matmul per
layer for both), the optimisers use the fused/foreach Adam kernels, and an update never
synchronises with the host: its metrics stay tensors until the logger asks for them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from goalladder.rl.sac_config import SACConfig


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers applied as one batched matmul."""

    def __init__(self, members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))
        bound = 1.0 / math.sqrt(in_features)
        # The same init nn.Linear uses (kaiming-uniform with a=sqrt(5) reduces to this bound).
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:  # x: (members, B, in) or (B, in)
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.weight.shape[0], -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)


def mlp(in_dim: int, hidden_dim: int, out_dim: int, depth: int, members: int = 0) -> nn.Sequential:
    """ReLU MLP; ``members > 0`` builds an ensemble of that many MLPs evaluated together."""

    def linear(i: int, o: int) -> nn.Module:
        return EnsembleLinear(members, i, o) if members else nn.Linear(i, o)

    layers: list[nn.Module] = []
    dims = [in_dim] + [hidden_dim] * depth
    for i, o in itertools.pairwise(dims):
        layers += [linear(i, o), nn.ReLU(inplace=True)]
    layers.append(linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def _orthogonal_init(module: nn.Module) -> None:
    # PEBBLE initialises every linear layer orthogonally with zero bias.
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, EnsembleLinear):
        with torch.no_grad():
            for w in module.weight:  # each (in, out); orthogonalise as nn.Linear's (out, in)
                w.copy_(nn.init.orthogonal_(torch.empty(w.shape[1], w.shape[0])).T)
        nn.init.zeros_(module.bias)


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, cfg.hidden_dim, 2 * act_dim, cfg.hidden_depth)
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max
        self.apply(_orthogonal_init)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        mu, log_std = self.trunk(obs).chunk(2, dim=-1)
        # PEBBLE bounds the log-std by a tanh rescaled into [min, max].
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return mu, log_std

    def sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """A reparameterised tanh-squashed action and its log-probability."""
        mu, log_std = self(obs)
        std = log_std.exp()
        noise = torch.randn_like(mu)
        pre_tanh = mu + std * noise
        action = torch.tanh(pre_tanh)
        gaussian_log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), the numerically stable form.
        squash = (2 * (math.log(2) - pre_tanh - F.softplus(-2 * pre_tanh))).sum(-1)
        return action, (gaussian_log_prob - squash).unsqueeze(-1)


class TwinCritic(nn.Module):
    """Both Q-networks in one batched module: output (2, B, 1)."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig) -> None:
        super().__init__()
        self.net = mlp(obs_dim + act_dim, cfg.hidden_dim, 1, cfg.hidden_depth, members=2)
        self.apply(_orthogonal_init)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        return self.net(torch.cat([obs, action], dim=-1))


def _adam(params: object, lr: float, device: torch.device) -> torch.optim.Adam:
    # The fused kernel is the fastest on both CPU and CUDA where it exists; foreach otherwise.
    try:
        return torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), fused=True)  # type: ignore[arg-type]
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), foreach=True)  # type: ignore[arg-type]


@dataclass
class Batch:
    obs: Tensor
    action: Tensor
    reward: Tensor  # (B, 1)
    next_obs: Tensor
    not_done: Tensor  # (B, 1): 0 only at a true terminal (time limits bootstrap through)


class SAC:
    def __init__(
        self, obs_dim: int, act_dim: int, cfg: SACConfig, device: str | torch.device = "cpu"
    ) -> None:
        self.cfg = cfg
        self.device = torch.device(device)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = Actor(obs_dim, act_dim, cfg).to(self.device)
        self.critic = TwinCritic(obs_dim, act_dim, cfg).to(self.device)
        self.critic_target = TwinCritic(obs_dim, act_dim, cfg).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), device=self.device, requires_grad=True
        )
        self.target_entropy = -float(act_dim)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr, self.device)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr, self.device)
        self.alpha_opt = _adam([self.log_alpha], cfg.alpha_lr, self.device)
        self.updates = 0
        self.absorbing_terminals = False
        """When set, a terminal is an absorbing state that keeps paying the reward it was
        reached with: its target is r / (1 - discount) instead of r."""

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.exp()

    @torch.inference_mode()
    def act(self, obs: Tensor, sample: bool) -> Tensor:
        """Action for a (B, obs_dim) batch: a sample while training, the mean in evaluation."""
        if not sample:
            mu, _ = self.actor(obs)
            return torch.tanh(mu)
        action, _ = self.actor.sample(obs)
        return action

    def reset_critic(self) -> None:
        """PEBBLE resets the critic after unsupervised pre-training."""
        cfg = self.cfg
        obs_dim = self.obs_dim
        self.critic = TwinCritic(obs_dim, self.act_dim, cfg).to(self.device)
        self.critic_target = TwinCritic(obs_dim, self.act_dim, cfg).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr, self.device)

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One gradient step of the critics, the actor and the temperature (as scheduled)."""
        metrics = self._update_critic(batch)
        if self.updates % self.cfg.actor_update_every == 0:
            metrics.update(self._update_actor_and_alpha(batch.obs))
        if self.updates % self.cfg.target_update_every == 0:
            self._soft_update_target()
        self.updates += 1
        return metrics

    def _update_critic(self, b: Batch) -> dict[str, Tensor]:
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(b.next_obs)
            target_q = self.critic_target(b.next_obs, next_action).min(dim=0).values
            soft_value = target_q - self.alpha.detach() * next_log_prob
            target = b.reward + self.cfg.discount * b.not_done * soft_value
            if self.absorbing_terminals:
                absorbing = b.reward / (1.0 - self.cfg.discount)
                target = torch.where(b.not_done > 0, target, absorbing)
        q = self.critic(b.obs, b.action)  # (2, B, 1)
        loss = (q - target).pow(2).mean() * 2  # the sum of the two critics' MSE
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return {"train/critic_loss": loss.detach(), "train/q": q.detach().mean()}

    def _update_actor_and_alpha(self, obs: Tensor) -> dict[str, Tensor]:
        self.critic.requires_grad_(False)
        action, log_prob = self.actor.sample(obs)
        q = self.critic(obs, action).min(dim=0).values
        actor_loss = (self.alpha.detach() * log_prob - q).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critic.requires_grad_(True)

        # alpha_loss = mean(alpha * (-log_prob - target_entropy)); its gradient with respect
        # to log_alpha is written directly, which spares a backward pass through autograd.
        alpha = self.alpha.detach()
        with torch.no_grad():
            self.log_alpha.grad = alpha * (-log_prob.mean() - self.target_entropy)
        self.alpha_opt.step()
        return {
            "train/actor_loss": actor_loss.detach(),
            "train/alpha": alpha,
            "train/entropy": -log_prob.detach().mean(),
        }

    @torch.no_grad()
    def _soft_update_target(self) -> None:
        online: list[Tensor] = list(self.critic.parameters())
        target: list[Tensor] = list(self.critic_target.parameters())
        torch._foreach_lerp_(target, online, self.cfg.tau)

    def state_dict(self) -> dict[str, object]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.updates = int(state["updates"])

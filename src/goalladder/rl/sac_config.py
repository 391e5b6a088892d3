"""PEBBLE's SAC hyperparameters, apart from the networks so that a configuration is read
and checked without loading torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SACConfig:
    """PEBBLE's SAC hyperparameters (defaults: the Metaworld column of its table)."""

    hidden_dim: int = 256
    """Units per hidden layer (actor and both critics)."""
    hidden_depth: int = 3
    """Hidden layers (actor and both critics)."""
    actor_lr: float = 3e-4
    """Actor learning rate (CartPole 5e-4, Metaworld 3e-4)."""
    critic_lr: float = 3e-4
    """Critic learning rate (CartPole 5e-4, Metaworld 3e-4)."""
    alpha_lr: float = 1e-4
    """Temperature learning rate (Adam betas 0.9, 0.999 for every optimiser)."""
    batch_size: int = 512
    """Transitions per gradient step (CartPole 1024, Metaworld 512)."""
    init_temperature: float = 0.1
    """Initial alpha; learned towards the target entropy -|A|."""
    discount: float = 0.99
    tau: float = 0.005
    """Polyak factor of the critic target."""
    actor_update_every: int = 1
    """Gradient steps between actor (and temperature) updates."""
    target_update_every: int = 2
    """Gradient steps between critic-target updates."""
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    """Bounds of the actor's log-std (tanh-rescaled into [min, max])."""

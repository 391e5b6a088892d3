"""GoalLadder's start-up checks: bad settings refused before any compute, apart from the
method itself (which builds models)."""

from __future__ import annotations

from goalladder.config import GoalLadderConfig
from goalladder.errors import ConfigError

PRETRAINED = ("clip", "dinov2")


def check_goalladder(g: GoalLadderConfig) -> None:
    """Start-up checks of GoalLadder's settings (no compute)."""
    positive = {
        "goalladder.feedback-every": g.feedback_every,
        "goalladder.queries-per-feedback": g.queries_per_feedback,
        "goalladder.target-update-every": g.target_update_every,
        "goalladder.buffer-capacity": g.buffer_capacity,
        "goalladder.vae-batch-size": g.vae_batch_size,
        "goalladder.vae-update-every": g.vae_update_every,
        "goalladder.target-goals": g.target_goals,
        "goalladder.latent-dim": g.latent_dim,
        "goalladder.relabel-batch-size": g.relabel_batch_size,
        "goalladder.reward-gamma": g.reward_gamma,
    }
    if g.pixel_cells is not None:
        positive["goalladder.pixel-cells"] = g.pixel_cells
        if g.reward_encoder != "pixels":
            raise ConfigError(
                "--goalladder.pixel-cells needs --goalladder.reward-encoder pixels (the cpu "
                "preset sets both on Metaworld: with another encoder add "
                "--goalladder.pixel-cells None)"
            )
    if g.encoder_frozen_after is not None:
        positive["goalladder.encoder-frozen-after"] = g.encoder_frozen_after
    for name, value in positive.items():
        if not value > 0:  # also refuses NaN
            raise ConfigError(f"--{name} must be positive, got {value}")
    if not 0.0 <= g.target_extrapolation < float("inf"):  # also refuses NaN
        raise ConfigError(
            f"--goalladder.target-extrapolation must be 0 or more, got {g.target_extrapolation}"
        )
    if g.target_rung != "replaced" and g.target_extrapolation == 0:
        raise ConfigError(
            "--goalladder.target-rung acts only on a pushed target: add "
            "--goalladder.target-extrapolation (e.g. 8)"
        )
    if g.target_goals > g.buffer_capacity:
        raise ConfigError("--goalladder.target-goals cannot exceed --goalladder.buffer-capacity")
    if g.reward_encoder in PRETRAINED:
        from goalladder.models.encoders import frame_encoder_weights
        from goalladder.models.weights import WeightsError

        try:
            frame_encoder_weights(
                g.reward_encoder,  # type: ignore[arg-type]
                g.encoder_weights,
                flag="--goalladder.encoder-weights",
            )
        except WeightsError as error:
            raise ConfigError(str(error)) from None

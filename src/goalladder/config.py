"""Typed configuration of a training run, and the presets that fill it in.

A run is described by one :class:`TrainConfig`. ``preset_config`` builds the defaults for an
environment suite and a preset (``debug``: seconds; ``cpu``: learns on two cores; ``paper``:
the paper's settings); the command line then overrides any field (``--sac.batch-size 256``).
"""

from __future__ import annotations

import json
import os
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Literal, TypeVar

from goalladder.baselines.configs import RLVLMFConfig, VLMRMConfig
from goalladder.baselines.fixed_goal import FixedGoalConfig
from goalladder.baselines.roboclip import RoboCLIPConfig
from goalladder.envs.registry import Progress
from goalladder.errors import ConfigError
from goalladder.judges.config import JudgeConfig
from goalladder.rl.sac_config import SACConfig

Preset = Literal["debug", "cpu", "paper"]
PRESETS: tuple[Preset, ...] = ("debug", "cpu", "paper")
GYM_TASKS = ("cartpole", "mountaincar")
T = TypeVar("T")


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, e.g. a container's share)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass
class EnvConfig:
    name: str = "cartpole"
    """Task name (see `goalladder envs`)."""
    frame_size: int = 64
    """Side of the square frames the reward encoder and the judge see (power of two, 32-256)."""
    camera: str | None = None
    """Metaworld camera; None: the task's default view with the robot visible."""
    randomize_layout: bool = False
    """Metaworld: new object positions every episode (default: fixed per seed)."""
    start_noise: float = 0.05
    """Metaworld: each episode starts with the hand drawn uniformly within this many metres
    (per axis) of its rest position, so that evaluation episodes differ; 0: Metaworld's
    fixed start, where a deterministic policy's evaluation episodes are all one episode."""
    progress: Progress = "distance"
    """Ground truth the simulated teacher answers from (and diagnostics report): distance,
    minus the object's distance to its goal; shaped (Metaworld only, beyond the paper), the
    task's dense reward of the state, which also grows as the gripper nears the object
    before the object moves, as B-Pref's teachers read a task's true reward. Measured
    (benchmarks/notes/metaworld-runs.md, drawer-open seed 0, 100k): with shaped the ladder
    climbed to the gripper at the handle, which distance cannot rank, but success stayed 0.0
    throughout (with rank normalisation as well, where the policy followed it to the
    handle)."""
    fast_render: bool | None = None
    """No shadows, reflections or multisampling; None: on when there is no GPU."""


@dataclass
class GoalLadderConfig:
    """The method of the paper (section 3 and appendix A.3)."""

    feedback_every: int = 2000
    """K: env steps between discovery-and-ranking rounds (Gym 2000, Metaworld 500)."""
    queries_per_feedback: int = 5
    """M: discovery comparisons and ranking pairs per round."""
    target_update_every: int = 5000
    """L: env steps between target updates (relabel, prune, frozen-encoder refresh)."""
    buffer_capacity: int = 10
    """Candidate goals kept after each prune (paper: 10)."""
    initial_rating: float = 1000.0
    """Rating of the first candidates (newcomers enter at the mean rating)."""
    elo_scale: float = 400.0
    """C of the expected score."""
    elo_step: float = 32.0
    """T of the rating update."""
    pair_selection: Literal["uniform", "top-rivals"] = "uniform"
    """Ranking pairs: uniform (paper) or the top goal against its closest rivals. Holds a rare
    far-reaching frame as target in ~90% of seeds against ~55% (benchmarks/ranking.py); in RL
    on window-open (cpu preset, 3 seeds) 0.42 ± 0.42 against 0.64 ± 0.41. No preset takes it."""
    entry_rating: Literal["mean", "top"] = "mean"
    """Rating a discovery winner enters the buffer at: the mean of the candidates' (paper), or
    the top goal's, the one it was judged nearer the goal than (beyond the paper): its first
    ranking win then makes it the top goal, where from the mean it needs a run of wins
    (method/goal_buffer.py). benchmarks/ranking.py, vlm-like teacher: a rare peak held 0.36
    of the way against the mean's 0.70, as greedy's 0.32: a frame let in by a wrong answer
    takes the top with one lucky game. No preset takes it."""
    discovery_picks: Literal["uniform", "diverse"] = "uniform"
    """Frames of the latest episode compared with the top goal: M drawn uniformly (paper),
    or diverse, the M that cover the episode best in pixels, the first the one that changed
    most from the episode's start (beyond the paper; method/discovery_picks.py). Measured by
    benchmarks/discovery_picks.py: on window-open's far-opening episodes it asks about an
    open frame in 2 of 2 (uniform: 22%); 50k-step pilots on window-open and drawer-open
    gained no success (exploration rarely reached the task's state)."""
    no_decision_as_draw: bool = False
    """Count a 'no decision' in ranking as a draw (default: no rating change)."""
    reward_gamma: float = 20.0
    """Exponent applied to the normalised closeness."""
    reward_normalisation: Literal["min-max", "rank"] = "min-max"
    """Closeness of a frame to the target: min-max of the latent distance over the replay
    (paper), or rank, the share of the replay's frames at least as far (a scale that a
    refreshed encoder cannot change; the cpu preset's on Metaworld)."""
    encoder_frozen_after: int | None = None
    """Env steps after which the reward encoder is no longer refreshed (and the VAE no longer
    trains); None: refreshed at every target update (paper). A fixed encoder keeps the order
    of the frames by closeness to a target from changing under the agent."""
    reward_encoder: Literal["vae", "pixels", "clip", "dinov2"] = "vae"
    """Features the reward measures closeness in: the VAE's latent (paper); the frame's own
    pixels (beyond the paper, the cpu preset's on Metaworld; no VAE is trained,
    method/goal_metric.py); or a pretrained image encoder, CLIP or DINOv2 (the paper's
    encoder ablation; weights from --goalladder.encoder-weights)."""
    pixel_cells: int | None = None
    """With the pixels reward encoder: the frame's pixels averaged over a cells x cells grid
    (beyond the paper; 16 at 64 px: 4x4-pixel cells, the cpu preset's on Metaworld); None:
    every pixel. Alone it probes as every pixel does (drawer-open 0.52 / 0.70 against 0.50 /
    0.74); it gives the answer metric few enough weights to learn (drawer-open progress corr
    0.61 on 16x16 cells, 0.38 on every pixel)."""
    encoder_weights: Path | None = None
    """Local weights of the clip / dinov2 reward encoder (a Hugging Face save_pretrained
    directory); None: $GOALLADDER_CLIP_WEIGHTS or $GOALLADDER_DINOV2_WEIGHTS."""
    target_goals: int = 1
    """Goals the target is made of: 1, the top-rated one (paper); k > 1, the consensus of the
    k top-rated goals, each feature weighted by how well it separates them from the replay's
    frames (beyond the paper; method/goal_metric.py)."""
    metric_from_answers: bool = False
    """Weigh each feature of the distance to the target by the judge's own answers: the
    weights under which the winners of the decided comparisons are nearer the target than
    the losers, refitted at each target update (beyond the paper; method/answer_metric.py).
    False: equal weights (paper), or the consensus weights of several target goals. On in
    the cpu preset on Metaworld. Reward probe, 16x16 pixel cells: progress corr 0.57 -> 0.82
    and object sensitivity 0.63 -> 0.82 on drawer-close; in RL (with rank) drawer-close 0.98
    over 3 seeds where the VAE latent reads 0.60."""
    target_extrapolation: float = 0.0
    """Beyond the paper (0: off): the target is moved past the top goal, away from the rung
    below it (--goalladder.target-rung), by this share of their difference in the reward's
    features: c = g + share (g - g_below). A frame that goes further than the top goal in
    the way it bettered the rung below is then nearer than the top goal itself, where plain
    closeness to one frame pays nothing for going past it (method/goal_metric.py). Measured
    (benchmarks/README.md): past_target_probe.py, a frame past the target beats one at its
    stage 0.33-0.44 of the time plain, 0.47-0.69 at 4; in RL at 8 window-open's seeds read
    1.00, 0.00, 0.87 at 100k where the cpu preset reads 0.07, 0.87, 1.00 (it trades which
    seed fails, first successes earlier), drawer-open's 0.00, 0.87, 0.00 where it reads
    0.00, 0.67, 0.73. No preset takes it."""
    target_rung: Literal["replaced", "beaten"] = "replaced"
    """With --goalladder.target-extrapolation: the rung below the top goal that the target is
    pushed away from. "replaced": the target the top goal replaced. A top goal that alternates
    with a rival then has the rival as its rung every other time, and is pushed backwards when
    the rival is the better of the two. "beaten": the goal discovery judged it nearer the goal
    than when it entered the buffer, the rung it climbed over (none for a seeded goal: no
    push). It does not change when the ranking reorders the top of the ladder. Measured at
    S = 8 (benchmarks/README.md): drawer-open 0.00, 0.73, 0.00 (first 0.9 at 50k on seed 1)
    where "replaced" reads 0.00, 0.87, 0.00; window-open 1.00, 0.00, 1.00 where it reads
    1.00, 0.00, 0.87 and the cpu preset 0.07, 0.87, 1.00."""
    latent_dim: int = 16
    """Width of the VAE latent (paper: 16)."""
    vae_lr: float = 1e-4
    vae_beta: float = 0.1
    """Weight of the KL term (beta-VAE)."""
    vae_batch_size: int = 128
    """Frames per VAE gradient step (paper: 128)."""
    vae_update_every: int = 1
    """Env steps per VAE gradient step (paper: 1)."""
    relabel_batch_size: int = 2048
    """Frames encoded at once when the replay is relabelled."""


@dataclass
class LearnedRewardConfig:
    """Settings every method with a learned (image-based) reward shares."""

    frame_capacity: int = 200_000
    """Transitions kept (with their frames) by image-reward methods."""
    terminal_rule: Literal["fixed-length", "absorbing"] = "fixed-length"
    """Learned rewards are never negative, so a true terminal would forfeit all later reward.
    fixed-length: the episode runs to its time limit through the terminal (as the VLM-reward
    peers run such tasks); absorbing: the terminal is an absorbing state that keeps paying the
    reward it was reached with."""


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    method: str = "goalladder"
    """Reward source (`goalladder train --method list`): goalladder, greedy (no ELO), oracle
    (ground-truth reward), rl-vlm-f, vlm-rm, roboclip, fixed-goal, or an ablation preset."""
    preset: Preset = "cpu"
    """debug (seconds), cpu (learns on two cores) or paper (the paper's settings)."""
    instruction: str | None = None
    """Language instruction; None: the task's default from the paper."""
    steps: int = 50_000
    """Environment steps in total."""
    seed: int = 0
    """Seed of the environment, the networks and the judge."""
    run_dir: Path | None = None
    """Run directory; None: runs/<env>/<method>/seed<k>."""
    fresh: bool = False
    """Start over even if the run directory holds a checkpoint."""
    seed_steps: int = 1000
    """Steps of uniformly random actions before learning starts."""
    pretrain_steps: int = 0
    """PEBBLE's unsupervised state-entropy pre-training steps after the seed steps (the
    cpu and paper presets: 9000 on Metaworld, as the paper)."""
    exploration_bonus: float = 0.0
    """Beyond the paper (0: none): after the pre-training, this times the state-entropy reward
    is added to every sampled reward, so exploration goes on while the learned reward has
    nothing to point at. Drawer-open seed 0 (pixels consensus of 5, exponent 5), 0.05: the
    drawer >2 cm open in 126 frames over 48k steps against 40 over 25k without; success 0."""
    exploration_bonus_until: int = 0
    """Beyond the paper (0: constant): the step by which the bonus falls linearly to zero from
    the end of the pre-training. Per-dimension bonus 0.05, 60k, seed 0: 0.0 at every
    evaluation after the pre-training on drawer-open and window-open (kept: 0.07, 0.00)."""
    exploration_bonus_scale: Literal["novelty", "reward"] = "novelty"
    """Beyond the paper: the bonus's unit. novelty: the k-NN distance over its running std,
    whose size differs between tasks 100-fold; reward: the batch's mean reward magnitude (0.25
    pays a quarter of the learned reward). Window-open seed 0 at 0.25, to 75k: it paid
    0.008-0.030, the window moved in 1 of 129 episodes, success 0.0 (notes/exploration.md)."""
    pretrain_knn: int = 5
    """k of the k-nearest-neighbour state entropy."""
    entropy_scale: Literal["raw", "per-dimension"] = "raw"
    """Distances of the state entropy (pre-training and --exploration-bonus): raw (PEBBLE) or
    per-dimension, each state dimension divided by its spread over the stored states (beyond
    the paper, rl/pretrain.py): the task's object, which random motion barely moves, then
    counts as much as the hand. Measured by benchmarks/exploration_reach.py (2-3 seeds): the
    pre-training moved the drawer and the button more often, the window and the puck less
    often; a drawer-open run (seed 0, 50k) reached a half-open drawer but no success."""
    eval_every: int = 5000
    """Env steps between evaluations (deterministic policy, ground-truth success)."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    eval_video: bool = True
    """Record each evaluation's first episode as a GIF in TensorBoard (eval/rollout). Cost,
    measured: a 5-episode drawer-close evaluation takes 3.6 s with it, 1.3 s without
    (CartPole 0.09 / 0.05 s): about 1% of a cpu-preset Metaworld run, evaluated every 5k."""
    checkpoint_every: int = 5000
    """Env steps between checkpoints (one is also written at exit)."""
    log_every: int = 1000
    """Env steps between lines of metrics.jsonl."""
    replay_capacity: int | None = None
    """None: all steps for the oracle, reward.frame_capacity for image rewards."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """auto: CUDA when available."""
    torch_threads: int | None = None
    """Torch CPU threads; None: torch's default."""
    wandb: bool = False
    """Mirror the log lines to Weights & Biases (needs wandb; WANDB_MODE=offline works
    without an account); TensorBoard and metrics.jsonl are always written. A logging
    option, no learning figure: tests/test_train.py checks the offline mirror holds the
    same lines and that a resumed run continues the same W&B run."""
    wandb_project: str = "goalladder"
    """The W&B project the run is logged to (with --wandb). A logging option, no learning
    figure: it names where the lines go (tests/test_train.py runs the offline mirror)."""
    progress_bar: bool = True
    """Show a progress bar (steps/s, evaluation success, queries, ETA) on stderr."""
    overlap_render: bool | None = None
    """Render frames on a worker thread during the SAC update; None: with CUDA only."""
    sac: SACConfig = field(default_factory=SACConfig)
    reward: LearnedRewardConfig = field(default_factory=LearnedRewardConfig)
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    # Each method's own settings (methods.py says which method reads which).
    goalladder: GoalLadderConfig = field(default_factory=GoalLadderConfig)
    rl_vlm_f: RLVLMFConfig = field(default_factory=RLVLMFConfig)
    vlm_rm: VLMRMConfig = field(default_factory=VLMRMConfig)
    roboclip: RoboCLIPConfig = field(default_factory=RoboCLIPConfig)
    fixed_goal: FixedGoalConfig = field(default_factory=FixedGoalConfig)

    def default_run_dir(self) -> Path:
        return Path("runs") / self.env.name / self.method / f"seed{self.seed}"

    @property
    def reward_starts(self) -> int:
        """The first step whose updates use the reward: after the seed and pre-training steps."""
        return self.seed_steps + self.pretrain_steps


def suite_of(env_name: str) -> Literal["gym", "metaworld"]:
    return "gym" if env_name in GYM_TASKS else "metaworld"


def from_jsonable(cls: type[T], data: dict[str, Any]) -> T:
    """A config dataclass back from its JSON form (config.json); unknown keys (fields since
    removed) are ignored, missing ones keep their defaults."""
    kwargs: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        if f.name not in data:
            continue
        value = data[f.name]
        factory = f.default_factory
        if factory is not MISSING and is_dataclass(factory) and isinstance(value, dict):
            value = from_jsonable(factory, value)
        elif isinstance(value, str) and "Path" in str(f.type):
            value = Path(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def read_run_config(run_dir: Path) -> tuple[TrainConfig, dict[str, Any]]:
    """A run directory's config.json as a TrainConfig, with the stored JSON (which says what
    an older run lacks). A file that is not a run's config raises ConfigError with one line."""
    path = run_dir / "config.json"
    try:
        stored = json.loads(path.read_text())
        if not isinstance(stored, dict) or not {"env", "method", "sac"} <= set(stored):
            raise ValueError("no env, method and sac settings")
        return from_jsonable(TrainConfig, stored), stored
    except FileNotFoundError:
        raise ConfigError(f"{run_dir} holds no config.json") from None
    except (OSError, ValueError, TypeError, AttributeError) as error:
        raise ConfigError(f"{path} is not a GoalLadder run's config ({error})") from None


def preset_config(env_name: str, method: str = "goalladder", preset: Preset = "cpu") -> TrainConfig:
    """The defaults of a preset for an environment's suite (the method's own adjustments,
    e.g. an ablation's buffer size, are applied by methods.configure)."""
    gym = suite_of(env_name) == "gym"
    # PEBBLE's table: CartPole column for the Gym tasks, Metaworld column otherwise.
    paper_sac = (
        SACConfig(hidden_dim=1024, hidden_depth=2, actor_lr=5e-4, critic_lr=5e-4, batch_size=1024)
        if gym
        else SACConfig(
            hidden_dim=256, hidden_depth=3, actor_lr=3e-4, critic_lr=3e-4, batch_size=512
        )
    )
    paper_method = GoalLadderConfig(
        feedback_every=2000 if gym else 500, queries_per_feedback=5, target_update_every=5000
    )
    cfg = TrainConfig(
        env=EnvConfig(name=env_name),
        method=method,
        preset=preset,
        sac=paper_sac,
        goalladder=paper_method,
    )
    if preset == "paper":
        cfg.steps = 500_000 if gym else 1_000_000
        cfg.env.frame_size = 256
        cfg.pretrain_steps = 1000 if gym else 9000
        cfg.eval_every = 10_000
        cfg.eval_episodes = 10
        cfg.checkpoint_every = 20_000
        return cfg
    if preset == "cpu":
        # Smaller networks and batches that still learn on two cores; the VAE at 64 px with a
        # lighter schedule (batch 32 every 8 steps: at the paper's batch 128 every step it
        # would take ~90% of a CPU step).
        cfg.sac = replace(paper_sac, hidden_dim=256, hidden_depth=2 if gym else 3, batch_size=256)
        cfg.env.frame_size = 64
        cfg.goalladder.vae_batch_size = 32
        cfg.goalladder.vae_update_every = 8
        cfg.steps = {"cartpole": 30_000, "mountaincar": 100_000}.get(env_name, 300_000)
        if not gym:
            # PEBBLE's state-entropy pre-training, as the paper runs Metaworld: on
            # drawer-close it was the one change that made a learned success hold for
            # several evaluations (benchmarks/notes/metaworld-runs.md).
            cfg.pretrain_steps = 9000
            # Beyond the paper: closeness on the frame's pixels averaged over 16x16 cells,
            # each cell weighted by the judge's own answers, as a rank over the replay. The
            # 64 px VAE latent sees the arm more than the object; on the 12 task-seeds run
            # to 100k with both this is better on 6, equal on 5 and worse on 1, mean final
            # 0.52 against 0.27 (benchmarks/README.md). The paper preset keeps the VAE.
            cfg.goalladder = replace(
                cfg.goalladder,
                reward_encoder="pixels",
                pixel_cells=16,
                metric_from_answers=True,
                reward_normalisation="rank",
            )
        cfg.eval_every = 2000 if env_name == "cartpole" else 5000
        cfg.checkpoint_every = 5000
        # From the machine, not fixed: its cores, up to 4 (the preset's small networks).
        # Two runs side by side each keep their speed (threads wait passively; sweeps set
        # cores / workers per run).
        cfg.torch_threads = min(4, usable_cores())
        return cfg
    # debug: seconds, for trying the command line and for tests.
    cfg.sac = replace(paper_sac, hidden_dim=64, hidden_depth=2, batch_size=64)
    cfg.env.frame_size = 32
    cfg.steps = 600
    cfg.seed_steps = 100
    cfg.eval_every = 300
    cfg.eval_episodes = 2
    cfg.checkpoint_every = 200
    cfg.log_every = 100
    cfg.goalladder = replace(
        cfg.goalladder,
        feedback_every=100,
        queries_per_feedback=3,
        target_update_every=200,
        vae_batch_size=16,
        vae_update_every=2,
    )
    cfg.reward.frame_capacity = 10_000
    cfg.torch_threads = 1
    return cfg

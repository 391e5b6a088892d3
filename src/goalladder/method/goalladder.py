"""GoalLadder as a reward source (paper section 3.2, Algorithm 1).

Every K env steps: M frames of the latest episode are each compared with the top-rated goal
(discovery; a win enters the buffer at the mean rating), then M pairs of candidates are
compared and their ELO ratings updated (ranking). Every L steps: the lowest-rated candidates
are pruned, the frozen reward encoder is refreshed from the VAE that trains online on the
agent's frames, the top-rated goal becomes the target, and every stored transition is
relabelled with the closeness of its frame's latent to the target's. Between relabels a new
transition is rewarded with the same encoder and normalisation.

Queries go through a :class:`JudgePool`; their answers are applied when they arrive, so a
slow VLM never stalls the loop.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from goalladder.config import GoalLadderConfig
from goalladder.judges.base import Observation
from goalladder.judges.pool import JudgePool
from goalladder.method.answer_metric import MIN_PAIRS, AnswerLog, without_target
from goalladder.method.discovery_picks import pick_episode_rows
from goalladder.method.feedback import FeedbackSession
from goalladder.method.goal_buffer import Candidate, GoalBuffer
from goalladder.method.goal_metric import GoalMetric, PixelFeatures
from goalladder.method.latent_reward import LatentReward
from goalladder.method.observers import TargetObserver, TargetUpdate
from goalladder.method.vae import ConvVAE, FrameBatch, VAETrainer, encode_mean
from goalladder.reward_source import Parts
from goalladder.rl.replay import ReplayBuffer

TARGET_KEYS = ("frame", "progress", "rating", "step_found")  # the target in a checkpoint, by uid


def build_goalladder(parts: Parts, *, greedy: bool) -> GoalLadderReward:
    """GoalLadder (or its no-ELO ablation) with the run's judge, diagnostics and pictures."""
    from goalladder.method.diagnostics import GoalPictures, RelabelDiagnostics

    return GoalLadderReward(
        parts.cfg.goalladder,
        frame_size=parts.frame_size,
        instruction=parts.instruction,
        pool=parts.judge_pool(),
        device=parts.device,
        seed=parts.seed,
        greedy=greedy,
        observers=[RelabelDiagnostics(), GoalPictures(parts.run_dir / "goals")],
    )


class GoalLadderReward:
    needs_frames = True
    learned = True

    def __init__(
        self,
        cfg: GoalLadderConfig,
        *,
        frame_size: int,
        instruction: str,
        pool: JudgePool | None,
        device: torch.device,
        seed: int,
        greedy: bool = False,
        observers: list[TargetObserver] | None = None,
        fixed_goals: Sequence[Observation] = (),
    ) -> None:
        """``fixed_goals`` (with no pool): the goals are given and never change, and no judge
        is asked (the fixed-goal diagnostic); otherwise the goals come from the pool's judge."""
        self.cfg = cfg
        self.pool = pool
        self.device = device
        self.observers = observers or []
        self.rng = np.random.default_rng(seed + 7)
        # Features closeness is measured in: the VAE's latents (kept per transition and
        # re-encoded at each refresh), a pretrained encoder's (kept; they never change) or
        # the stored frames' pixels.
        self.vae: VAETrainer | None = None
        self.encoder: ConvVAE | None = None
        self.pretrained: Any = None
        if cfg.reward_encoder == "vae":
            vae = ConvVAE(frame_size=frame_size, latent_dim=cfg.latent_dim)
            self.vae = VAETrainer(vae, lr=cfg.vae_lr, beta=cfg.vae_beta, device=str(device))
            self.encoder = self.vae.make_frozen_copy()
            self.latent_dim = cfg.latent_dim
        elif cfg.reward_encoder == "clip" or cfg.reward_encoder == "dinov2":
            from goalladder.models.encoders import frame_encoder_weights, load_frame_encoder

            weights = frame_encoder_weights(cfg.reward_encoder, cfg.encoder_weights)
            self.pretrained = load_frame_encoder(cfg.reward_encoder, weights, device)
            self.latent_dim = int(self.pretrained.feature_dim)
        else:
            self.latent_dim = 0
        self._pixels = PixelFeatures(device, cfg.pixel_cells)
        self.metric = GoalMetric(cfg.target_goals)
        self.goals = GoalBuffer(
            capacity=cfg.buffer_capacity,
            initial_rating=cfg.initial_rating,
            greedy=greedy,
            pair_selection=cfg.pair_selection,
            seed=seed,
            elo_scale=cfg.elo_scale,
            elo_step=cfg.elo_step,
            no_decision_as_draw=cfg.no_decision_as_draw,
            entry_rating=cfg.entry_rating,
        )
        self.answers = AnswerLog() if cfg.metric_from_answers else None
        self.feedback = (
            None
            if pool is None
            else FeedbackSession(
                self.goals, pool, instruction, cfg.queries_per_feedback, self.answers
            )
        )
        for goal in fixed_goals:
            self.goals.add(goal.frame, goal.progress, step=0)
        self.closeness = LatentReward(
            gamma=cfg.reward_gamma, normalisation=cfg.reward_normalisation
        )
        self.target: Candidate | None = None
        self.rung_below: np.ndarray | None = None  # what the target is pushed away from
        self.latest_episode: np.ndarray | None = None
        self.relabels = 0
        self._last_vae: dict[str, torch.Tensor] = {}
        self._told_budget_spent = False
        self._answer_fit: dict[str, float] = {}

    def features(self, frames: FrameBatch, encoder: ConvVAE | None = None) -> torch.Tensor:
        """What closeness is measured in: latents through ``encoder`` (default: the reward
        encoder), a pretrained encoder's features, or pixels."""
        encoder = encoder if encoder is not None else self.encoder
        if encoder is not None:
            return encode_mean(encoder, frames, batch_size=self.cfg.relabel_batch_size)
        if self.pretrained is not None:
            return self.pretrained.encode_images(np.asarray(frames)).to(self.device)
        return self._pixels(frames)

    # -- per transition ---------------------------------------------------------------------
    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        assert frame is not None, "GoalLadder needs a frame per transition"
        features = self.features(frame[None])
        latent = features[0].cpu().numpy() if self.latent_dim else None
        if not self.metric.fitted:
            return 0.0, latent  # no target yet: nothing to reward
        return float(self.closeness(self.metric.distances(features))[0]), latent

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        self.latest_episode = indices
        if len(self.goals) == 0 and self.feedback is not None:
            # Algorithm 1: the candidate buffer starts with random observations.
            picks = self.rng.choice(
                indices, size=min(len(indices), self.cfg.queries_per_feedback), replace=False
            )
            frames = [np.array(replay.frames[int(i)]) for i in picks]  # type: ignore[index]
            self.goals.seed_with(frames, [float(replay.progress[i]) for i in picks], step=0)

    # -- periodic work (Algorithm 1) ----------------------------------------------------------
    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        cfg, timings = self.cfg, {}
        if self.feedback is not None:
            start = time.perf_counter()
            self.feedback.apply_answers(step)
            # Every K steps: discovery of M frames of the latest episode, then M ranking pairs.
            ready = self.latest_episode is not None and len(self.goals) > 0
            if step % cfg.feedback_every == 0 and ready:
                self.feedback.run(self._recent_observations(replay), step)
            timings["judge"] = time.perf_counter() - start
            self._tell_once_if_budget_spent(step)

        # The VAE trains online on the agent's frames (unless it is frozen, or not used).
        trains_vae = self.vae is not None and self._refreshes_encoder(step)
        if trains_vae and step % cfg.vae_update_every == 0 and len(replay) >= cfg.vae_batch_size:
            start = time.perf_counter()
            picks = np.sort(self.rng.integers(0, len(replay), cfg.vae_batch_size))
            self._last_vae = self.vae.train_step(replay.frames[picks])  # type: ignore[union-attr,index]
            timings["vae"] = time.perf_counter() - start

        # Every L steps: prune, refresh the encoder, new target, relabel the replay.
        if step % cfg.target_update_every == 0 and len(self.goals):
            start = time.perf_counter()
            self.update_target(step, replay)
            timings["relabel"] = time.perf_counter() - start
        return timings

    def _recent_observations(self, replay: ReplayBuffer) -> list[Observation]:
        assert self.latest_episode is not None and replay.frames is not None
        rule, count = self.cfg.discovery_picks, self.cfg.queries_per_feedback
        picks = pick_episode_rows(rule, self.latest_episode, replay.frames, count, self.rng)
        return [
            Observation(frame=np.array(replay.frames[int(i)]), progress=float(replay.progress[i]))
            for i in picks
        ]

    def _tell_once_if_budget_spent(self, step: int) -> None:
        if self.pool is not None and self.pool.budget_exhausted and not self._told_budget_spent:
            self._told_budget_spent = True
            tqdm.write(
                f"goalladder: the judge's budget is spent at step {step:,}: no more "
                "queries; training goes on with the goal buffer as it stands",
                file=sys.stderr,
            )

    def _refreshes_encoder(self, step: int) -> bool:
        frozen_after = self.cfg.encoder_frozen_after
        return frozen_after is None or step <= frozen_after

    def update_target(self, step: int, replay: ReplayBuffer) -> None:
        """Prune, refresh the reward encoder, take the top goal as target, relabel everything."""
        self.goals.prune(step=step)
        previous_target = self.target
        self.target = self.goals.top
        if self.cfg.target_rung == "beaten":
            self.rung_below = self.feedback.beaten.get(self.target.uid) if self.feedback else None
        elif previous_target is not None and previous_target.uid != self.target.uid:
            self.rung_below = previous_target.frame
        others = [c for c in self.goals.ranked() if c is not self.target]
        goal_frames = np.stack([c.frame for c in [self.target, *others][: self.cfg.target_goals]])
        assert replay.frames is not None
        sample = np.sort(self.rng.choice(len(replay), min(len(replay), 2000), replace=False))
        # The stored latents are the previous encoder's: observers may compare the target
        # seen through it with the refreshed one (how much the refresh alone reorders).
        previous_view, stored_latents = None, None
        if self.vae is not None and replay.latents is not None:
            stored_latents = replay.latents[: len(replay)].copy()
            previous_view = GoalMetric(self.cfg.target_goals)
            self._fit_metric(previous_view, goal_frames, torch.from_numpy(stored_latents[sample]))
            self._weigh_by_answers(previous_view)  # its figures are the refreshed view's below
            if self._refreshes_encoder(step):
                self.encoder = self.vae.make_frozen_copy()
        self._fit_metric(self.metric, goal_frames, self._stored_features(replay, sample))
        self._answer_fit = self._weigh_by_answers(self.metric) or self._answer_fit
        rewards_before = replay.reward[: len(replay), 0].copy()
        start = time.perf_counter()
        distances = self.relabel(replay)
        update = TargetUpdate(
            step=step,
            ranked=self.goals.ranked(),
            rating_history=self.goals.history(),
            target=self.target,
            previous_target=previous_target,
            rewards_before=rewards_before,
            rewards=replay.reward[: len(replay), 0],
            progress=replay.progress[: len(replay)],
            distances=distances,
            previous_view=previous_view,
            stored_latents=stored_latents,
            relabel_s=time.perf_counter() - start,
        )
        for observer in self.observers:
            observer.on_target_update(update)

    def _fit_metric(
        self, metric: GoalMetric, goal_frames: np.ndarray, sample: torch.Tensor
    ) -> None:
        """``metric`` fitted to the goals and a replay ``sample``, pushed past the rung below."""
        metric.fit(self.features(goal_frames), sample)
        share = self.cfg.target_extrapolation
        if share > 0 and self.rung_below is not None:
            metric.push_past(self.features(self.rung_below[None])[0], share)

    def _weigh_by_answers(self, metric: GoalMetric) -> dict[str, float]:
        """With the answer metric and enough decided comparisons: ``metric`` takes the weights
        they bear out, in the features of the reward encoder as it stands; returns how well
        the weights explain the answers (empty: not refitted)."""
        if self.answers is None or self.target is None or len(self.answers) < MIN_PAIRS:
            return {}
        winners, losers = without_target(*self.answers.frames(), self.target.frame)
        if len(winners) < MIN_PAIRS:
            return {}
        winner_features, loser_features = self.features(winners), self.features(losers)
        equal = metric.distances(loser_features) > metric.distances(winner_features)
        metric.weigh_by_answers(winner_features, loser_features)
        learned = metric.distances(loser_features) > metric.distances(winner_features)
        assert metric.weights is not None
        return {  # how often the target is nearer each answer's winner
            "answers/pairs": float(len(winners)),
            "answers/agree_before": float(equal.float().mean()),
            "answers/agree": float(learned.float().mean()),
            "answers/weight_max": float(metric.weights.max()),
        }

    def _stored_features(self, replay: ReplayBuffer, rows: np.ndarray | slice) -> torch.Tensor:
        """Features of stored transitions: a pretrained encoder's are kept in the replay (they
        never change); the VAE's are re-encoded from the frames (its latents go stale)."""
        if self.pretrained is not None and replay.latents is not None:
            return torch.from_numpy(replay.latents[rows]).to(self.device)
        assert replay.frames is not None
        return self.features(replay.frames[rows])

    @torch.inference_mode()
    def relabel(self, replay: ReplayBuffer) -> torch.Tensor:
        """Re-encode every stored frame and rewrite every reward, wrapped buffer included;
        returns the distances to the target (n,)."""
        assert self.metric.fitted
        n = len(replay)
        chunk = self.cfg.relabel_batch_size
        distances = torch.empty(n, device=self.device)
        for lo in range(0, n, chunk):
            hi = min(lo + chunk, n)
            features = self._stored_features(replay, slice(lo, hi))
            if self.vae is not None and replay.latents is not None:
                replay.latents[lo:hi] = features.cpu().numpy()
            distances[lo:hi] = self.metric.distances(features)
        self.closeness.fit(distances)
        replay.set_rewards(self.closeness(distances).cpu().numpy())
        self.relabels += 1
        return distances

    # -- reporting and checkpoints ------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.pool is not None:
            out.update(self.pool.metrics())
            out["goals/admitted"] = float(self.feedback.admitted)  # type: ignore[union-attr]
        if len(self.goals):
            top = self.goals.top
            out.update(
                {
                    "goals/top_progress": top.progress,
                    "goals/top_rating": top.rating,
                    "goals/size": float(len(self.goals)),
                }
            )
        if self.target is not None:
            out["goals/target_progress"] = self.target.progress
        out.update({f"vae/{k}": float(v) for k, v in self._last_vae.items()})
        out.update(self._answer_fit)
        for observer in self.observers:
            out.update(observer.metrics())
        return out

    def state_dict(self) -> dict[str, Any]:
        return {  # the pool keeps the answers in flight, to be taken at their step
            "goals": self.goals.state_dict(),
            "vae": None if self.vae is None else self.vae.state_dict(),
            "encoder": None if self.encoder is None else self.encoder.state_dict(),
            "metric": self.metric.state_dict(),
            "answers": None if self.answers is None else self.answers.state_dict(),
            "answer_fit": self._answer_fit,  # as logged
            "closeness": self.closeness.state_dict(),
            "target_uid": None if self.target is None else self.target.uid,
            "target": None
            if (t := self.target) is None
            else {k: getattr(t, k) for k in TARGET_KEYS},
            "rung_below": self.rung_below,
            "latest_episode": self.latest_episode,
            "pool": None if self.pool is None else self.pool.state_dict(),
            "rng": self.rng.bit_generator.state,
            "feedback": None if self.feedback is None else self.feedback.state_dict(),
            "relabels": self.relabels,
            "last_vae": {k: float(v) for k, v in self._last_vae.items()},  # as logged
            "observers": {type(o).__name__: o.state_dict() for o in self.observers},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.goals.load_state_dict(state["goals"])
        if self.vae is not None and self.encoder is not None:
            self.vae.load_state_dict(state["vae"])
            self.encoder.load_state_dict(state["encoder"])
        self.metric.load_state_dict(state["metric"])
        if self.answers is not None and state.get("answers") is not None:
            self.answers.load_state_dict(state["answers"])
        self._answer_fit = dict(state.get("answer_fit", {}))
        self.closeness.load_state_dict(state["closeness"])
        if state["target"] is not None:
            self.target = Candidate(**state["target"], uid=state["target_uid"])
        self.rung_below = state.get("rung_below")  # absent from older checkpoints
        self.latest_episode = state["latest_episode"]
        self._last_vae = {k: torch.tensor(v) for k, v in state.get("last_vae", {}).items()}
        if self.pool is not None:
            self.pool.load_state_dict(state["pool"])
        if self.feedback is not None:
            session = state.get("feedback") or {"admitted": state.get("admitted", 0)}
            self.feedback.load_state_dict(session)
        self.rng.bit_generator.state = state["rng"]
        self.relabels = int(state["relabels"])
        saved = dict(state.get("observers", {}))
        if "target_history" in state:  # checkpoints from before observers kept their state
            saved.setdefault("GoalPictures", {"target_history": state["target_history"]})
        for observer in self.observers:
            if type(observer).__name__ in saved:
                observer.load_state_dict(saved[type(observer).__name__])

    def finish(self) -> None:
        if self.pool is not None:
            self.pool.count_arrived()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()

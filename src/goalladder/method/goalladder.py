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
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tqdm import tqdm

from goalladder.config import GoalLadderConfig
from goalladder.judges.base import Observation, Query
from goalladder.judges.pool import JudgePool
from goalladder.method.goal_buffer import Candidate, GoalBuffer
from goalladder.method.goal_metric import GoalMetric, PixelFeatures
from goalladder.method.latent_reward import LatentReward
from goalladder.method.vae import ConvVAE, FrameBatch, VAETrainer, encode_mean
from goalladder.report.plots import (
    save_goal_buffer_picture,
    save_rating_plot,
    save_target_strip,
)
from goalladder.rl.replay import ReplayBuffer

DISCOVERY, RANKING = "discovery", "ranking"


def rank_correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman's correlation of two equally long vectors (ties broken by position); NaN if
    either is constant."""
    if len(a) < 2 or bool(a.min() == a.max()) or bool(b.min() == b.max()):
        return float("nan")
    ranks = []
    for x in (a.flatten().cpu(), b.flatten().cpu()):
        rank = torch.empty(len(x), dtype=torch.float64)
        rank[x.argsort()] = torch.arange(len(x), dtype=torch.float64)
        ranks.append(rank - rank.mean())
    ra, rb = ranks
    return float((ra * rb).sum() / (ra.norm() * rb.norm()).clamp_min(1e-12))


class GoalLadderReward:
    needs_frames = True
    learned = True

    def __init__(
        self,
        cfg: GoalLadderConfig,
        *,
        frame_size: int,
        instruction: str,
        pool: JudgePool,
        device: torch.device,
        seed: int,
        picture_dir: Path | None,
    ) -> None:
        self.cfg = cfg
        self.instruction = instruction
        self.pool = pool
        self.device = device
        self.picture_dir = picture_dir
        self.rng = np.random.default_rng(seed + 7)
        # The VAE's latents are kept per transition (re-encoded at each refresh); pixels are
        # the stored frames themselves.
        self.vae: VAETrainer | None = None
        self.encoder: ConvVAE | None = None
        if cfg.reward_encoder == "vae":
            vae = ConvVAE(frame_size=frame_size, latent_dim=cfg.latent_dim)
            self.vae = VAETrainer(vae, lr=cfg.vae_lr, beta=cfg.vae_beta, device=str(device))
            self.encoder = self.vae.make_frozen_copy()
        self.latent_dim = cfg.latent_dim if self.vae is not None else 0
        self._pixels = PixelFeatures(device)
        self.metric = GoalMetric(cfg.target_goals)
        self.goals = GoalBuffer(
            capacity=cfg.buffer_capacity,
            initial_rating=cfg.initial_rating,
            greedy=cfg.greedy,
            pair_selection=cfg.pair_selection,
            seed=seed,
            elo_scale=cfg.elo_scale,
            elo_step=cfg.elo_step,
            no_decision_as_draw=cfg.no_decision_as_draw,
        )
        self.closeness = LatentReward(
            gamma=cfg.reward_gamma, normalisation=cfg.reward_normalisation
        )
        self.target: Candidate | None = None
        self.latest_episode: np.ndarray | None = None
        self.target_history: list[tuple[int, np.ndarray, float]] = []  # for the strip picture
        self.admitted = 0
        self.relabels = 0
        self._last_vae: dict[str, torch.Tensor] = {}
        self._last_relabel: dict[str, float] = {}
        self._told_budget_spent = False

    def features(self, frames: FrameBatch, encoder: ConvVAE | None = None) -> torch.Tensor:
        """What closeness is measured in: latents through ``encoder`` (default: the reward
        encoder), or pixels."""
        encoder = encoder if encoder is not None else self.encoder
        if encoder is None:
            return self._pixels(frames)
        return encode_mean(encoder, frames, batch_size=self.cfg.relabel_batch_size)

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
        if len(self.goals) == 0:
            # Algorithm 1: the candidate buffer starts with random observations.
            picks = self.rng.choice(
                indices, size=min(len(indices), self.cfg.queries_per_feedback), replace=False
            )
            frames = [np.array(replay.frames[int(i)]) for i in picks]  # type: ignore[index]
            self.goals.seed_with(frames, [float(replay.progress[i]) for i in picks], step=0)

    # -- periodic work ------------------------------------------------------------------------
    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        timings: dict[str, float] = {}
        start = time.perf_counter()
        self._apply_answers(step)
        cfg = self.cfg
        if step % cfg.feedback_every == 0 and self.latest_episode is not None and len(self.goals):
            self._discover(replay, step)
            self._rank()  # with an inline judge the newcomers are already in the buffer
            self._apply_answers(step)
        timings["judge"] = time.perf_counter() - start
        if self.pool.budget_exhausted and not self._told_budget_spent:
            self._told_budget_spent = True
            tqdm.write(
                f"goalladder: the judge's budget is spent at step {step:,}: no more "
                "queries; training goes on with the goal buffer as it stands",
                file=sys.stderr,
            )

        # A frozen encoder (or pixels) would not use the VAE.
        trains_vae = self.vae is not None and self._refreshes_encoder(step)
        if trains_vae and step % cfg.vae_update_every == 0 and len(replay) >= cfg.vae_batch_size:
            start = time.perf_counter()
            picks = np.sort(self.rng.integers(0, len(replay), cfg.vae_batch_size))
            self._last_vae = self.vae.train_step(replay.frames[picks])  # type: ignore[union-attr,index]
            timings["vae"] = time.perf_counter() - start

        if step % cfg.target_update_every == 0 and len(self.goals):
            start = time.perf_counter()
            self.update_target(step, replay)
            timings["relabel"] = time.perf_counter() - start
        return timings

    def _discover(self, replay: ReplayBuffer, step: int) -> None:
        assert self.latest_episode is not None and replay.frames is not None
        picks = self.rng.choice(self.latest_episode, size=self.cfg.queries_per_feedback)
        for index in picks:
            frame = np.array(replay.frames[int(index)])
            seen = Observation(frame=frame, progress=float(replay.progress[index]))
            # Against the top goal as it stands now: in greedy mode the previous answer may
            # already have replaced it (answers of an inline judge are applied at once).
            top = self.goals.top.observation()
            self.pool.submit(
                Query(first=top, second=seen, instruction=self.instruction), tag=(DISCOVERY,)
            )
            self._apply_answers(step)

    def _rank(self) -> None:
        for a, b in self.goals.sample_pairs(self.cfg.queries_per_feedback):
            query = Query(
                first=a.observation(), second=b.observation(), instruction=self.instruction
            )
            self.pool.submit(query, tag=(RANKING, a.uid, b.uid))

    def _apply_answers(self, step: int) -> None:
        for tag, query, answer in self.pool.poll():
            kind, *uids = cast(tuple, tag)
            if kind == DISCOVERY:
                seen = query.second
                added = self.goals.discovery_outcome(
                    seen.frame, seen.progress, step, answer.verdict
                )
                self.admitted += added is not None
            else:
                # A no-op for a candidate pruned while its comparison was in flight.
                self.goals.apply_ranking(uids[0], uids[1], answer.verdict, step=step)

    def _refreshes_encoder(self, step: int) -> bool:
        frozen_after = self.cfg.encoder_frozen_after
        return frozen_after is None or step <= frozen_after

    def update_target(self, step: int, replay: ReplayBuffer) -> None:
        """Prune, refresh the reward encoder, take the top goal as target, relabel everything."""
        self.goals.prune(step=step)
        previous_target = self.target
        self.target = self._next_target()
        others = [c for c in self.goals.ranked() if c is not self.target]
        goal_frames = np.stack([c.frame for c in [self.target, *others][: self.cfg.target_goals]])
        assert replay.frames is not None
        sample = np.sort(self.rng.choice(len(replay), min(len(replay), 2000), replace=False))
        # The stored latents are the previous encoder's: the target seen through it says how
        # much the refresh alone reorders the frames by closeness.
        previous_view = None
        if self.vae is not None and replay.latents is not None:
            previous_view = GoalMetric(self.cfg.target_goals)
            previous_view.fit(self.features(goal_frames), torch.from_numpy(replay.latents[sample]))
            if self._refreshes_encoder(step):
                self.encoder = self.vae.make_frozen_copy()
        self.metric.fit(self.features(goal_frames), self.features(replay.frames[sample]))
        self.relabel(replay, previous_view)
        self._last_relabel["goals/target_changed"] = float(
            previous_target is not None and previous_target.uid != self.target.uid
        )
        self.target_history.append((step, self.target.frame, self.target.progress))
        if self.picture_dir is not None:
            save_goal_buffer_picture(self.goals.ranked(), self.picture_dir, step, self.target.uid)
            save_rating_plot(self.goals.history(), self.picture_dir / "ratings.png")
            save_target_strip(self.target_history, self.picture_dir / "targets.png")

    def _next_target(self) -> Candidate:
        """The top goal, unless the current target is still held and rated within the margin."""
        top = self.goals.top
        current = None if self.target is None else self.goals.get(self.target.uid)
        if current is not None and top.rating - current.rating < self.cfg.target_switch_margin:
            return current
        return top

    @torch.inference_mode()
    def relabel(self, replay: ReplayBuffer, previous_view: GoalMetric | None = None) -> None:
        """Re-encode every stored frame and rewrite every reward, wrapped buffer included.

        With ``previous_view`` (the target fitted through the encoder that made the stored
        latents), the relabel also measures how much the new encoder reorders the frames by
        closeness to the target (``reward/encoder_rank_corr``, 1 = same order).
        """
        assert replay.frames is not None and self.metric.fitted
        n = len(replay)
        previous_rewards = torch.from_numpy(replay.reward[:n, 0].copy())
        previous_distances = (
            None
            if previous_view is None or replay.latents is None
            else previous_view.distances(  # read before they are rewritten
                torch.from_numpy(replay.latents[:n]).to(self.device)
            )
        )
        start = time.perf_counter()  # the diagnostics are left out of the relabel's time
        chunk = self.cfg.relabel_batch_size
        distances = torch.empty(n, device=self.device)
        for lo in range(0, n, chunk):
            hi = min(lo + chunk, n)
            features = self.features(replay.frames[lo:hi])
            if self.latent_dim and replay.latents is not None:
                replay.latents[lo:hi] = features.cpu().numpy()
            distances[lo:hi] = self.metric.distances(features)
        self.closeness.fit(distances)
        rewards = self.closeness(distances).cpu().numpy()
        replay.set_rewards(rewards)
        self.relabels += 1
        elapsed = time.perf_counter() - start
        progress = replay.progress[:n]
        finite = np.isfinite(progress)
        corr = (
            float(np.corrcoef(rewards[finite], progress[finite])[0, 1])
            if finite.sum() > 2 and rewards[finite].std() > 0 and progress[finite].std() > 0
            else float("nan")
        )
        self._last_relabel = {
            "reward/rank_corr_previous": rank_correlation(
                previous_rewards, torch.from_numpy(rewards)
            ),
            "reward/mean": float(rewards.mean()),
            "reward/max": float(rewards.max()),
            "reward/progress_corr": corr,
            "reward/relabel_s": elapsed,
            "reward/relabel_frames_per_s": n / max(elapsed, 1e-9),
        }
        if previous_distances is not None:
            self._last_relabel["reward/encoder_rank_corr"] = rank_correlation(
                previous_distances, distances
            )

    # -- reporting and checkpoints ------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        out: dict[str, float] = {f"vlm/{k}": float(v) for k, v in self.pool.stats.items()}
        if len(self.goals):
            top = self.goals.top
            out.update(
                {
                    "goals/top_progress": top.progress,
                    "goals/top_rating": top.rating,
                    "goals/size": float(len(self.goals)),
                }
            )
        out["goals/admitted"] = float(self.admitted)
        if self.target is not None:
            out["goals/target_progress"] = self.target.progress
        out.update({f"vae/{k}": float(v) for k, v in self._last_vae.items()})
        out.update(self._last_relabel)
        return out

    def state_dict(self) -> dict[str, Any]:
        # Queries still in flight are dropped: with the cache on, asking again costs nothing.
        return {
            "goals": self.goals.state_dict(),
            "vae": None if self.vae is None else self.vae.state_dict(),
            "encoder": None if self.encoder is None else self.encoder.state_dict(),
            "metric": self.metric.state_dict(),
            "closeness": self.closeness.state_dict(),
            "target_uid": None if self.target is None else self.target.uid,
            "target": None
            if self.target is None
            else {
                "frame": self.target.frame,
                "progress": self.target.progress,
                "rating": self.target.rating,
                "step_found": self.target.step_found,
            },
            "latest_episode": self.latest_episode,
            "pool": self.pool.state_dict(),
            "rng": self.rng.bit_generator.state,
            "admitted": self.admitted,
            "relabels": self.relabels,
            "target_history": {
                "steps": np.array([t[0] for t in self.target_history], dtype=np.int64),
                "frames": np.stack([t[1] for t in self.target_history])
                if self.target_history
                else np.zeros((0, 1, 1, 3), np.uint8),
                "progress": np.array([t[2] for t in self.target_history], dtype=np.float64),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.goals.load_state_dict(state["goals"])
        if self.vae is not None and self.encoder is not None:
            self.vae.load_state_dict(state["vae"])
            self.encoder.load_state_dict(state["encoder"])
        self.metric.load_state_dict(state["metric"])
        self.closeness.load_state_dict(state["closeness"])
        if state["target"] is not None:
            t = state["target"]
            self.target = Candidate(
                frame=t["frame"],
                rating=t["rating"],
                step_found=t["step_found"],
                progress=t["progress"],
                uid=state["target_uid"],
            )
        self.latest_episode = state["latest_episode"]
        self.pool.load_state_dict(state["pool"])
        self.rng.bit_generator.state = state["rng"]
        self.admitted = int(state["admitted"])
        self.relabels = int(state["relabels"])
        kept = state["target_history"]
        self.target_history = [
            (int(step), frame, float(progress))
            for step, frame, progress in zip(
                kept["steps"], kept["frames"], kept["progress"], strict=True
            )
        ]

    def close(self) -> None:
        self.pool.close()

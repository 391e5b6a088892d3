"""RL-VLM-F: a reward model learned from a judge's preferences over pairs of frames.

As its paper and code define it (shared/reference/anchors.md): a judge, with the same prompt
as GoalLadder's, says which of two frames is closer to the instruction's goal. Each pair is
one random frame from each of two random recent episodes; unsure answers and identical pairs
are dropped. An ensemble of 3 CNNs is trained with the Bradley-Terry cross-entropy on the
labels, and after each reward update every stored transition is relabelled with the
ensemble's mean prediction (tanh, in [-1, 1]); new transitions are scored by the same model.

Queries are asked on GoalLadder's schedule by default (2M pairs every K steps, the reward
model updated every L steps: the same feedback rate, as the GoalLadder paper ran it), or on
RL-VLM-F's own (``--rl-vlm-f.schedule own``: a session of ``own_queries`` pairs, then a
reward update, every ``own_every`` steps). Answers are applied when they arrive, as
GoalLadder's are.
"""

from __future__ import annotations

import time
from collections import deque
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from goalladder.baselines.configs import RLVLMFConfig
from goalladder.judges.base import Observation, Query, Verdict
from goalladder.judges.pool import Result
from goalladder.method.vae import frames_to_input
from goalladder.rl.replay import ReplayBuffer

if TYPE_CHECKING:
    from goalladder.judges.pool import JudgePool
    from goalladder.reward_source import Parts


class FrameRewardCNN(nn.Module):
    """RL-VLM-F's image reward model: kernels 5,3,3,3; channels 16,32,64,128; strides
    3,2,2,2; ReLU; a linear head with tanh. Frames under 64 px are scaled up to 64 first
    (the strides need at least that much)."""

    MIN_INPUT = 64

    def __init__(self, frame_size: int) -> None:
        super().__init__()
        self.input_size = max(frame_size, self.MIN_INPUT)
        layers: list[nn.Module] = []
        channels = 3
        for out, kernel, stride in ((16, 5, 3), (32, 3, 2), (64, 3, 2), (128, 3, 2)):
            layers += [nn.Conv2d(channels, out, kernel, stride), nn.ReLU()]
            channels = out
        self.body = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            width = self.body(torch.zeros(1, 3, self.input_size, self.input_size)).shape[1]
        self.head = nn.Linear(width, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] -> (B,) rewards in [-1, 1]."""
        if x.shape[-1] < self.input_size:
            x = F.interpolate(x, size=self.input_size, mode="bilinear", align_corners=False)
        return torch.tanh(self.head(self.body(x))).squeeze(-1)


def bradley_terry_loss(
    reward_first: torch.Tensor, reward_second: torch.Tensor, second_better: torch.Tensor
) -> torch.Tensor:
    """Cross-entropy of P(second better) = softmax([r1, r2])[1] against the labels."""
    logits = torch.stack([reward_first, reward_second], dim=1)
    return F.cross_entropy(logits, second_better.long())


class RLVLMFReward:
    needs_frames = True
    latent_dim = 0
    learned = True

    def __init__(
        self,
        cfg: RLVLMFConfig,
        *,
        frame_size: int,
        instruction: str,
        pool: JudgePool,
        device: torch.device,
        seed: int,
        session_every: int,
        session_queries: int,
        update_every: int,
        epochs: int,
    ) -> None:
        self.cfg = cfg
        self.instruction = instruction
        self.pool = pool
        self.device = device
        self.session_every, self.session_queries = session_every, session_queries
        self.update_every, self.epochs = update_every, epochs
        self.rng = np.random.default_rng(seed + 11)
        self.models = nn.ModuleList(FrameRewardCNN(frame_size) for _ in range(cfg.ensemble))
        self.models.to(device)
        self.optimizer = torch.optim.Adam(self.models.parameters(), lr=cfg.lr)
        shape = (cfg.label_capacity, frame_size, frame_size, 3)
        self.first = np.zeros(shape, np.uint8)
        self.second = np.zeros(shape, np.uint8)
        self.second_better = np.zeros(cfg.label_capacity, np.int64)
        self.labels = 0  # labels ever kept (the buffer is a ring)
        self.dropped = 0  # unsure answers and identical pairs
        self._asked = 0  # queries submitted by this process, in order
        self.episodes: deque[np.ndarray] = deque(maxlen=cfg.recent_episodes)
        self.trained = False
        self.updates = 0
        self._last: dict[str, float] = {}

    # -- the reward model -------------------------------------------------------------------
    @torch.inference_mode()
    def predict(self, frames: np.ndarray) -> torch.Tensor:
        """The ensemble's mean reward of frames (N, H, W, 3) uint8, in chunks."""
        self.models.eval()
        out = []
        for lo in range(0, len(frames), self.cfg.predict_batch_size):
            x = frames_to_input(frames[lo : lo + self.cfg.predict_batch_size], self.device)
            out.append(torch.stack([m(x) for m in self.models]).mean(dim=0))
        return torch.cat(out) if out else torch.zeros(0, device=self.device)

    def train_reward(self) -> dict[str, float]:
        """``epochs`` passes over the labels, each member on its own shuffle (PEBBLE)."""
        n = min(self.labels, self.cfg.label_capacity)
        self.models.train()
        batch, losses, correct, seen = self.cfg.batch_size, [], 0.0, 0
        for _ in range(self.epochs):
            orders = [self.rng.permutation(n) for _ in self.models]
            for lo in range(0, n, batch):
                loss = torch.zeros((), device=self.device)
                for model, order in zip(self.models, orders, strict=True):
                    rows = np.sort(order[lo : lo + batch])
                    label = torch.from_numpy(self.second_better[rows]).to(self.device)
                    r1 = model(frames_to_input(self.first[rows], self.device))
                    r2 = model(frames_to_input(self.second[rows], self.device))
                    loss = loss + bradley_terry_loss(r1, r2, label)
                    correct += float(((r2 > r1).long() == label).sum().detach())
                    seen += len(rows)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                losses.append(float(loss.detach()) / len(self.models))
        self.trained, self.updates = True, self.updates + 1
        return {"rlvlmf/loss": float(np.mean(losses)), "rlvlmf/train_acc": correct / seen}

    def relabel(self, replay: ReplayBuffer) -> None:
        assert replay.frames is not None
        n = len(replay)
        rewards = torch.empty(n)
        for lo in range(0, n, self.cfg.predict_batch_size):
            hi = min(lo + self.cfg.predict_batch_size, n)
            rewards[lo:hi] = self.predict(replay.frames[lo:hi]).cpu()
        replay.set_rewards(rewards.numpy())

    # -- the trainer's hooks ----------------------------------------------------------------
    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        assert frame is not None, "RL-VLM-F needs a frame per transition"
        if not self.trained:
            return 0.0, None
        return float(self.predict(frame[None])[0]), None

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        self.episodes.append(np.asarray(indices))

    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        timings: dict[str, float] = {}
        start = time.perf_counter()
        deferred = not self.pool.inline
        if step % self.session_every == 0 and len(self.episodes) >= 2:
            # A threaded judge's answers join the labels at fixed steps (the next session,
            # waiting only if late), never as the network delivers them: the run, killed and
            # resumed or not, then trains on the same labels (a checkpoint keeps them untaken).
            self._apply_answers(self.pool.wait_all() if deferred else self.pool.poll())
            self._ask(replay, self.session_queries)
            if not deferred:
                self._apply_answers(self.pool.poll())
        timings["judge"] = time.perf_counter() - start
        if step % self.update_every == 0 and self.labels > 0:
            start = time.perf_counter()
            self._last = self.train_reward()
            timings["reward_train"] = time.perf_counter() - start
            start = time.perf_counter()
            self.relabel(replay)
            timings["relabel"] = time.perf_counter() - start
        return timings

    def _ask(self, replay: ReplayBuffer, pairs: int) -> None:
        assert replay.frames is not None
        for _ in range(pairs):
            a, b = self.rng.choice(len(self.episodes), size=2, replace=False)
            rows = [int(self.rng.choice(self.episodes[e])) for e in (a, b)]
            # Ground-truth progress rides along for the simulated teacher (a VLM sees frames).
            seen = [
                Observation(np.array(replay.frames[i]), float(replay.progress[i])) for i in rows
            ]
            if np.array_equal(seen[0].frame, seen[1].frame):
                self.dropped += 1  # RL-VLM-F drops identical pairs unasked
                continue
            self._asked += 1  # the order answers join the labels in, whenever they arrive
            self.pool.submit(Query(seen[0], seen[1], self.instruction), tag=self._asked)

    def _apply_answers(self, results: list[Result]) -> None:
        for _, query, answer in sorted(results, key=lambda result: cast(int, result[0])):
            if answer.verdict == Verdict.NO_DECISION:
                self.dropped += 1
                continue
            row = self.labels % self.cfg.label_capacity
            self.first[row] = query.first.frame
            self.second[row] = query.second.frame
            self.second_better[row] = int(answer.verdict == Verdict.SECOND)
            self.labels += 1

    def metrics(self) -> dict[str, float]:
        out = self.pool.metrics()
        out["rlvlmf/labels"] = float(self.labels)
        out["rlvlmf/dropped"] = float(self.dropped)
        out["rlvlmf/updates"] = float(self.updates)
        out.update(self._last)
        return out

    def state_dict(self) -> dict[str, Any]:
        n = min(self.labels, self.cfg.label_capacity)
        return {
            "models": self.models.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "first": self.first[:n].copy(),
            "second": self.second[:n].copy(),
            "second_better": self.second_better[:n].copy(),
            "labels": self.labels,
            "dropped": self.dropped,
            "episodes": [e.copy() for e in self.episodes],
            "trained": self.trained,
            "updates": self.updates,
            "pool": self.pool.state_dict(),
            "rng": self.rng.bit_generator.state,
            "last_update": dict(self._last),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.models.load_state_dict(state["models"])
        self.optimizer.load_state_dict(state["optimizer"])
        n = len(state["second_better"])
        if n > self.cfg.label_capacity:
            raise ValueError(f"{n} stored labels exceed --rl-vlm-f.label-capacity")
        self.first[:n], self.second[:n] = state["first"], state["second"]
        self.second_better[:n] = state["second_better"]
        self.labels, self.dropped = int(state["labels"]), int(state["dropped"])
        self.episodes.clear()
        self.episodes.extend(np.asarray(e) for e in state["episodes"])
        self.trained, self.updates = bool(state["trained"]), int(state["updates"])
        self.pool.load_state_dict(state["pool"])
        self.rng.bit_generator.state = state["rng"]
        self._last = {k: float(v) for k, v in state.get("last_update", {}).items()}

    def finish(self) -> None:
        self.pool.count_arrived()

    def close(self) -> None:
        self.pool.close()


def build_rl_vlm_f(parts: Parts, cfg: RLVLMFConfig) -> RLVLMFReward:
    gym = parts.env.suite == "gym"
    g = parts.cfg.goalladder
    if cfg.schedule == "goalladder":
        every, queries, update = g.feedback_every, 2 * g.queries_per_feedback, g.target_update_every
    else:
        every = cfg.own_every or (5000 if gym else 4000)
        queries, update = cfg.own_queries or (50 if gym else 40), every
    return RLVLMFReward(
        cfg,
        frame_size=parts.frame_size,
        instruction=parts.instruction,
        pool=parts.judge_pool(),
        device=parts.device,
        seed=parts.seed,
        session_every=every,
        session_queries=queries,
        update_every=update,
        epochs=cfg.epochs or (50 if gym else 10),
    )

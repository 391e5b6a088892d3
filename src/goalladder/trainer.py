"""The one training loop, handed its parts ready-made.

Read it next to the paper's Algorithm 1: collect a step with the SAC policy and store it, let
the reward source do its periodic work (discovery and ranking every K steps, a new target and
a relabelled replay every L steps, the encoder's update), and update SAC. Every method runs
this same loop; they differ only in the reward source.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from goalladder.config import TrainConfig
from goalladder.errors import RunHalted
from goalladder.evaluation import EvalResult, evaluate, render_frame
from goalladder.monitor import MetricsLogger, PhaseTimers, ProgressBar
from goalladder.reward_source import RewardSource
from goalladder.rl.pretrain import RunningStd, bonus_weight, scaled_bonus, state_entropy_reward
from goalladder.rl.replay import ReplayBuffer
from goalladder.rl.sac import SAC
from goalladder.runs import POLICY, last_checkpoint_step, save_checkpoint, write_json_atomic
from goalladder.stopping import StopRequest

# The bonus's k-NN novelty uses this many stored states, redrawn this often (all 100k: too slow).
ENTROPY_REFERENCE_SIZE = 10_000
ENTROPY_REFERENCE_EVERY = 1000
# What a run directory that cannot take more files fails with.
_DISK_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO}


def _losses(metrics: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k.removeprefix("train/"): v for k, v in metrics.items() if k.endswith("_loss")}


def _why(error: OSError) -> str:
    return error.strerror or str(error)


def _kept(step: int | None) -> str:
    return (
        "no checkpoint was written yet"
        if step is None
        else f"the checkpoint at step {step} is kept; fix the cause and rerun to resume"
    )


class Trainer:
    def __init__(
        self,
        cfg: TrainConfig,
        *,
        env: gym.Env,
        eval_env: gym.Env,
        agent: SAC,
        replay: ReplayBuffer,
        reward_source: RewardSource,
        run_dir: Path,
        device: torch.device,
        success_rule: str,
    ) -> None:
        self.cfg, self.env, self.eval_env = cfg, env, eval_env
        self.agent, self.replay, self.reward = agent, replay, reward_source
        self.run_dir, self.device, self.success_rule = run_dir, device, success_rule
        self.rng = np.random.default_rng(cfg.seed)
        self.step = 0
        self.episode = 0
        self.best_eval_success = float("nan")
        self.last_eval: EvalResult | None = None
        self.wall_time_s = 0.0
        self.entropy_stats = RunningStd()
        self.pretrain_done = cfg.pretrain_steps == 0
        self._reference: torch.Tensor | None = None  # states the exploration bonus compares to
        self.timers = PhaseTimers()
        self.episode_metrics: dict[str, float] = {}  # the last finished episode's, as logged
        self._checkpoint_due = False
        self.stop = StopRequest()  # SIGTERM or SIGINT: at the episode's end; a second: now
        self._pictures_seen: dict[str, int] = {}  # goal picture -> mtime last logged
        # One thread does all the training env's rendering (a GL context stays on one thread).
        overlap = cfg.overlap_render if cfg.overlap_render is not None else device.type == "cuda"
        self._render_worker = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="render") if overlap else None
        )

    # -- checkpoints ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "episode": self.episode,
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "reward_source": self.reward.state_dict(),
            "rng": {
                "numpy": self.rng.bit_generator.state,
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            },
            "best_eval_success": self.best_eval_success,
            "last_eval": None
            if self.last_eval is None
            else (self.last_eval.success, self.last_eval.episode_return),
            "wall_time_s": self.wall_time_s,
            "entropy_stats": vars(self.entropy_stats).copy(),
            "pretrain_done": self.pretrain_done,
            "episode_metrics": dict(self.episode_metrics),
            "entropy_reference": None if self._reference is None else self._reference.cpu(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.step, self.episode = int(state["step"]), int(state["episode"])
        self.agent.load_state_dict(state["agent"])
        self.replay.load_state_dict(state["replay"])
        self.reward.load_state_dict(state["reward_source"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        if state["rng"]["cuda"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        self.best_eval_success = float(state["best_eval_success"])
        if state["last_eval"] is not None:
            self.last_eval = EvalResult(*state["last_eval"])
        self.wall_time_s = float(state["wall_time_s"])
        vars(self.entropy_stats).update(state["entropy_stats"])
        self.pretrain_done = bool(state["pretrain_done"])
        self.episode_metrics = dict(state.get("episode_metrics", {}))
        reference = state.get("entropy_reference")  # absent from older checkpoints: redrawn
        self._reference = None if reference is None else reference.to(self.replay.device)

    def checkpoint(self) -> None:
        """Write the checkpoint and the policy. A run whose networks went non-finite, or
        whose directory cannot take the files (full disk, lost permission), stops here with
        one line, and the last good checkpoint stays as it was."""
        self._refuse_non_finite()
        with self.timers("checkpoint"):
            policy = {
                "actor": self.agent.actor.state_dict(),
                "obs_dim": self.agent.obs_dim,
                "act_dim": self.agent.act_dim,
                "step": self.step,
            }
            with self.halt_on_write_error("the checkpoint"):
                save_checkpoint(self.run_dir, self.state_dict())
                save_checkpoint(self.run_dir, policy, name=POLICY)

    @contextmanager
    def halt_on_write_error(self, what: str) -> Iterator[None]:
        """A file the run cannot write (full disk, lost permission) stops it with one line."""
        try:
            yield
        except OSError as error:
            raise self._halted(f"cannot write {what} in {self.run_dir}: {_why(error)}") from None

    def _halted(self, problem: str) -> RunHalted:
        """The one line a stopped run ends with: the problem, and what a rerun resumes from."""
        return RunHalted(f"{problem}; {_kept(last_checkpoint_step(self.run_dir))}")

    def _refuse_non_finite(self, losses: dict[str, torch.Tensor] | None = None) -> None:
        """Stop before a diverged update reaches a checkpoint (NaN or inf in a loss or in the
        networks: nothing after it could learn)."""
        if losses is not None:
            bad = [name for name, value in losses.items() if not torch.isfinite(value).all()]
        else:
            nets = (self.agent.actor, self.agent.critic)
            params = torch.cat([p.detach().flatten() for net in nets for p in net.parameters()])
            bad = [] if bool(torch.isfinite(params).all()) else ["network weights"]
        if bad:
            raise self._halted(
                f"training diverged at step {self.step} (non-finite {', '.join(bad)})"
            )

    # -- the loop ---------------------------------------------------------------------------
    def _policy_action(self, obs: np.ndarray) -> np.ndarray:
        if self.step < self.cfg.seed_steps:
            low, high = self.env.action_space.low, self.env.action_space.high  # type: ignore[attr-defined]
            return self.rng.uniform(low, high).astype(np.float32)
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        return self.agent.act(obs_t, sample=True)[0].cpu().numpy()

    def _update_agent(self) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        batch = self.replay.sample(cfg.sac.batch_size)
        pretraining = self.step < cfg.reward_starts
        if pretraining:
            # PEBBLE: explore by maximising state entropy before any reward is trusted.
            batch.reward = self._novelty(batch.next_obs, self.replay.stored_obs())
        else:
            if not self.pretrain_done:
                self.agent.reset_critic()
                self.pretrain_done = True
            weight = bonus_weight(cfg, self.step)
            if weight > 0:
                novelty = self._novelty(batch.next_obs, self._entropy_reference())
                bonus = scaled_bonus(novelty, batch.reward, weight, cfg.exploration_bonus_scale)
                batch.reward = batch.reward + bonus
                return {**self.agent.update(batch), "train/exploration_bonus": bonus.mean()}
        return self.agent.update(batch)

    def _novelty(self, next_obs: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        per_dimension = self.cfg.entropy_scale == "per-dimension"
        return state_entropy_reward(
            next_obs, reference, self.cfg.pretrain_knn, self.entropy_stats, per_dimension
        )

    def _entropy_reference(self) -> torch.Tensor:
        """The stored states the bonus's novelty is measured against: all, or a draw renewed
        every `ENTROPY_REFERENCE_EVERY` steps (checkpointed: a resume uses the same draw)."""
        stored = self.replay.stored_obs()
        if len(stored) <= ENTROPY_REFERENCE_SIZE:
            return stored
        if self._reference is None or self.step % ENTROPY_REFERENCE_EVERY == 0:
            picks = torch.from_numpy(
                self.rng.choice(len(stored), ENTROPY_REFERENCE_SIZE, replace=False)
            )
            self._reference = stored[picks.to(stored.device)]
        return self._reference

    def train(self, logger: MetricsLogger) -> dict[str, Any]:
        cfg = self.cfg
        bar = ProgressBar(cfg.steps, self.step, cfg.progress_bar, f"{cfg.env.name}/{cfg.method}")
        self.stop.install()
        # A resumed run starts a fresh episode; the stored transitions are intact.
        obs, info = self.env.reset(seed=cfg.seed + self.episode)
        episode_start, episode_return, hits = self.replay.total_added, 0.0, []
        last_log_time, last_log_step = time.perf_counter(), self.step
        run_start = time.perf_counter() - self.wall_time_s
        train_metrics: dict[str, torch.Tensor] = {}
        halted = False
        try:
            while self.step < cfg.steps and not self.stop.now:
                # Collect one step with the current policy and store it.
                with self.timers("act"):
                    action = self._policy_action(obs)
                with self.timers("env"):
                    next_obs, env_reward, terminated, truncated, info = self.env.step(action)
                rendering, frame = None, None
                if self.reward.needs_frames and self._render_worker is not None:
                    # Rendering releases the GIL: the frame is drawn on the worker thread
                    # while SAC updates on this one (the update does not need the frame).
                    rendering = self._render_worker.submit(render_frame, self.env)
                elif self.reward.needs_frames:
                    with self.timers("render"):
                        frame = render_frame(self.env)

                # Train (on the transitions stored so far).
                if self.step >= max(cfg.seed_steps, 1):
                    with self.timers("sac"):
                        train_metrics = self._update_agent()

                if rendering is not None:
                    with self.timers("render_wait"):
                        frame = rendering.result()
                with self.timers("reward"):
                    reward, latent = self.reward.reward_of_new(float(env_reward), frame)
                self.replay.add(
                    obs,
                    action,
                    reward,
                    next_obs,
                    bool(terminated),
                    env_reward=float(env_reward),
                    episode=self.episode,
                    frame=frame,
                    latent=latent,
                    progress=float(info["progress"]),
                )
                self.step += 1
                episode_return += float(env_reward)
                hits.append(float(info["success"]))
                obs = next_obs
                if terminated or truncated:
                    indices = (
                        np.arange(episode_start, self.replay.total_added) % self.replay.capacity
                    )
                    self.reward.on_episode_end(self.replay, indices)
                    success = max(hits) if self.success_rule == "max" else hits[-1]
                    self.episode_metrics = {
                        "train/episode_return": episode_return,
                        "train/episode_success": success,
                        "train/episodes": self.episode + 1,
                    }
                    self.episode += 1
                    obs, info = self.env.reset(seed=cfg.seed + self.episode)
                    episode_start, episode_return, hits = self.replay.total_added, 0.0, []

                # Discovery and ranking every K steps, a new target + relabel every L steps.
                self.timers.add(self.reward.after_step(self.step, self.replay))
                bar.update()

                if self.step % cfg.eval_every == 0 or self.step == cfg.steps:
                    self._evaluate()
                    assert self.last_eval is not None
                    logger.log_video("eval/rollout", self.last_eval.frames, self.step)
                    self.last_eval.frames = []
                    bar.show(success=self.last_eval.success)
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    now = time.perf_counter()
                    steps = self.step - last_log_step
                    steps_per_s = steps / max(now - last_log_time, 1e-9)
                    last_log_time, last_log_step = now, self.step
                    self._refuse_non_finite(_losses(train_metrics))
                    row = self._log_row(steps, steps_per_s, train_metrics)
                    with self.halt_on_write_error("metrics.jsonl"):
                        logged = logger.log(self.step, row)
                        self._log_new_pictures(logger)
                    bar.show(**{"sps": f"{steps_per_s:.0f}"})
                    if "vlm/queries" in logged:
                        bar.show(queries=int(logged["vlm/queries"]))
                # Checkpoints fall at the end of an episode, so a resume (which starts a new
                # episode) continues exactly as the uninterrupted run would have.
                self._checkpoint_due |= self.step % cfg.checkpoint_every == 0
                if self._checkpoint_due and (terminated or truncated):
                    self._checkpoint_due = False
                    self.wall_time_s = time.perf_counter() - run_start
                    self.checkpoint()
                if self.stop.at_episode_end and (terminated or truncated):
                    break  # the checkpoint below falls where an uninterrupted run passes
        except RunHalted:
            halted = True
            raise
        except OSError as error:
            if error.errno not in _DISK_ERRORS:
                raise
            halted = True  # e.g. a goal picture the full disk could not take
            where = error.filename or self.run_dir
            raise self._halted(f"cannot write {where}: {_why(error)}") from None
        finally:
            if self._render_worker is not None:
                self._render_worker.shutdown(wait=True)
            self.stop.restore()
            self.wall_time_s = time.perf_counter() - run_start
            bar.close()
            if not halted:
                if self.step >= cfg.steps:
                    self.reward.finish()
                self.checkpoint()
        return self.summary()

    def _log_new_pictures(self, logger: MetricsLogger) -> None:
        """The goal pictures a reward source wrote since the last log line, to TensorBoard."""
        for name in ("targets", "ratings"):
            path = self.run_dir / "goals" / f"{name}.png"
            if path.exists() and path.stat().st_mtime_ns != self._pictures_seen.get(name):
                self._pictures_seen[name] = path.stat().st_mtime_ns
                logger.log_picture(f"goals/{name}", path, self.step)

    def _evaluate(self) -> None:
        with self.timers("eval"):
            self.last_eval = evaluate(
                self.agent,
                self.eval_env,
                self.cfg.eval_episodes,
                seed=self.cfg.seed + 1_000_000 + self.step,
                success_rule=self.success_rule,
                device=self.device,
                record=self.cfg.eval_video,
            )
        success = self.last_eval.success
        if not np.isfinite(self.best_eval_success) or success > self.best_eval_success:
            self.best_eval_success = success

    def _log_row(
        self,
        steps: int,
        steps_per_s: float,
        train_metrics: dict[str, torch.Tensor],
    ) -> dict[str, Any]:
        row: dict[str, Any] = {"time/steps_per_s": steps_per_s}
        if self.last_eval is not None:
            row["eval/success"] = self.last_eval.success
            row["eval/return"] = self.last_eval.episode_return
        row.update(train_metrics)  # tensors: the only host sync of the update path
        row.update(self.episode_metrics)
        row.update(self.reward.metrics())
        row.update(self.timers.drain(steps))
        return row

    def summary(self) -> dict[str, Any]:
        return {
            "final_eval_success": None if self.last_eval is None else self.last_eval.success,
            "final_eval_return": None if self.last_eval is None else self.last_eval.episode_return,
            "best_eval_success": None
            if not np.isfinite(self.best_eval_success)
            else self.best_eval_success,
            "steps": self.step,
            "episodes": self.episode,
            "wall_time_s": self.wall_time_s,
            "reward": self.reward.metrics(),
        }

    def write_summary(self) -> None:
        with self.halt_on_write_error("summary.json"):
            write_json_atomic(self.run_dir / "summary.json", self.summary())

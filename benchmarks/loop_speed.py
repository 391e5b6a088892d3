"""Where a training step's time goes, and what GoalLadder costs over plain SAC.

    python benchmarks/loop_speed.py --envs cartpole drawer-close --steps 2000 --rounds 1
    python benchmarks/loop_speed.py --envs drawer-close --tag vae8 -- \
        --goalladder.vae-update-every 8

Prints, measured side by side in this one process on the same task and preset:
  (1) GoalLadder env steps/s against oracle SAC env steps/s (once learning has started);
  (2) relabel throughput (frames/s, memory-mapped frames included) against the reward
      encoder's raw batch throughput on frames already in memory;
  (3) bytes of RAM per stored transition (frames are memory-mapped, so not counted) and
      bytes on disk per frame;
  (4) the time breakdown of a step, in milliseconds, by phase.
Results go to benchmarks/results/loop_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.cli import train_config_from_argv
from goalladder.method.vae import encode_mean
from goalladder.monitor import MetricsLogger
from goalladder.preflight import prepare
from goalladder.report.plots import read_metrics
from goalladder.runner import build_trainer


def timing_run_flags(steps: int) -> list[str]:
    """Flags of a run made only to be timed: no pre-training, evaluation or checkpoint
    before the end, a log line every 250 steps."""
    return [
        "--steps",
        str(steps),
        "--no-progress-bar",
        "--pretrain-steps",
        "0",
        "--log-every",
        "250",
        "--eval-every",
        str(10 * steps),
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        str(10 * steps),
    ]


def run(env: str, method: str, preset: str, steps: int, extra: list[str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        argv = [
            "--env",
            env,
            "--method",
            method,
            "--preset",
            preset,
            "--run-dir",
            tmp,
            "--seed-steps",
            "500",
            *timing_run_flags(steps),
            *extra,
        ]
        cfg = train_config_from_argv(argv)
        run_dir = prepare(cfg)
        trainer = build_trainer(cfg, run_dir)
        logger = MetricsLogger(run_dir, resume_step=0, tensorboard=False)
        trainer.train(logger)
        logger.close()
        rows = [r for r in read_metrics(run_dir) if 750 < r["step"] < steps]
        result: dict[str, Any] = {
            "steps_per_s": statistics.median(r["time/steps_per_s"] for r in rows),
            "breakdown_ms": {
                key[5:-3]: statistics.mean(r.get(key, 0.0) for r in rows)
                for key in sorted({k for r in rows for k in r if k.startswith("time/")})
                if key.endswith("_ms")
            },
            "ram_bytes_per_transition": trainer.replay.bytes_per_transition(),
        }
        if method != "oracle":
            result |= relabel_vs_encoder(trainer)
        trainer.reward.close()
        trainer.env.close()
        trainer.eval_env.close()
        return result


def relabel_vs_encoder(trainer: Any) -> dict[str, float]:
    """Relabel the whole replay (frames read from the memory map) against encoding the same
    number of frames that are already in RAM, with the same batch size."""
    source, replay = trainer.reward, trainer.replay
    n = len(replay)
    batch = source.cfg.relabel_batch_size
    in_memory = np.array(replay.frames[:n])
    encode_mean(source.encoder, in_memory[:batch], batch_size=batch)  # warm-up
    start = time.perf_counter()
    encode_mean(source.encoder, in_memory, batch_size=batch)
    raw = n / (time.perf_counter() - start)
    if not source.metric.fitted:
        source.update_target(trainer.step, replay)
    start = time.perf_counter()
    source.relabel(replay)
    relabel = n / (time.perf_counter() - start)
    return {
        "relabel_frames_per_s": relabel,
        "encoder_frames_per_s": raw,
        "relabel_over_encoder": relabel / raw,
        "frame_bytes_on_disk": replay.frames.bytes_per_frame,
        "frames": n,
    }


def relabel_at_scale(frame_size: int, frames: int) -> dict[str, float]:
    """Relabel a replay of ``frames`` memory-mapped frames of ``frame_size`` px, evicted from
    the page cache first (so they are read from disk), against the encoder on frames in RAM."""
    from goalladder.config import GoalLadderConfig
    from goalladder.judges.config import JudgeConfig
    from goalladder.judges.factory import build_judge_pool
    from goalladder.method.goalladder import GoalLadderReward
    from goalladder.rl.replay import ReplayBuffer

    cfg = GoalLadderConfig(relabel_batch_size=256)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.u8"
        shape = (frame_size, frame_size, 3)
        replay = ReplayBuffer(frames, 4, 1, frame_shape=shape, frame_path=path, latent_dim=16)
        block = rng.integers(0, 256, size=(64, *shape), dtype=np.uint8)
        for i in range(frames):
            replay.add(np.zeros(4), np.zeros(1), 0.0, np.zeros(4), False, frame=block[i % 64])
        pool = build_judge_pool(JudgeConfig(), run_dir=None, seed=0)
        source = GoalLadderReward(
            cfg,
            frame_size=frame_size,
            instruction="x",
            pool=pool,
            device=torch.device("cpu"),
            seed=0,
        )
        source.goals.seed_with([block[0]], [0.0], step=0)
        source.target = source.goals.top
        source.metric.fit(source.features(block[:1]), None)
        assert replay.frames is not None and source.encoder is not None
        in_memory = np.array(replay.frames[: min(frames, 2048)])
        start = time.perf_counter()
        encode_mean(source.encoder, in_memory, batch_size=cfg.relabel_batch_size)
        raw = len(in_memory) / (time.perf_counter() - start)
        assert replay.frames is not None
        replay.frames.flush()
        with open(path, "rb") as handle:  # evict the file from the page cache
            os.posix_fadvise(handle.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        start = time.perf_counter()
        source.relabel(replay)
        relabel = frames / (time.perf_counter() - start)
        pool.close()
    return {
        "frame_size": frame_size,
        "frames": frames,
        "relabel_frames_per_s": relabel,
        "encoder_frames_per_s": raw,
        "relabel_over_encoder": relabel / raw,
        "frames_bytes_on_disk": frames * int(np.prod(shape)),
        "ram_bytes_per_transition": replay.bytes_per_transition(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="*", default=["cartpole", "drawer-close"])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--relabel-frame-size", type=int, default=256)
    parser.add_argument(
        "--relabel-frames",
        type=int,
        default=0,
        help="also relabel this many memory-mapped frames (0: skip)",
    )
    parser.add_argument(
        "--tag", default="", help="label of a variant run with extra flags: results as <env>-<tag>"
    )
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]
    torch.set_num_threads(2)
    path = args.out / "loop_speed.json"
    # Merged with earlier invocations (other tasks or variants).
    report: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {"envs": {}}
    for env in args.envs:
        rounds: dict[str, list[dict[str, Any]]] = {"oracle": [], "goalladder": []}
        for _ in range(args.rounds):
            for method in rounds:  # alternate, so machine noise hits both alike
                rounds[method].append(run(env, method, args.preset, args.steps, extra))
        oracle = statistics.median(r["steps_per_s"] for r in rounds["oracle"])
        ladder = statistics.median(r["steps_per_s"] for r in rounds["goalladder"])
        last = rounds["goalladder"][-1]
        entry = {
            "oracle_steps_per_s": oracle,
            "goalladder_steps_per_s": ladder,
            "goalladder_over_oracle": ladder / oracle,
            "oracle_breakdown_ms": rounds["oracle"][-1]["breakdown_ms"],
            "goalladder_breakdown_ms": last["breakdown_ms"],
            **{
                k: last[k]
                for k in (
                    "relabel_frames_per_s",
                    "encoder_frames_per_s",
                    "relabel_over_encoder",
                    "ram_bytes_per_transition",
                    "frame_bytes_on_disk",
                    "frames",
                )
            },
        }
        label = f"{env}-{args.tag}" if args.tag else env
        report["envs"][label] = entry | {
            "preset": args.preset,
            "steps": args.steps,
            "extra_flags": extra,
        }
        print(f"\n== {label} ({args.preset} preset{' ' + ' '.join(extra) if extra else ''}) ==")
        print(f"(1) steps/s: goalladder {ladder:.1f} / oracle {oracle:.1f} = {ladder / oracle:.2f}")
        print(
            f"(2) relabel {entry['relabel_frames_per_s']:.0f} frames/s / encoder "
            f"{entry['encoder_frames_per_s']:.0f} frames/s = {entry['relabel_over_encoder']:.2f}"
        )
        print(
            f"(3) RAM per transition: {entry['ram_bytes_per_transition']} B; "
            f"frame on disk: {entry['frame_bytes_on_disk']} B (memory-mapped)"
        )
        print(
            "(4) ms per step:  "
            + "  ".join(
                f"{k} {v:.2f}"
                for k, v in sorted(last["breakdown_ms"].items(), key=lambda kv: -kv[1])
            )
        )
        print(
            "    oracle:       "
            + "  ".join(
                f"{k} {v:.2f}"
                for k, v in sorted(entry["oracle_breakdown_ms"].items(), key=lambda kv: -kv[1])
            )
        )
    args.out.mkdir(parents=True, exist_ok=True)
    if args.envs:
        path.write_text(json.dumps(report, indent=2) + "\n")
    if args.relabel_frames:
        scale = relabel_at_scale(args.relabel_frame_size, args.relabel_frames)
        (args.out / "relabel_at_scale.json").write_text(json.dumps(scale, indent=2) + "\n")
        print(
            f"\n== relabel of {scale['frames']} memory-mapped {scale['frame_size']} px frames "
            f"({scale['frames_bytes_on_disk'] / 1e9:.2f} GB on disk, read from disk) =="
        )
        print(
            f"(2) relabel {scale['relabel_frames_per_s']:.0f} frames/s / encoder "
            f"{scale['encoder_frames_per_s']:.0f} frames/s = {scale['relabel_over_encoder']:.2f}; "
            f"RAM per transition {scale['ram_bytes_per_transition']} B"
        )


if __name__ == "__main__":
    main()

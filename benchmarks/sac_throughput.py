"""Throughput of our SAC against Stable-Baselines3's SAC, side by side in one process.

    python benchmarks/sac_throughput.py --env drawer-open --steps 3000 --rounds 2

Both run the same task with the same hyperparameters (PEBBLE's Metaworld column by default:
256x3 MLPs, batch 512, lr 3e-4, tau 0.005, target update every 2, initial temperature 0.1
learned, 1000 random seed steps, one gradient step per env step) and the same torch
threads. The figure is env steps per second once learning has started (the seed steps are
excluded); rounds alternate between the two so that machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from loop_speed import timing_run_flags  # benchmarks/ is on sys.path when run as a script

from goalladder.cli import train_config_from_argv
from goalladder.envs import make_env
from goalladder.preflight import prepare
from goalladder.report.plots import read_metrics
from goalladder.runner import run_training


def ours(env: str, steps: int, batch: int, hidden: int, depth: int, lr: float, seed: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        argv = [
            "--env",
            env,
            "--method",
            "oracle",
            "--preset",
            "paper",
            "--seed",
            str(seed),
            "--run-dir",
            tmp,
            "--fresh",
            "--sac.batch-size",
            str(batch),
            "--sac.hidden-dim",
            str(hidden),
            "--sac.hidden-depth",
            str(depth),
            "--sac.actor-lr",
            str(lr),
            "--sac.critic-lr",
            str(lr),
            "--device",
            "cpu",
            *timing_run_flags(steps),
        ]
        cfg = train_config_from_argv(argv)
        run_training(cfg, prepare(cfg))
        rows = [
            r
            for r in read_metrics(Path(tmp))
            if r["step"] > cfg.seed_steps + 250 and r["step"] < steps
        ]
        return statistics.median(r["time/steps_per_s"] for r in rows)


def stable_baselines3(
    env_name: str, steps: int, batch: int, hidden: int, depth: int, lr: float, seed: int
) -> float:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.marks: dict[int, float] = {}

        def _on_step(self) -> bool:
            if self.num_timesteps % 250 == 0:
                self.marks[self.num_timesteps] = time.perf_counter()
            return True

    env = make_env(env_name, seed=seed, frame_size=64)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=lr,
        buffer_size=steps,
        learning_starts=1000,
        batch_size=batch,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto_0.1",
        target_update_interval=2,
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": [hidden] * depth},
        verbose=0,
    )
    clock = Clock()
    model.learn(total_timesteps=steps, callback=clock)
    marks = sorted(clock.marks.items())
    rates = [
        (b[0] - a[0]) / (b[1] - a[1]) for a, b in itertools.pairwise(marks) if a[0] > 1000 + 250 - 1
    ]
    env.close()
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="drawer-open")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--depth", type=int, default=3)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    shape = (args.env, args.steps, args.batch, args.hidden, args.depth, args.lr)
    ours_rates, sb3_rates = [], []
    for round_ in range(args.rounds):
        ours_rates.append(ours(*shape, seed=round_))
        torch.set_num_threads(args.threads)
        sb3_rates.append(stable_baselines3(*shape, seed=round_))
        print(
            f"round {round_}: ours {ours_rates[-1]:.1f} steps/s, "
            f"stable-baselines3 {sb3_rates[-1]:.1f} steps/s",
            flush=True,
        )
    result = {
        "env": args.env,
        "batch": args.batch,
        "net": f"{args.hidden}x{args.depth}",
        "threads": args.threads,
        "ours_steps_per_s": statistics.median(ours_rates),
        "sb3_steps_per_s": statistics.median(sb3_rates),
    }
    result["ratio"] = result["ours_steps_per_s"] / result["sb3_steps_per_s"]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"sac_throughput_{args.env}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    print(f"ours / stable-baselines3 = {result['ratio']:.2f}x")


if __name__ == "__main__":
    main()

"""Training throughput beside the env-only rate, for several worker layouts, in one run.

    python tests/benchmarks/bench_training.py [--task door] [--layouts 0,2,1+] [--iterations 3]

A layout is a number of worker processes, ``+`` meaning that the learner steps one group of
environments itself (``VecEnv(learner_steps=True)``): ``0`` in-process, ``2`` two workers beside
the learner (three busy processes), ``1+`` one worker and the learner (two). For each layout,
interleaved over the repeats so that machine noise hits all alike, it measures (1) env-only
samples/s: the same VecEnv stepped with random actions and no learner, and (2) PPO training
samples/s (collection + update) on it; and, in the same repeat, (3) raw physics: ``mj_step``
x 25 of the task's scene on one core (no controller, no meters, no observations), the
reference hosts' speeds are quoted against. Targets: training >= 1,500 samples/s on door /
vices with 2 cores (on a host whose raw door physics runs ~4,400 periods/s: >= 0.34x raw), and
>= 85 % of env-only. Writes data/benchmarks/training.csv.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.rl.ppo import PPO, PPOConfig
from vicesbook.rl.workers import EnvSpec, VecEnv
from vicesbook.tasks import make

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_task_loop import time_raw  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def parse_layout(text: str) -> tuple[int, bool]:
    text = text.strip()
    workers = int(text.rstrip("+"))
    return workers, text.endswith("+")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="door")
    parser.add_argument("--action-space", default="vices")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--layouts", default="0,2,1+",
                        help="comma-separated worker layouts (default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/training.csv"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = EnvSpec(args.task, "panda", args.action_space)
    layouts = [parse_layout(t) for t in args.layouts.split(",")]
    setups = []
    for workers, learner_steps in layouts:
        env = VecEnv(spec, args.num_envs, workers, learner_steps=learner_steps)
        learner = PPO(PPOConfig(num_envs=args.num_envs, total_steps=10**9), env,
                      env.episode_steps)
        setups.append((f"{workers}{'+' if learner_steps else ''}", env, learner))
    rng = np.random.default_rng(0)
    scene = make(args.task, "panda", args.action_space, seed=0)  # for raw physics
    scene.reset()
    rows = []
    for i in range(args.iterations):
        raw = time_raw(scene, 400)
        for name, env, learner in setups:
            steps = learner.rollout_steps
            env.reset(list(range(args.num_envs)))
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(rng.normal(0, 0.6, (args.num_envs, env.act_dim)))
            env_only = steps * args.num_envs / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            learner.iteration()
            training = learner.batch / (time.perf_counter() - t0)
            rows.append({"layout": name, "repeat": i, "env_only_samples_per_s": env_only,
                         "training_samples_per_s": training, "ratio": training / env_only,
                         "raw_steps_per_s": raw, "training_over_raw": training / raw,
                         "env_only_over_raw": env_only / raw})
    for _, env, _ in setups:
        env.close()
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    med = table.groupby("layout", sort=False).median(numeric_only=True)
    base = med["training_samples_per_s"].get("0")
    print("\nmedians (training vs env-only of the same layout; target >= 85 %, >= 1,500/s):")
    for name, r in med.iterrows():
        vs = f", {r.training_samples_per_s / base:.2f}x in-process" if base else ""
        print(f"  workers {name:>3}: training {r.training_samples_per_s:.0f} samples/s = "
              f"{r.ratio:.0%} of env-only {r.env_only_samples_per_s:.0f}{vs}; "
              f"{r.training_over_raw:.2f}x raw physics ({r.raw_steps_per_s:.0f} periods/s, "
              f"one core), env-only {r.env_only_over_raw:.2f}x")
    write_stamped_csv(table, args.out, task=args.task, action_space=args.action_space,
                      num_envs=args.num_envs, batch=setups[0][2].batch)


if __name__ == "__main__":
    main()

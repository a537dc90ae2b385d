"""Training throughput beside the env-only rate, same task and action space, one run.

    python tests/benchmarks/bench_training.py [--task door] [--iterations 3]

Measures (1) env-only samples/s: the same VecEnv (same number of environments and worker
processes) stepped with random actions and no learner, and (2) PPO training samples/s
(collection + update) on it. Target (issue 4): training >= 80 % of the env-only rate.
Writes data/benchmarks/training.csv.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.rl.ppo import PPO, PPOConfig
from vicesbook.rl.workers import EnvSpec, VecEnv

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="door")
    parser.add_argument("--action-space", default="vices")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/training.csv"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = EnvSpec(args.task, "panda", args.action_space)
    env = VecEnv(spec, args.num_envs, args.workers)
    config = PPOConfig(num_envs=args.num_envs, total_steps=10**9)
    learner = PPO(config, env, env.episode_steps)
    steps = learner.rollout_steps
    rng = np.random.default_rng(0)
    rows = []
    for i in range(args.iterations):  # interleave: machine noise hits both alike
        env.reset(list(range(args.num_envs)))
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(rng.normal(0, 0.6, (args.num_envs, env.act_dim)))
        env_only = steps * args.num_envs / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        learner.iteration()
        training = learner.batch / (time.perf_counter() - t0)
        rows.append({"repeat": i, "env_only_samples_per_s": env_only,
                     "training_samples_per_s": training, "ratio": training / env_only})
    env.close()
    table = pd.DataFrame(rows)
    print(table[["repeat", "env_only_samples_per_s", "training_samples_per_s", "ratio"]]
          .to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    med = table.median(numeric_only=True)
    print(f"\nmedian: training {med.training_samples_per_s:.0f} samples/s = {med.ratio:.0%} of "
          f"env-only {med.env_only_samples_per_s:.0f} (target >= 80 %)")
    write_stamped_csv(table, args.out, task=args.task, action_space=args.action_space,
                      num_envs=args.num_envs, workers=args.workers, batch=learner.batch)


if __name__ == "__main__":
    main()

"""The image encoder's cost in float32 and bfloat16 (CPU autocast), side by side in one run.

    python tests/benchmarks/bench_cnn.py [--repeats 3] [--steps 10]

Times, for the wiping agent (48x48x3 images, 13 low-dimensional inputs, 7 actions), one PPO
gradient step on a minibatch of 375 samples (the campaign's 6,000-sample batch in 16
minibatches: forward, backward, gradient clipping, Adam) and one rollout forward of 4
observations, interleaving the precisions over the repeats. Prints the medians and the
ratio and writes data/benchmarks/cnn.csv with the code version. bfloat16 needs a CPU with
AMX or AVX512-BF16 to be fast; elsewhere it may be slower than float32.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd
import torch
from torch import nn

from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.rl.ppo import CNN_PRECISIONS, Agent

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--minibatch", type=int, default=375)
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/cnn.csv"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(args.minibatch, 13, generator=gen)
    img = torch.randint(0, 256, (args.minibatch, 48, 48, 3), dtype=torch.uint8, generator=gen)
    agents = {}
    for precision in CNN_PRECISIONS:
        torch.manual_seed(0)
        agent = Agent(13, 7, (64, 64), -0.5, (48, 48, 3), precision)
        agents[precision] = (agent, torch.optim.Adam(agent.parameters(), lr=3e-4, eps=1e-5))

    def gradient_step(agent, opt):
        mean, _, value = agent(obs, img)
        loss = mean.pow(2).mean() + value.pow(2).mean()
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
        opt.step()

    rows = []
    for r in range(args.repeats):
        for precision, (agent, opt) in agents.items():
            gradient_step(agent, opt)  # warm-up (oneDNN picks its kernels)
            t0 = time.perf_counter()
            for _ in range(args.steps):
                gradient_step(agent, opt)
            step_ms = (time.perf_counter() - t0) / args.steps * 1e3
            with torch.no_grad():
                t0 = time.perf_counter()
                for _ in range(10 * args.steps):
                    agent(obs[:4], img[:4])
                act_ms = (time.perf_counter() - t0) / (10 * args.steps) * 1e3
            rows.append({"precision": precision, "repeat": r, "gradient_step_ms": step_ms,
                         "rollout_forward_ms": act_ms})
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    med = table.groupby("precision").median(numeric_only=True)
    ratio = med.loc["float32"] / med.loc["bfloat16"]
    print(f"\nmedian gradient step ({args.minibatch} samples): float32 "
          f"{med.loc['float32', 'gradient_step_ms']:.0f} ms, bfloat16 "
          f"{med.loc['bfloat16', 'gradient_step_ms']:.0f} ms ({ratio['gradient_step_ms']:.2f}x); "
          f"rollout forward (4 images) {ratio['rollout_forward_ms']:.2f}x")
    write_stamped_csv(table, args.out, minibatch=args.minibatch)


if __name__ == "__main__":
    main()

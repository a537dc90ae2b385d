"""Env-step cost (25 substeps at 2 ms) of every action space on the Panda in free space, beside raw
``mj_step`` x25 on the same model, in the same run, on one core.

    python tests/benchmarks/bench_action_spaces.py [--steps 400] [--repeats 5] [--profile paper]

Prints env steps/s and the ratio to raw physics for both backends (``numpy``: the reference laws
in the Python loop of ``ArmController.substep``; ``compiled``: each control step as one compiled
call, ``vicesbook.control.period``), measured interleaved in one run; writes
data/benchmarks/action_spaces.csv with the config and code version. Target for ``vices``:
>= 560 env steps/s (8x robosuite's measured 70).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np
import pandas as pd

from vicesbook.control import ACTION_SPACES, free_space_controller
from vicesbook.experiments.provenance import write_stamped_csv

ROOT = Path(__file__).resolve().parents[2]


def time_raw(controller, steps: int) -> float:
    m, d = controller.physics.model.ptr, controller.physics.data.ptr
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, controller.n_substeps)
    return (time.perf_counter() - t0) / steps


def time_env(controller, steps: int, rng) -> float:
    # small random actions keep the arm moving near home without drifting to joint limits
    actions = 0.3 * rng.uniform(-1, 1, size=(steps, controller.space.dim))
    t0 = time.perf_counter()
    for a in actions:
        controller.step(a)
    return (time.perf_counter() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--steps", type=int, default=400, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="measurements; the median is kept")
    parser.add_argument("--profile", default="paper", choices=["paper", "vicesbook"])
    parser.add_argument("--backends", nargs="+", default=["numpy", "compiled"])
    parser.add_argument("--out", default=str(ROOT / "data" / "benchmarks" / "action_spaces.csv"))
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for name in ACTION_SPACES:
        times = {b: [] for b in args.backends}
        raw_t = []
        for _ in range(args.repeats):  # interleave so machine noise hits all alike
            for backend in args.backends:
                c = free_space_controller(args.robot, name, profile=args.profile, backend=backend)
                c.step(c.space.zero_action())  # the compiled kernel's first call loads it
                times[backend].append(time_env(c, args.steps, rng))
            c = free_space_controller(args.robot, name)
            raw_t.append(time_raw(c, args.steps))
        raw_s = float(np.median(raw_t))
        for backend in args.backends:
            env_s = float(np.median(times[backend]))
            rows.append({"action_space": name, "backend": backend, "profile": args.profile,
                         "robot": args.robot, "env_steps_per_s": 1 / env_s,
                         "raw_mj_step25_per_s": 1 / raw_s, "env_over_raw_cost": env_s / raw_s,
                         "vs_robosuite_70": (1 / env_s) / 70.0})
    table = pd.DataFrame(rows)
    print(table[["action_space", "backend", "env_steps_per_s", "raw_mj_step25_per_s",
                 "env_over_raw_cost", "vs_robosuite_70"]].to_string(
        index=False, float_format=lambda x: f"{x:.2f}"))
    for backend in args.backends:
        vices = table[(table.action_space == "vices") & (table.backend == backend)].iloc[0]
        print(f"vices ({backend}): {vices.env_steps_per_s:.0f} env steps/s, "
              f"{vices.env_over_raw_cost:.2f}x the cost of raw physics")
    out = write_stamped_csv(table, args.out, steps=args.steps, repeats=args.repeats, substeps=25,
                            timestep_s=0.002)
    print(f"written: {out}")


if __name__ == "__main__":
    main()

"""Fuzz every task x action space x robot with extreme actions (not part of ``make test``).

    python tests/benchmarks/fuzz_tasks.py [--steps 2000] [--robots panda sawyer] [--out ...]

Each combination runs ``--steps`` control steps, a third each of saturated actions (a constant
corner of the action box, a new random corner per episode), bang-bang actions (every entry
flips between -1 and +1 at every step) and uniform random actions. It checks, at every step:
no exception, finite observations and rewards, and that a diverged episode ended with the flag
(``meters.diverged``) and the task's divergence penalty. Prints and writes the counts per
combination (steps, episodes, divergences, joint-limit terminations, non-finite values,
exceptions) to data/benchmarks/fuzz.csv with the code version.
"""

from __future__ import annotations

import argparse
import os
import time
import traceback
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pandas as pd

from vicesbook.control.action_spaces import ACTION_SPACES
from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.tasks import TASKS, make

ROOT = Path(__file__).resolve().parents[2]


def fuzz(task: str, robot: str, space: str, steps: int, seed: int = 0) -> dict:
    env = make(task, robot, space, seed=seed)
    rng = np.random.default_rng(seed)
    dim = env.action_spec().shape[0]
    counts = {"task": task, "robot": robot, "action_space": space, "steps": 0, "episodes": 0,
              "diverged": 0, "diverged_without_penalty": 0, "joint_limit_ends": 0,
              "non_finite": 0, "exceptions": 0, "error": ""}
    t0 = time.perf_counter()
    try:
        ts = env.reset()
        corner = rng.choice([-1.0, 1.0], dim)
        for k in range(steps):
            mode = 3 * k // steps  # saturated, bang-bang, random
            if mode == 0:
                action = corner
            elif mode == 1:
                action = np.full(dim, 1.0 if k % 2 else -1.0)
            else:
                action = rng.uniform(-1, 1, dim)
            ts = env.step(action)
            counts["steps"] += 1
            values = [ts.reward] + [np.asarray(v, dtype=float).ravel()
                                    for v in ts.observation.values()]
            if not all(np.all(np.isfinite(v)) for v in values):
                counts["non_finite"] += 1
            if ts.last():
                m = env.task.meters
                counts["episodes"] += 1
                if m.diverged:
                    counts["diverged"] += 1
                    if ts.reward >= 0 or ts.discount != 0:
                        counts["diverged_without_penalty"] += 1
                elif env.task._joint_limit_now and env.task.terminate_on_joint_limit:
                    counts["joint_limit_ends"] += 1
                ts = env.reset()
                corner = rng.choice([-1.0, 1.0], dim)
    except Exception:  # the point of a fuzz: count, report, go on with the next combination
        counts["exceptions"] += 1
        counts["error"] = traceback.format_exc(limit=3).strip().splitlines()[-1]
    counts["seconds"] = time.perf_counter() - t0
    env.close()
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="control steps per combination")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--robots", nargs="+", default=["panda", "sawyer"])
    parser.add_argument("--action-spaces", nargs="+", default=list(ACTION_SPACES))
    parser.add_argument("--out", default=str(ROOT / "data" / "benchmarks" / "fuzz.csv"))
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        for robot in args.robots:
            for space in args.action_spaces:
                row = fuzz(task, robot, space, args.steps)
                rows.append(row)
                print(f"{task:15s} {robot:7s} {space:16s} steps {row['steps']:5d} "
                      f"episodes {row['episodes']:3d} diverged {row['diverged']:3d} "
                      f"limit-ends {row['joint_limit_ends']:3d} non-finite {row['non_finite']} "
                      f"exceptions {row['exceptions']} {row['error']}", flush=True)
    table = pd.DataFrame(rows)
    totals = table[["steps", "episodes", "diverged", "diverged_without_penalty",
                    "joint_limit_ends", "non_finite", "exceptions"]].sum()
    print("\ntotals:", ", ".join(f"{k} {int(v)}" for k, v in totals.items()))
    out = write_stamped_csv(table, args.out, steps=args.steps)
    print(f"written: {out}")


if __name__ == "__main__":
    main()

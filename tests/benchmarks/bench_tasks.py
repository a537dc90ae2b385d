"""Env steps/s of our door and wiping tasks (``vices``, Panda, one core) beside robosuite 1.5.2's
Door and Wipe with its OSC controller (fixed and variable impedance), in one run.

    make bench-tasks      # creates .venv-robosuite (robosuite 1.5.2 + mujoco 3.3.7) if missing

robosuite runs in its own virtual environment (it needs mujoco==3.3.7) through
``robosuite_rate.py``. Prints the ratios; writes data/benchmarks/tasks_vs_robosuite.csv.
Targets: >= 8x robosuite without camera, >= 20x with the 48x48 camera.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pandas as pd

from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.tasks import make

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_task_loop import time_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OURS = [("door", {}, False, "Door"), ("wiping", {"observation": "lowdim"}, False, "Wipe"),
        ("wiping", {"observation": "image"}, True, "Wipe")]


def our_rate(task: str, options: dict, steps: int, action_space: str = "vices") -> float:
    env = make(task, "panda", action_space, seed=0, **options)
    rng = np.random.default_rng(0)
    actions = 0.3 * rng.uniform(-1, 1, size=(steps, env.action_spec().shape[0]))
    return time_env(env, actions, warmup=20)


def robosuite_rates(python: Path, steps: int) -> list[dict]:
    out = subprocess.run([str(python), str(ROOT / "tests/benchmarks/robosuite_rate.py"),
                          "--steps", str(steps)], capture_output=True, text=True, check=True)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--robosuite-python", default=str(ROOT / ".venv-robosuite/bin/python"))
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/tasks_vs_robosuite.csv"))
    args = parser.parse_args()
    python = Path(args.robosuite_python)
    if not python.exists():
        sys.exit(f"{python} not found: run `make bench-tasks` (it creates .venv-robosuite)")
    theirs = robosuite_rates(python, args.steps)
    rows = []
    for task, options, camera, rs_env in OURS:
        ours = our_rate(task, options, args.steps)
        for ref in theirs:
            if ref["env"] == rs_env and ref["camera"] == camera:
                rows.append({"task": task, "camera": camera, "ours_vices_steps_per_s": ours,
                             "robosuite_env": rs_env, "robosuite_impedance": ref["impedance"],
                             "robosuite_steps_per_s": ref["steps_per_s"],
                             "ratio": ours / ref["steps_per_s"]})
    table = pd.DataFrame(rows)
    print(table[["task", "camera", "ours_vices_steps_per_s", "robosuite_impedance",
                 "robosuite_steps_per_s", "ratio"]].to_string(
        index=False, float_format=lambda x: f"{x:.1f}"))
    print(f"written: {write_stamped_csv(table, args.out, steps=args.steps)}")


if __name__ == "__main__":
    main()

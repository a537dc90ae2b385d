"""Env steps/s of every task x action space on its three control loops, beside raw physics of the
same scene, measured interleaved in one run on one core (Panda).

    python tests/benchmarks/bench_task_loop.py [--steps 200] [--repeats 3] [--tasks door ...]

Loops (see vicesbook.control.period):

* ``compiled``: the default, one compiled call per control step (``CompiledPeriod``);
* ``reference``: the Python loop per 2 ms substep with the compiled end-effector law
  (``env.uses_compiled_period = False``), the default before the compiled period;
* ``numpy``: the Python loop with the numpy reference laws (``backend="numpy"``).

``raw`` is ``mj_step`` x 25 of the same scene with the controls held at the last torque (no
controller, no meters, no observations), from the state the measured run ended in. Prints the
medians, ``compiled`` over ``reference`` and the cost over raw; writes
data/benchmarks/task_loop.csv with the code version. Target: door / vices within 2.5x
raw.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pandas as pd

from vicesbook.control import ACTION_SPACES
from vicesbook.experiments.provenance import write_stamped_csv
from vicesbook.tasks import make

ROOT = Path(__file__).resolve().parents[2]
LOOPS = ("compiled", "reference", "numpy")
TASK_OPTIONS = {"door": {}, "path_following": {}, "wiping": {"observation": "lowdim"},
                "wiping_image": {"observation": "image"}}


def build(task: str, space: str, loop: str):
    options = dict(TASK_OPTIONS[task])
    if loop == "numpy":
        options["action_space_options"] = {"backend": "numpy"}
    env = make(task.replace("_image", ""), "panda", space, seed=0, **options)
    env.uses_compiled_period = loop == "compiled"
    return env


def time_env(env, actions, warmup: int = 10) -> float:
    """Env steps/s over ``actions`` (resetting at episode ends), after ``warmup`` steps."""
    env.reset()
    for a in actions[:warmup]:  # warm-up (compilation, renderer start-up)
        if env.step(a).last():
            env.reset()
    t0 = time.perf_counter()
    for a in actions:
        if env.step(a).last():
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def time_raw(env, steps: int) -> float:
    m, d = env.physics.model.ptr, env.physics.data.ptr
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, 25)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tasks", nargs="+", default=list(TASK_OPTIONS),
                        choices=list(TASK_OPTIONS))
    parser.add_argument("--spaces", nargs="+", default=list(ACTION_SPACES),
                        choices=list(ACTION_SPACES))
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/task_loop.csv"))
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        spaces = ["vices"] if task == "wiping_image" else args.spaces
        for space in spaces:
            envs = {loop: build(task, space, loop) for loop in LOOPS}
            dim = envs["compiled"].action_spec().shape[0]
            actions = 0.3 * np.random.default_rng(0).uniform(-1, 1, (args.steps, dim))
            for r in range(args.repeats):
                for loop, env in envs.items():
                    rows.append({"task": task, "action_space": space, "loop": loop, "repeat": r,
                                 "env_steps_per_s": time_env(env, actions)})
                rows.append({"task": task, "action_space": space, "loop": "raw", "repeat": r,
                             "env_steps_per_s": time_raw(envs["reference"], args.steps)})
            for env in envs.values():
                env.close()
            med = pd.DataFrame(rows[-4 * args.repeats:]).groupby("loop")["env_steps_per_s"]
            med = med.median()
            print(f"{task:15s} {space:16s} compiled {med['compiled']:6.0f}  reference "
                  f"{med['reference']:6.0f}  numpy {med['numpy']:6.0f}  raw {med['raw']:6.0f}  "
                  f"compiled/reference {med['compiled'] / med['reference']:.2f}x  cost over raw "
                  f"{med['raw'] / med['compiled']:.2f}x (reference "
                  f"{med['raw'] / med['reference']:.2f}x)",
                  flush=True)
    table = pd.DataFrame(rows)
    write_stamped_csv(table, args.out, robot="panda", steps=args.steps)
    summary = table.groupby(["task", "action_space", "loop"])["env_steps_per_s"].median().unstack()
    summary["compiled_over_reference"] = summary["compiled"] / summary["reference"]
    summary["compiled_cost_over_raw"] = summary["raw"] / summary["compiled"]
    summary["reference_cost_over_raw"] = summary["raw"] / summary["reference"]
    print("\n" + summary.round(2).to_string())


if __name__ == "__main__":
    main()

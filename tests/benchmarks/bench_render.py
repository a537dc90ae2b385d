"""The wiping agent's camera with and without view-frustum culling, side by side in one run.

    python tests/benchmarks/bench_render.py [--steps 300] [--repeats 3]

For each arm, two wiping environments (48x48 image observation, vices) with the same seed and
the same random actions, one with ``task.cull_outside_view`` on (the default) and one with it
off, timed in turns over the repeats:

* ``render_ms``: one agent render (scene update, render, read-back) of the states the episode
  passes through;
* ``env_steps_per_s``: the environment's step rate (physics, control, meters, render), resets
  at episode ends included.

The two renders are checked equal on every timed state (culling leaves the image unchanged, bit
for bit). Prints the medians and the ratios and writes data/benchmarks/render.csv with the code
version.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_task_loop import time_env  # noqa: E402

from vicesbook.experiments.provenance import write_stamped_csv  # noqa: E402
from vicesbook.tasks import make  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def time_renders(env, actions) -> tuple[float, list[np.ndarray]]:
    """Median ms of one agent render over the states ``actions`` lead through, and the images."""
    env.reset()
    times, images = [], []
    for a in actions:
        t0 = time.perf_counter()
        image = env.task.render_agent_image(env.physics)
        times.append(time.perf_counter() - t0)
        images.append(image.copy())
        if env.step(a).last():
            env.reset()
    return float(np.median(times)) * 1e3, images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robots", nargs="+", default=["panda", "sawyer"])
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/render.csv"))
    args = parser.parse_args()
    rows = []
    for robot in args.robots:
        envs = {}
        for cull in (True, False):
            env = make("wiping", robot, "vices", seed=0, observation="image")
            env.task.cull_outside_view = cull
            envs[cull] = env
        dim = envs[True].action_spec().shape[0]
        actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, dim))
        for r in range(args.repeats):
            images = {}
            for cull, env in envs.items():
                ms, images[cull] = time_renders(env, actions)
                rate = time_env(env, actions)
                rows.append({"robot": robot, "culling": cull, "repeat": r, "render_ms": ms,
                             "env_steps_per_s": rate})
            same = all(np.array_equal(a, b) for a, b in zip(images[True], images[False]))
            if not same:
                raise AssertionError(f"{robot}: the culled render differs from the full render")
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.3f}"))
    med = table.groupby(["robot", "culling"]).median(numeric_only=True)
    for robot in args.robots:
        on, off = med.loc[(robot, True)], med.loc[(robot, False)]
        print(f"{robot}: render {off['render_ms']:.3f} -> {on['render_ms']:.3f} ms "
              f"(full / culled {off['render_ms'] / on['render_ms']:.2f}x); wiping env "
              f"{off['env_steps_per_s']:.0f} -> {on['env_steps_per_s']:.0f} steps/s "
              f"({on['env_steps_per_s'] / off['env_steps_per_s']:.2f}x); images equal")
    write_stamped_csv(table, args.out, steps=args.steps, task="wiping", action_space="vices",
                      observation="image")


if __name__ == "__main__":
    main()

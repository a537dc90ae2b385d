"""The wiping agent's camera with and without view-frustum culling, and with llvmpipe's
rasteriser threads or without (LP_NUM_THREADS), side by side in one run.

    python tests/benchmarks/bench_render.py [--steps 300] [--repeats 3] [--threads 0 2]

For each arm and each LP_NUM_THREADS (a process each, in turns over the repeats: Mesa reads it
once per process), two wiping environments (48x48 image observation, vices) with the same seed
and the same random actions, one with ``task.cull_outside_view`` on (the default) and one with it
off, each timed first once:

* ``render_ms``: one agent render (scene update, render, read-back) of the states the episode
  passes through;
* ``env_steps_per_s``: the environment's step rate (physics, control, meters, render), resets
  at episode ends included.

The renders are checked equal on every timed state (culling leaves the image unchanged, bit for
bit), and their digest equal for every LP_NUM_THREADS. Prints the medians and the ratios and
writes data/benchmarks/render.csv with the code version.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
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


def measure(robot: str, steps: int) -> list[dict]:
    """Both culling settings for one arm, in this process (one LP_NUM_THREADS)."""
    rows, images = [], {}
    envs = {}
    for cull in (True, False):
        env = make("wiping", robot, "vices", seed=0, observation="image")
        env.task.cull_outside_view = cull
        envs[cull] = env
    dim = envs[True].action_spec().shape[0]
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, dim))
    timings = {True: [], False: []}
    for order in ((True, False), (False, True)):  # each first once: no order bias
        for cull in order:
            ms, images[cull] = time_renders(envs[cull], actions)
            timings[cull].append((ms, time_env(envs[cull], actions)))
    for cull, pairs in timings.items():
        ms, rate = np.mean(pairs, axis=0)
        rows.append({"robot": robot, "culling": cull, "render_ms": ms, "env_steps_per_s": rate})
    if not all(np.array_equal(a, b) for a, b in zip(images[True], images[False])):
        raise AssertionError(f"{robot}: the culled render differs from the full render")
    digest = hashlib.sha256(b"".join(i.tobytes() for i in images[True])).hexdigest()
    for row in rows:
        row["images_sha256"] = digest[:16]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robots", nargs="+", default=["panda", "sawyer"])
    parser.add_argument("--threads", nargs="+", default=["0", "2"],
                        help="LP_NUM_THREADS values, each in its own process")
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/render.csv"))
    parser.add_argument("--one", nargs=2, metavar=("ROBOT", "STEPS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]))))
        return
    rows = []
    for r in range(args.repeats):
        for robot in args.robots:
            for threads in args.threads:
                env = {**os.environ, "LP_NUM_THREADS": threads}
                out = subprocess.run([sys.executable, __file__, "--one", robot, str(args.steps)],
                                     env=env, check=True, capture_output=True, text=True)
                for row in json.loads(out.stdout.strip().splitlines()[-1]):
                    rows.append({"repeat": r, "lp_num_threads": threads, **row})
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.3f}"))
    for robot in args.robots:
        if table[table.robot == robot].images_sha256.nunique() != 1:
            raise AssertionError(f"{robot}: LP_NUM_THREADS changed the images")
    med = table.groupby(["robot", "lp_num_threads", "culling"]).median(numeric_only=True)
    for robot in args.robots:
        base = med.loc[(robot, args.threads[-1], False)]
        print(f"\n{robot} (against LP_NUM_THREADS={args.threads[-1]} without culling: "
              f"{base['render_ms']:.3f} ms a render, {base['env_steps_per_s']:.0f} env steps/s)")
        for (rb, threads, cull), row in med.iterrows():
            if rb == robot:
                print(f"  LP_NUM_THREADS={threads} culling={str(cull):5s} render "
                      f"{row['render_ms']:.3f} ms ({base['render_ms'] / row['render_ms']:.2f}x), "
                      f"env {row['env_steps_per_s']:.0f} steps/s "
                      f"({row['env_steps_per_s'] / base['env_steps_per_s']:.2f}x)")
    print("images: the same with and without culling, and for every LP_NUM_THREADS")
    write_stamped_csv(table, args.out, steps=args.steps, task="wiping", action_space="vices",
                      observation="image")


if __name__ == "__main__":
    main()

"""Helper of bench_tasks.py: env steps/s of robosuite 1.5.2's Door and Wipe with its OSC
controller, run inside robosuite's own virtual environment (it needs mujoco==3.3.7):

    .venv-robosuite/bin/python tests/benchmarks/robosuite_rate.py --steps 300

Prints one JSON object per configuration. Not part of vicesbook (robosuite is only a yardstick).
"""

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import robosuite as suite
from robosuite.controllers import load_composite_controller_config


def rate(env_name: str, impedance: str, camera: bool, steps: int) -> float:
    config = load_composite_controller_config(robot="Panda")
    config["body_parts"]["right"]["impedance_mode"] = impedance
    env = suite.make(env_name, robots="Panda", controller_configs=config, has_renderer=False,
                     has_offscreen_renderer=camera, use_camera_obs=camera,
                     camera_names="agentview", camera_heights=48, camera_widths=48,
                     control_freq=20, horizon=10**6, reward_shaping=True)
    env.reset()
    low, high = env.action_spec
    rng = np.random.default_rng(0)
    actions = 0.3 * rng.uniform(low, high, size=(steps, low.size))
    for a in actions[:20]:  # warm-up
        env.step(a)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    for env_name in ("Door", "Wipe"):
        for impedance in ("fixed", "variable"):
            for camera in (False, True):
                if camera and env_name == "Door":
                    continue
                r = rate(env_name, impedance, camera, args.steps)
                print(json.dumps({"env": env_name, "impedance": impedance, "camera": camera,
                                  "steps_per_s": r}), flush=True)


if __name__ == "__main__":
    main()

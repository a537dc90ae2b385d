"""Reference trajectories: what every task does, step by step, for refactors that must change no number.

A case is task x action space x controller profile x task preset (3 x 8 x 2 x 2 = 96), plus the
sim-to-real proxy (``panda_real``) on each task and the reference (per-substep) loop on every
state-observation case of the ``paper`` profile. Each runs 30 control steps of seeded random
actions in [-1, 1] (an episode that ends restarts), and records per step: reward, discount, every
observation (images as a SHA-1 of their bytes), the reward terms, every meter of
``task.meters.summary()``, the last substep's ``ctrl``, ``qfrc_actuator``, ``qpos`` and ``qvel``.

    python tests/trajectories.py record OUT.npz      # record every case
    python tests/trajectories.py compare A.npz B.npz [KEY_SUFFIX...]
        # bit for bit; names the first difference; arrays whose key ends with a KEY_SUFFIX may
        # be missing from one file (a meter removed on purpose, e.g. meter/force_mean)

Bit-identical results are a property of one host and one build (MuJoCo, NumPy and BLAS pick
kernels by CPU); ``compare`` is for before/after a change on the same machine.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

TASKS = ("path_following", "door", "wiping")
STEPS = 30


def cases() -> list[dict]:
    from vicesbook.control.action_spaces import ACTION_SPACES
    out = []
    for task, space, profile, preset in itertools.product(TASKS, ACTION_SPACES, ("paper", "vicesbook"),
                                                          ("paper_text", "lineage")):
        out.append(dict(task=task, space=space, profile=profile, preset=preset, robot="panda",
                        compiled=True))
        if profile == "paper" and task != "wiping":
            out.append(dict(out[-1], compiled=False))
    for task in TASKS:
        out.append(dict(task=task, space="vices", profile="paper", preset="paper_text",
                        robot="panda_real", compiled=True))
    out.append(dict(task="wiping", space="vices", profile="paper", preset="lineage", robot="panda",
                    compiled=False, observation="lowdim"))
    return out


def case_name(c: dict) -> str:
    loop = "compiled" if c["compiled"] else "reference"
    obs = f"-{c['observation']}" if "observation" in c else ""
    return f"{c['task']}-{c['space']}-{c['profile']}-{c['preset']}-{c['robot']}-{loop}{obs}"


def record_case(c: dict) -> dict[str, np.ndarray]:
    from vicesbook.tasks import make
    opts = {"profile": c["profile"], "settings": c["preset"]}
    if "observation" in c:
        opts["observation"] = c["observation"]
    env = make(c["task"], c["robot"], c["space"], seed=7, **opts)
    env.uses_compiled_period = c["compiled"]
    rng = np.random.default_rng(11)
    spec = env.action_spec()
    rows: dict[str, list] = {}

    def add(key, value):
        rows.setdefault(key, []).append(value)

    ts = env.reset()
    task, physics = env.task, env.physics
    for _ in range(STEPS):
        if ts.last():
            ts = env.reset()
        action = rng.uniform(-1.0, 1.0, spec.shape)
        ts = env.step(action)
        add("reward", float(ts.reward))
        add("discount", float(ts.discount))
        add("last", float(ts.last()))
        for k, v in ts.observation.items():
            v = np.asarray(v)
            if v.dtype == np.uint8:
                add(f"obs/{k}", np.frombuffer(hashlib.sha1(v.tobytes()).digest(), np.uint8))
            else:
                add(f"obs/{k}", v.astype(np.float64).ravel())
        for k, v in sorted(task.meters.summary().items()):
            add(f"meter/{k}", float(v))
        add("terms", repr(sorted(task.last_reward_terms.items())))
        for k in ("ctrl", "qfrc_actuator", "qpos", "qvel"):
            add(f"data/{k}", np.array(getattr(physics.data, k), dtype=np.float64))
    out = {}
    for k, v in rows.items():
        if k == "terms":
            out[k] = np.array(v)
        elif len({np.shape(x) for x in v}) == 1:
            out[k] = np.array(v)
        else:  # an observation whose size changes (none today): keep it flat
            out[k] = np.concatenate([np.ravel(x) for x in v])
    return out


def record(path: str) -> None:
    from tqdm import tqdm
    arrays = {}
    for c in tqdm(cases(), desc="trajectories"):
        for k, v in record_case(c).items():
            arrays[f"{case_name(c)}|{k}"] = v
    np.savez_compressed(path, **arrays)


def compare(a_path: str, b_path: str, removed: tuple[str, ...] = ()) -> int:
    a, b = np.load(a_path), np.load(b_path)
    missing = sorted(k for k in set(a.files) ^ set(b.files) if not k.endswith(tuple(removed)))
    bad = []
    for key in sorted(set(a.files) & set(b.files)):
        x, y = a[key], b[key]
        same = x.shape == y.shape and x.dtype == y.dtype and (
            np.array_equal(x, y) if x.dtype.kind in "US" else x.tobytes() == y.tobytes())
        if not same:
            bad.append(key)
    for key in missing:
        print(f"only in one file: {key}")
    for key in bad[:20]:
        x, y = a[key], b[key]
        where = ""
        if x.shape == y.shape and x.dtype.kind == "f":
            steps = np.nonzero(np.any((x != y).reshape(len(x), -1), axis=1))[0]
            where = f" (first differing step {steps[0]}, max |diff| {np.max(np.abs(x - y)):.3g})"
        print(f"differs: {key}{where}")
    n = len(set(a.files) & set(b.files))
    print(f"{n - len(bad)} of {n} arrays bit-identical; {len(bad)} differ, {len(missing)} unmatched")
    return 1 if bad or missing else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "record":
        record(sys.argv[2])
    elif len(sys.argv) >= 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3], tuple(sys.argv[4:])))
    else:
        sys.exit(__doc__)

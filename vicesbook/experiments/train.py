"""Train PPO on one task x robot x action space; resumable, with a tidy metrics table.

A run directory holds:

* ``config.json``: the environment spec, the PPO config, code version and software versions;
* ``metrics.csv``: one row per PPO iteration (env steps, episode return / success / energy /
  force, losses, KL, fps), rewritten atomically after every iteration;
* ``checkpoint.pt``: learner state after the last finished iteration, written atomically
  (temporary file, fsync, rename), so a run killed at any moment leaves either the previous or
  the new checkpoint, never a torn one;
* ``done.json``: written when the run has finished (sweeps skip such runs).

``resume=True`` continues from ``checkpoint.pt``: iterations are pure functions of the checkpoint
(see :mod:`vicesbook.rl.ppo`), so the resumed table equals the uninterrupted one.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import pandas as pd
import torch
from tqdm.auto import tqdm

from vicesbook.experiments.provenance import code_version, software
from vicesbook.rl.ppo import PPO, PPOConfig
from vicesbook.rl.workers import EnvSpec, VecEnv


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint written by :func:`train`, with a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"{path} is not a readable vicesbook checkpoint ({e})") from None
    if not isinstance(ckpt, dict) or "env_spec" not in ckpt or "learner" not in ckpt:
        raise ValueError(f"{path} is not a vicesbook checkpoint (missing env_spec / learner)")
    return ckpt


def _check_same_run(ckpt: dict, spec: EnvSpec, config: PPOConfig, path: Path) -> None:
    saved_spec, saved_cfg = ckpt["env_spec"], ckpt["ppo_config"]
    for key, value in spec.to_dict().items():
        if saved_spec.get(key) != value:
            raise ValueError(f"cannot resume {path}: it was trained with {key}="
                             f"{saved_spec.get(key)!r}, this run asks for {key}={value!r}")
    current = asdict(config)
    for key in ("num_envs", "rollout_steps", "seed", "epochs", "minibatches", "hidden"):
        saved, now = saved_cfg.get(key), current[key]
        if (list(saved) if isinstance(saved, (list, tuple)) else saved) != \
                (list(now) if isinstance(now, (list, tuple)) else now):
            raise ValueError(f"cannot resume {path}: PPO option {key} was {saved!r}, now {now!r}")


def train(task: str, robot: str = "panda", action_space: str = "vices", seed: int = 0,
          steps: int = 1_000_000, out: str | Path = "runs/run", resume: bool = False,
          workers: int | None = None, task_options: dict | None = None,
          ppo_options: dict | None = None,
          progress: Callable[[dict], None] | None = None, show_progress: bool = True,
          stop_after_iterations: int | None = None) -> pd.DataFrame:
    """Train PPO and return the metrics table (also in ``out/metrics.csv``).

    Args:
        task, robot, action_space: what to train (names as in :func:`vicesbook.tasks.make`;
            ``task="toy"`` is the tiny point-mass task for tests).
        seed: seeds the learner and every environment.
        steps: total environment steps (>= 1).
        out: run directory.
        resume: continue from ``out/checkpoint.pt`` (error if it belongs to another run).
        workers: worker processes (None: one per environment; 0: in-process).
        task_options: options for the task constructor.
        ppo_options: overrides of :class:`PPOConfig` fields.
        progress: called with each iteration's metrics row (e.g. a notebook's live plot).
        show_progress: draw a tqdm bar.
        stop_after_iterations: stop early after this many iterations *in this call* (tests of
            interruption; the run stays resumable).
    """
    if steps < 1:
        raise ValueError(f"steps must be a positive number of environment steps, got {steps}")
    spec = EnvSpec(task, robot, action_space, dict(task_options or {}))
    if task != "toy":
        from vicesbook.tasks import make  # validates names with a clear error, cheaply
        make(task, robot, action_space, seed=0, **spec.options).close()
    config = PPOConfig.from_dict({"seed": seed, "total_steps": steps, **(ppo_options or {})})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, metrics_path = out / "checkpoint.pt", out / "metrics.csv"
    rows: list[dict] = []
    ckpt = None
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        _check_same_run(ckpt, spec, config, ckpt_path)
        rows = ckpt["rows"]
    elif not resume and ckpt_path.exists():
        raise FileExistsError(f"{out} already holds a run; pass resume=True (--resume) to continue "
                              f"it or choose another output folder")
    meta = {"env_spec": spec.to_dict(), "ppo_config": asdict(config),
            "code_version": code_version(), "software": software()}
    atomic_write_bytes(out / "config.json", json.dumps(meta, indent=2).encode())

    torch.set_num_threads(config.torch_threads)
    env = VecEnv(spec, config.num_envs, workers)
    try:
        learner = PPO(config, env, env.episode_steps)
        if ckpt is not None:
            learner.load_state_dict(ckpt["learner"])
        bar = tqdm(total=learner.iterations * learner.batch, initial=learner.iteration_done *
                   learner.batch, unit="step", desc=f"{task}/{robot}/{action_space}/s{seed}",
                   disable=not show_progress)
        done_now = 0
        while learner.iteration_done < learner.iterations:
            row = learner.iteration()
            row.update({"task": task, "robot": robot, "action_space": action_space, "seed": seed})
            rows.append(row)
            atomic_torch_save({"env_spec": spec.to_dict(), "ppo_config": asdict(config),
                               "learner": learner.state_dict(), "rows": rows,
                               "obs_dim": env.obs_dim, "act_dim": env.act_dim,
                               "image_shape": env.image_shape, "code_version": meta["code_version"]},
                              ckpt_path)
            atomic_write_bytes(metrics_path, pd.DataFrame(rows).to_csv(index=False).encode())
            bar.update(learner.batch)
            bar.set_postfix(ret=f"{row['episode/return']:.1f}", succ=f"{row['episode/success']:.2f}")
            if progress is not None:
                progress(row)
            done_now += 1
            if stop_after_iterations is not None and done_now >= stop_after_iterations:
                break
        bar.close()
        if learner.iteration_done >= learner.iterations:
            atomic_write_bytes(out / "done.json", json.dumps(
                {"iterations": learner.iteration_done, "env_steps": rows[-1]["env_steps"],
                 "code_version": meta["code_version"]}).encode())
    finally:
        env.close()
    return pd.DataFrame(rows)

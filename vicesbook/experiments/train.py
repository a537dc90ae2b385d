"""Train PPO on one task x robot x action space; resumable, with a tidy metrics table.

A run directory holds:

* ``config.json``: the environment spec, the PPO config, code version (of the latest start)
  and software versions;
* ``metrics.csv``: one row per PPO iteration (env steps, episode return / success / energy /
  force, losses, KL, fps, and the ``code_version`` that made it: a run resumed on newer code
  keeps each row's), rewritten atomically after every iteration;
* ``checkpoint.pt``: learner state after the last finished iteration, written atomically
  (temporary file, fsync, rename), so a run killed at any moment leaves either the previous or
  the new checkpoint, never a torn one;
* ``done.json``: written when the run has finished (sweeps skip such runs).

``resume=True`` continues from ``checkpoint.pt``: iterations are pure functions of the checkpoint
(see :mod:`vicesbook.rl.ppo`), so the resumed table equals the uninterrupted one.

``deadline`` (a ``time.time()`` value) stops a run *before* it: an iteration is started only if
its estimated duration (the slowest iteration measured in this call, else the previous rows'
rate, else ``iteration_seconds``), with a 25 % margin, ends before the deadline; the checkpoint is
then whole and the run resumable. A run holds ``out/.lock`` (``flock``) while it trains, so two
processes never train the same directory at once.

:func:`branch` starts a new run from another run's checkpoint with changed task options and a
new total budget (the paper's phase 2: path following continued with the energy penalty).

The controller ``profile`` (``paper`` by default, or ``vicesbook``) is a task option; it is
always written into ``config.json`` and the checkpoint's environment spec (toy tasks ignore it).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from vicesbook.experiments.provenance import code_version, portable_path, software
from vicesbook.experiments.rundir import (CHECKPOINT_FORMAT, atomic_torch_save, atomic_write_bytes,
                                          ensure_writable, load_checkpoint, lock_run, read_json)
from vicesbook.rl.ppo import PPO, PPOConfig
from vicesbook.rl.workers import EnvSpec, VecEnv
from vicesbook.tasks.settings import SETTINGS_CLASSES, resolve_settings

PROFILES = ("paper", "vicesbook")
DEADLINE_MARGIN = 1.25  # an iteration is started only if 1.25 x its estimated time fits


def resolve_task_options(task: str, task_options: dict | None, profile) -> dict:
    """Task options with the controller profile inserted (``paper`` unless told otherwise)."""
    options = dict(task_options or {})
    if profile is None:
        profile = options.get("profile", "paper")
    elif "profile" in options and options["profile"] != profile:
        raise ValueError(f"profile={profile!r} contradicts task option "
                         f"profile={options['profile']!r}")
    if isinstance(profile, str) and profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    options["profile"] = profile
    return options


def _check_same_run(ckpt: dict, spec: EnvSpec, config: PPOConfig, path: Path,
                    extend: bool = False) -> None:
    """Refuse a resume that would not continue the same run: every task option and every PPO
    option must match (``torch_threads`` included: 1 against 2 threads changes results by ~1e-5
    after 8k steps). A different ``total_steps`` is allowed only with ``extend=True``: the run
    then continues to the new total, its learning-rate schedule recomputed from the next
    iteration on."""
    saved_spec, saved_cfg = ckpt["env_spec"], ckpt["ppo_config"]
    for key, value in spec.to_dict().items():
        if saved_spec.get(key) != value:
            raise ValueError(f"cannot resume {path}: it was trained with {key}="
                             f"{saved_spec.get(key)!r}, this run asks for {key}={value!r}")
    current = asdict(config)
    for key, now in current.items():
        if key not in saved_cfg:  # an option added after the checkpoint was written
            continue
        saved = saved_cfg[key]
        if (list(saved) if isinstance(saved, (list, tuple)) else saved) == \
                (list(now) if isinstance(now, (list, tuple)) else now):
            continue
        if key == "total_steps":
            if extend:
                continue
            raise ValueError(f"cannot resume {path}: it was planned for {saved:,} env steps, this "
                             f"call asks for {now:,}; pass extend=True (--extend) to change the "
                             f"run's total (its learning-rate schedule follows the new total)")
        raise ValueError(f"cannot resume {path}: PPO option {key} was {saved!r}, now {now!r}")


def check_settings_unchanged(run_dir: str | Path, task: str, options: dict, what: str) -> None:
    """Refuse to ``what`` (resume, branch from, evaluate) a run whose task settings, resolved
    today from its options (a preset name, a mixed or full dict), differ from the fields its
    ``config.json`` recorded (``task_settings``): a preset edited since the run was trained
    would otherwise change its task silently. A field added since the run was recorded counts
    as its default (a new field's default is the behaviour the code had before it: e.g. the
    door's ``horizon_steps`` 200, its 10 s). Runs recorded before task settings existed, and
    tasks without settings, pass."""
    recorded = (read_json(Path(run_dir) / "config.json") or {}).get("task_settings")
    if not recorded or task not in SETTINGS_CLASSES:
        return
    defaults = SETTINGS_CLASSES[task]().to_dict()
    recorded = {**defaults, **recorded}
    now = resolve_settings(task, options.get("settings")).to_dict()
    changed = [f"{k} was {recorded[k]!r}, now {now[k]!r}" for k in now
               if k != "name" and recorded[k] != now[k]]
    if changed:
        raise ValueError(f"cannot {what} {run_dir}: its task settings "
                         f"({recorded.get('name', '?')}) changed since it was trained: "
                         f"{'; '.join(changed)}. To use the recorded values, pass them as the "
                         f"settings (config.json's task_settings)")


def train(task: str, robot: str = "panda", action_space: str = "vices", seed: int = 0,
          steps: int = 1_000_000, out: str | Path = "runs/run", resume: bool = False,
          workers: int | None = None, task_options: dict | None = None,
          ppo_options: dict | None = None,
          progress: Callable[[dict], None] | None = None, show_progress: bool = True,
          stop_after_iterations: int | None = None, profile: str | None = None,
          deadline: float | None = None, iteration_seconds: float | None = None,
          start_method: str | None = None, extend: bool = False) -> pd.DataFrame:
    """Train PPO and return the metrics table (also in ``out/metrics.csv``).

    Args:
        task, robot, action_space: what to train (names as in :func:`vicesbook.tasks.make`;
            ``task="toy"`` is the tiny point-mass task for tests).
        seed: seeds the learner and every environment.
        steps: total environment steps (>= 1).
        out: run directory.
        resume: continue from ``out/checkpoint.pt`` (error if it belongs to another run).
        workers: worker processes (0: in-process; None: one process per core, the learner's
            included: see :func:`vicesbook.rl.workers.default_layout`).
        task_options: options for the task constructor.
        ppo_options: overrides of :class:`PPOConfig` fields.
        progress: called with each iteration's metrics row (e.g. a notebook's live plot).
        show_progress: draw a tqdm bar.
        stop_after_iterations: stop early after this many iterations *in this call* (tests of
            interruption; the run stays resumable).
        profile: controller profile, ``paper`` (default) or ``vicesbook`` (or a
            ``ControllerProfile``); goes into the task options as ``profile``.
        deadline: ``time.time()`` by which this call must have returned (see the module
            docstring); None: no deadline.
        iteration_seconds: estimated duration of one iteration, used against ``deadline`` until
            one has been measured.
        start_method: how worker processes start (see :mod:`vicesbook.rl.workers`).
        extend: with ``resume``, allow a ``steps`` different from the run's planned total (the
            run continues to the new total); without it a different total is refused.

    Everything is validated before anything is written: a failed call leaves an existing run's
    files as they were.
    """
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive number of environment steps, got {steps!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if workers is not None and (not isinstance(workers, (int, np.integer)) or workers < 0):
        raise ValueError(f"workers must be an integer >= 0 (0: in-process) or None (one per "
                         f"environment), got {workers!r}")
    spec = EnvSpec(task, robot, action_space, resolve_task_options(task, task_options, profile))
    if not task.startswith("toy"):
        from vicesbook.tasks import check_names
        check_names(task, robot, action_space, spec.options)
    config = PPOConfig.from_dict({"seed": seed, "total_steps": steps, **(ppo_options or {})})
    out = Path(out)
    ckpt_path = out / "checkpoint.pt"
    rows: list[dict] = []
    ckpt = None
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        _check_same_run(ckpt, spec, config, ckpt_path, extend=extend)
        check_settings_unchanged(out, spec.task, spec.options, "resume")
        rows = ckpt["rows"]
    elif not resume and ckpt_path.exists():
        raise FileExistsError(f"{out} already holds a run; pass resume=True (--resume) to continue "
                              f"it or choose another output folder")
    ensure_writable(out)
    lock = lock_run(out)
    try:
        return _train_locked(spec, config, out, ckpt, rows, workers, progress, show_progress,
                             stop_after_iterations, deadline, iteration_seconds, start_method)
    finally:
        lock.close()


def _run_meta(spec, config, ckpt) -> dict:
    """``config.json``: the environment spec, the PPO config, the code and software versions,
    every field of the task settings the run trains under, and the run it branched from."""
    meta = {"env_spec": spec.to_dict(), "ppo_config": asdict(config),
            "code_version": code_version(), "software": software()}
    if spec.task in SETTINGS_CLASSES:
        meta["task_settings"] = resolve_settings(spec.task,
                                                 spec.options.get("settings")).to_dict()
    if ckpt is not None and "branched_from" in ckpt:
        meta["branched_from"] = ckpt["branched_from"]
    return meta


def _checkpoint(spec, config, learner, rows, env, meta) -> dict:
    """The checkpoint after an iteration: the learner's state and the rows so far."""
    state = {"format": CHECKPOINT_FORMAT, "env_spec": spec.to_dict(), "ppo_config": asdict(config),
             "learner": learner.state_dict(), "rows": rows, "obs_dim": env.obs_dim,
             "act_dim": env.act_dim, "image_shape": env.image_shape,
             "code_version": meta["code_version"]}
    if "branched_from" in meta:
        state["branched_from"] = meta["branched_from"]
    return state


def _train_locked(spec, config, out, ckpt, rows, workers, progress, show_progress,
                  stop_after_iterations, deadline, iteration_seconds, start_method):
    task, robot, action_space, seed = spec.task, spec.robot, spec.action_space, config.seed
    ckpt_path, metrics_path = out / "checkpoint.pt", out / "metrics.csv"
    torch.set_num_threads(config.torch_threads)
    # the environments are built first (in the workers, if any: the parent must not render
    # before they fork); bad task names or options raise ValueError here
    env = VecEnv(spec, config.num_envs, workers, start_method=start_method)
    try:
        meta = _run_meta(spec, config, ckpt)
        atomic_write_bytes(out / "config.json", json.dumps(meta, indent=2, default=str).encode())
        learner = PPO(config, env, env.episode_steps)
        if ckpt is not None:
            learner.load_state_dict(ckpt["learner"])
        bar = tqdm(total=learner.iterations * learner.batch, initial=learner.iteration_done *
                   learner.batch, unit="step", desc=f"{task}/{robot}/{action_space}/s{seed}",
                   disable=not show_progress)
        done_now, slowest = 0, None
        if rows and rows[-1].get("charts/fps"):  # a measured rate beats the caller's estimate
            iteration_seconds = learner.batch / float(rows[-1]["charts/fps"])
        while learner.iteration_done < learner.iterations:
            estimate = slowest if slowest is not None else iteration_seconds
            if deadline is not None and time.time() + DEADLINE_MARGIN * (estimate or 0.0) \
                    > deadline:
                break
            started = time.time()
            row = learner.iteration()
            # the code that made this iteration: a run resumed on newer code keeps each row's
            row.update({"task": task, "robot": robot, "action_space": action_space, "seed": seed,
                        "code_version": meta["code_version"]})
            rows.append(row)
            atomic_torch_save(_checkpoint(spec, config, learner, rows, env, meta), ckpt_path)
            atomic_write_bytes(metrics_path, pd.DataFrame(rows).to_csv(index=False).encode())
            bar.update(learner.batch)
            bar.set_postfix(ret=f"{row['episode/return']:.1f}",
                            succ=f"{row['episode/success']:.2f}")
            if progress is not None:
                progress(row)
            done_now += 1
            took = time.time() - started
            slowest = took if slowest is None else max(slowest, took)
            if stop_after_iterations is not None and done_now >= stop_after_iterations:
                break
        bar.close()
        if learner.iteration_done >= learner.iterations:
            atomic_write_bytes(out / "done.json", json.dumps(
                {"iterations": learner.iteration_done,
                 "env_steps": learner.iteration_done * learner.batch,
                 "code_version": meta["code_version"]}).encode())
    finally:
        env.close()
    return pd.DataFrame(rows)


def branch(source: str | Path, out: str | Path, task_options: dict | None = None,
           steps: int | None = None) -> Path:
    """Start run ``out`` from the checkpoint ``source`` with updated task options and a new total
    budget ``steps`` (env steps, counted from the source run's start); returns its checkpoint.

    The learner state (weights, optimiser, normalisers, iteration count, random generator) is
    kept; the metrics table of the new run starts empty (its iterations continue the source's
    numbering and env steps). The new run is then trained with ``train(..., resume=True)`` and
    the same ``task_options`` and ``steps``. ``out/checkpoint.pt`` records ``branched_from``
    (source path, iteration, env steps, code version). Refuses to overwrite an existing run.
    """
    source, out = Path(source), Path(out)
    ckpt = load_checkpoint(source)
    check_settings_unchanged(source.parent, ckpt["env_spec"]["task"],
                             ckpt["env_spec"].get("options", {}), "branch from")
    out.mkdir(parents=True, exist_ok=True)
    target = out / "checkpoint.pt"
    if target.exists():
        raise FileExistsError(f"{out} already holds a run; train it with resume=True")
    spec = dict(ckpt["env_spec"])
    spec["options"] = {**spec["options"], **(task_options or {})}
    cfg = dict(ckpt["ppo_config"])
    done = ckpt["learner"]["iteration_done"]
    rows = ckpt["rows"]
    if steps is not None:
        cfg["total_steps"] = int(steps)
    # the source's options were upgraded on loading (LEGACY_TASK_DEFAULTS): they are complete
    ckpt = {**ckpt, "format": CHECKPOINT_FORMAT, "env_spec": spec, "ppo_config": cfg, "rows": [],
            "branched_from": {"checkpoint": portable_path(source), "iteration": done,
                              "env_steps": int(rows[-1]["env_steps"]) if rows else 0,
                              "code_version": ckpt.get("code_version")}}
    atomic_torch_save(ckpt, target)
    return target


def add_arguments(sub) -> None:
    """The ``train`` command's parser (``python -m vicesbook train``)."""
    from vicesbook.cli_args import _json, _non_negative, _positive, add_command
    from vicesbook.control.action_spaces import ACTION_SPACES
    from vicesbook.control.profile import PROFILES as CONTROLLER_PROFILES
    from vicesbook.rl.toy import TOYS
    from vicesbook.robots.specs import ARMS
    from vicesbook.tasks import TASKS
    from vicesbook.tasks.settings import PRESETS_NAMES

    t = add_command(sub, "train", "train PPO on one task x robot x action space")
    t.add_argument("--task", required=True, choices=list(TASKS) + list(TOYS),
                   help="one of the paper's three tasks (toy tasks: for tests)")
    t.add_argument("--robot", default="panda", choices=list(ARMS), help="arm to train on")
    t.add_argument("--action-space", default="vices", choices=list(ACTION_SPACES),
                   help="one of the eight")
    t.add_argument("--seed", type=_non_negative, default=0, help="seeds everything random")
    t.add_argument("--steps", type=_positive, default=1_000_000, help="total env steps")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--resume", action="store_true", help="continue the run in --out")
    t.add_argument("--extend", action="store_true",
                   help="with --resume: change the run's total to --steps (without it a "
                        "different total is refused)")
    t.add_argument("--workers", type=_non_negative, default=None,
                   help="worker processes (0: in-process; default: one process per core, "
                        "the learner's included)")
    t.add_argument("--task-options", type=_json, default={},
                   help='JSON object of task options, e.g. \'{"observation": "lowdim"}\'')
    t.add_argument("--ppo", type=_json, default={}, help="JSON object of PPOConfig overrides")
    t.add_argument("--profile", choices=list(CONTROLLER_PROFILES), default="paper",
                   help="controller profile")
    t.add_argument("--settings", choices=PRESETS_NAMES, default=None,
                   help="task settings preset (default paper_text; lineage: the authors' task "
                        "code; see vicesbook.tasks.settings)")


def main(args) -> int:
    """Run the ``train`` command; returns the exit status."""
    options = dict(args.task_options)
    if args.settings is not None:
        if options.get("settings", args.settings) != args.settings:
            raise ValueError(f"--settings {args.settings} contradicts --task-options "
                             f"settings={options['settings']!r}")
        options["settings"] = args.settings
    table = train(args.task, args.robot, args.action_space, args.seed, args.steps, args.out,
                  resume=args.resume, workers=args.workers, task_options=options,
                  ppo_options=args.ppo, profile=args.profile, extend=args.extend)
    last = table.iloc[-1]
    print(f"trained {int(last['env_steps'])} steps: return {last['episode/return']:.2f}, "
          f"success {last['episode/success']:.3f}; table: {args.out}/metrics.csv")
    return 0

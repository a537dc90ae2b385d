"""Evaluate a trained policy on any robot (zero-shot transfer), with optional video.

``evaluate(checkpoint, robot="sawyer")`` builds the checkpoint's task and action space on the
given robot and runs the policy's mean action (deterministic) for ``episodes`` episodes, each
from a different seeded start. The observation (end-effector pose and velocity in the task
frame, task state) has the same meaning on every arm, so a policy can be moved unchanged.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from vicesbook.experiments.provenance import code_version, portable_path
from vicesbook.experiments.rundir import load_checkpoint
from vicesbook.experiments.train import check_settings_unchanged
from vicesbook.rl.ppo import Policy
from vicesbook.rl.workers import EnvSpec, flatten


def load_policy(checkpoint: str | Path | dict) -> Policy:
    """The :class:`~vicesbook.rl.ppo.Policy` of a ``checkpoint.pt`` (or of an already loaded
    checkpoint dict), with a clear error if the file is not a checkpoint of this format."""
    if isinstance(checkpoint, dict):
        return Policy.from_checkpoint(checkpoint)
    return Policy.from_checkpoint(load_checkpoint(checkpoint), str(checkpoint))


def load_run_policy(checkpoint: str | Path | dict, what: str, task: str | None = None,
                    check_settings: bool = True) -> tuple[Policy, dict]:
    """The policy of a run's ``checkpoint`` and a copy of its environment spec (task, robot,
    action space, options), ready to edit, for a tool that will ``what`` it ("evaluate", "run
    the sim-to-real protocol on", ...). ``task``: the task the tool reads; a checkpoint trained
    on another is an error naming both. ``check_settings``: refuse a checkpoint file whose run's
    task settings changed since it was trained (:func:`~vicesbook.experiments.train.
    check_settings_unchanged`); pass ``False`` where the caller sets the settings itself. An
    already loaded checkpoint dict has no run folder to check against."""
    policy = load_policy(checkpoint)
    spec = dict(policy.env_spec)
    if task is not None and spec["task"] != task:
        source = "a loaded checkpoint" if isinstance(checkpoint, dict) else str(checkpoint)
        raise ValueError(f"cannot {what} {source}: it was trained on {spec['task']!r}, and this "
                         f"reads {task!r} policies")
    if check_settings and not isinstance(checkpoint, dict):
        check_settings_unchanged(Path(checkpoint).parent, spec["task"],
                                 spec.get("options") or {}, what)
    return policy, spec


def _trace_row(env, episode: int, step: int, action: np.ndarray, ts) -> dict:
    """One control step of an episode: the decoded action (physical values per field and axis),
    the task-frame tool position, the task's progress and the step's reward and peak force."""
    row = {"episode": episode, "step": step, "reward": float(ts.reward)}
    task = getattr(env, "task", None)
    space = getattr(getattr(task, "controller", None), "space", None)
    if space is not None:
        for name, value in space.decode(action).items():
            for i, v in enumerate(np.atleast_1d(value)):
                row[f"{name}_{i}"] = float(v)
    if "ee_pos" in ts.observation:
        row.update({f"ee_pos_{i}": float(v) for i, v in enumerate(ts.observation["ee_pos"])})
    if hasattr(task, "n_hit"):
        row["n_hit"] = int(task.n_hit)
    if hasattr(task, "step_record"):  # the paper's tasks (a toy task has no meters)
        row["force_max"] = task.step_record().force_max
    return row


def stiffness_rise(trace: pd.DataFrame, via_offsets: np.ndarray, window: int = 10) -> float:
    """Claim 10's statistic (paper Fig. 4): after each via-point hit, how much the commanded
    stiffness rises on the task-frame axis along which the next via-point lies (the larger
    ``|component|`` of next - current), 1/s^2: the mean stiffness on that axis over the
    ``window`` control steps after the hit minus the mean over the ``window`` steps up to it,
    averaged over every hit with a next via-point in every episode. NaN without such hits.

    ``trace`` needs the columns ``episode``, ``step``, ``n_hit`` and ``stiffness_0..2`` (a
    :func:`evaluate` trace of a ``vices`` policy)."""
    rises = []
    for _, ep in trace.sort_values(["episode", "step"]).groupby("episode"):
        hits = ep["n_hit"].to_numpy()
        for t in np.flatnonzero(np.diff(hits, prepend=0) > 0):
            h = int(hits[t])  # via-points passed after step t; the next one is via_offsets[h]
            if h >= len(via_offsets) or t + 1 >= len(ep):
                continue
            axis = int(np.argmax(np.abs(via_offsets[h] - via_offsets[h - 1])))
            k = ep[f"stiffness_{axis}"].to_numpy()
            before, after = k[max(0, t - window + 1):t + 1], k[t + 1:t + 1 + window]
            rises.append(after.mean() - before.mean())
    return float(np.mean(rises)) if rises else float("nan")


def evaluate(checkpoint: str | Path, robot: str | None = None, episodes: int = 20,
             seed: int = 10_000, video: str | Path | None = None,
             action_space: str | None = None, trace: bool = False,
             task_options: dict | None = None, video_size: tuple[int, int] = (360, 480),
             video_every: int = 1):
    """Per-episode success, return, energy, force for a checkpoint on ``robot``.

    ``video``: an mp4 of the first episode, ``video_size`` (height, width), one frame every
    ``video_every`` control steps (played in real time).

    ``task_options`` override the checkpoint's task options for this evaluation only, e.g.
    ``{"settings": "lineage"}`` or a settings dict with one field changed (a re-analysis:
    ``{"settings": {**PRESETS["door"]["paper_text"].to_dict(), "unsafe_success": "zero"}}``);
    the observation and action interfaces are the same under every settings preset.

    ``action_space``, if given, must equal the checkpoint's (a policy only makes sense in the
    action space it was trained in): a mismatch is an error naming both. ``trace=True`` also
    returns a per-step table (see :func:`_trace_row`): ``(episodes_table, trace_table)``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if int(video_every) != video_every or video_every < 1:
        raise ValueError(f"video_every must be a positive whole number of steps, got "
                         f"{video_every!r}")
    policy, spec = load_run_policy(checkpoint, "evaluate",
                                   check_settings=not (task_options or {}).get("settings"))
    if action_space is not None and action_space != spec["action_space"]:
        raise ValueError(f"checkpoint was trained in action space {spec['action_space']!r}; "
                         f"it cannot be evaluated in {action_space!r}")
    trained_on = spec["robot"]
    spec["robot"] = robot or trained_on
    if task_options:
        spec["options"] = {**spec.get("options", {}), **task_options}
    env_spec = EnvSpec(**spec)
    version = code_version()
    rows, starts, steps = [], set(), []
    for episode in range(episodes):
        env = env_spec.make(seed=seed + episode)
        frames = [] if (video is not None and episode == 0) else None
        ts = env.reset()
        starts.add(flatten(ts.observation)[0].round(12).tobytes())
        total = 0.0
        step = 0
        while not ts.last():
            action = policy(ts.observation)
            ts = env.step(action)
            total += ts.reward
            if trace:
                steps.append(_trace_row(env, episode, step, action, ts))
            step += 1
            if frames is not None and step % video_every == 0:
                frames.append(env.physics.render(*video_size, camera_id=env.task.video_camera))
        row = {"episode": episode, "seed": seed + episode, "return": total,
               "robot": env_spec.robot, "trained_on": trained_on, "task": env_spec.task,
               "action_space": env_spec.action_space, "checkpoint": portable_path(checkpoint),
               "code_version": version}
        summary = getattr(getattr(env, "task", None), "episode_summary", None) or \
            getattr(env, "episode_summary", None)  # toy tasks have no composer task
        row.update(summary() if summary is not None else {})
        rows.append(row)
        if frames is not None:
            from vicesbook.tasks.video import FPS, save_video
            save_video(frames, video, fps=FPS / video_every)
        env.close()
    if episodes > 1 and len(starts) == 1:
        warnings.warn(f"all {episodes} evaluation episodes started from the same state (is the "
                      f"task's start_noise 0?): their spread says nothing about robustness, and a "
                      f"confidence interval over them is 0", stacklevel=2)
    if trace:
        return pd.DataFrame(rows), pd.DataFrame(steps)
    return pd.DataFrame(rows)


def add_arguments(sub) -> None:
    """The ``evaluate`` command's parser (``python -m vicesbook evaluate``)."""
    from vicesbook.cli_args import _non_negative, _positive, add_command
    from vicesbook.robots.specs import ARMS, PROXY_ARMS
    from vicesbook.tasks.settings import PRESETS_NAMES

    e = add_command(sub, "evaluate", "evaluate a checkpoint on any robot")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--robot", default=None, choices=list(ARMS) + list(PROXY_ARMS),
                   help="default: the robot it was trained on (panda_real: the sim-to-real "
                        "proxy)")
    e.add_argument("--episodes", type=_positive, default=20)
    e.add_argument("--seed", type=_non_negative, default=10_000,
                   help="seed of the first episode (then +1 per episode)")
    e.add_argument("--video", default=None, help="write the first episode as mp4")
    e.add_argument("--csv", default=None, help="write per-episode results")
    e.add_argument("--settings", choices=PRESETS_NAMES, default=None,
                   help="evaluate under these task settings (default: the checkpoint's)")


def main(args) -> int:
    """Run the ``evaluate`` command: a summary of the episodes on stdout; returns the exit
    status."""
    table = evaluate(args.checkpoint, args.robot, args.episodes, args.seed, args.video,
                     task_options=({"settings": args.settings} if args.settings else None))
    cols = [c for c in ("success", "return", "energy", "force_mean_contact", "force_max",
                        "joint_limit_hits") if c in table]
    print(table[cols].describe().loc[["mean", "std", "min", "max"]].to_string())
    if args.csv:
        table.to_csv(args.csv, index=False)
    return 0

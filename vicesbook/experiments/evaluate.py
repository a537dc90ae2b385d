"""Evaluate a trained policy on any robot (zero-shot transfer), with optional video.

``evaluate(checkpoint, robot="sawyer")`` builds the checkpoint's task and action space on the
given robot and runs the policy's mean action (deterministic) for ``episodes`` episodes, each
from a different seeded start. The observation (end-effector pose and velocity in the robot's
base frame, task state) has the same meaning on every arm, so a policy can be moved unchanged.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from vicesbook.experiments.provenance import code_version, portable_path
from vicesbook.experiments.train import load_checkpoint
from vicesbook.rl.ppo import Agent, PPOConfig, RunningMeanStd
from vicesbook.rl.workers import EnvSpec, flatten


class Policy:
    """A trained policy as a function ``observation dict -> action`` (mean action)."""

    def __init__(self, checkpoint: str | Path | dict) -> None:
        ckpt = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
        where = "the checkpoint" if isinstance(checkpoint, dict) else str(checkpoint)
        try:
            cfg = PPOConfig.from_dict(ckpt["ppo_config"])
            self.config, self.env_spec = cfg, ckpt["env_spec"]
            self.agent = Agent(ckpt["obs_dim"], ckpt["act_dim"], cfg.hidden, cfg.init_log_std,
                               tuple(ckpt["image_shape"]) if ckpt["image_shape"] else None)
            self.agent.load_state_dict(ckpt["learner"]["agent"])
        except (KeyError, ValueError, RuntimeError) as e:
            raise ValueError(f"{where} was written by a vicesbook whose checkpoint format differs "
                             f"from this one (code version {ckpt.get('code_version', 'unknown')}): "
                             f"{type(e).__name__}: {e}") from None
        self.agent.eval()
        self.obs_rms = RunningMeanStd((ckpt["obs_dim"],))
        self.obs_rms.load_state_dict(ckpt["learner"]["obs_rms"])

    @torch.no_grad()
    def __call__(self, observation: dict) -> np.ndarray:
        vec, image = flatten(observation)
        if self.config.norm_obs:
            vec = np.clip((vec - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8), -10, 10)
        img = torch.as_tensor(image[None]) if image is not None else None
        mean, _, _ = self.agent(torch.as_tensor(vec[None], dtype=torch.float32), img)
        return np.clip(mean[0].numpy().astype(np.float64), -1.0, 1.0)


def evaluate(checkpoint: str | Path, robot: str | None = None, episodes: int = 20,
             seed: int = 10_000, video: str | Path | None = None,
             action_space: str | None = None) -> pd.DataFrame:
    """Per-episode success, return, energy, force for a checkpoint on ``robot``.

    ``action_space``, if given, must equal the checkpoint's (a policy only makes sense in the
    action space it was trained in): a mismatch is an error naming both.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    policy = Policy(checkpoint)
    spec = dict(policy.env_spec)
    if action_space is not None and action_space != spec["action_space"]:
        raise ValueError(f"checkpoint was trained in action space {spec['action_space']!r}; "
                         f"it cannot be evaluated in {action_space!r}")
    trained_on = spec["robot"]
    spec["robot"] = robot or trained_on
    env_spec = EnvSpec(**spec)
    version = code_version()
    rows, starts = [], set()
    for episode in range(episodes):
        env = env_spec.make(seed=seed + episode)
        frames = [] if (video is not None and episode == 0) else None
        ts = env.reset()
        starts.add(flatten(ts.observation)[0].round(12).tobytes())
        total = 0.0
        while not ts.last():
            ts = env.step(policy(ts.observation))
            total += ts.reward
            if frames is not None:
                frames.append(env.physics.render(360, 480, camera_id=env.task.video_camera))
        row = {"episode": episode, "seed": seed + episode, "return": total,
               "robot": env_spec.robot, "trained_on": trained_on, "task": env_spec.task,
               "action_space": env_spec.action_space, "checkpoint": portable_path(checkpoint),
               "code_version": version}
        summary = getattr(getattr(env, "task", None), "episode_summary", None) or \
            getattr(env, "episode_summary", None)  # toy tasks have no composer task
        row.update(summary() if summary is not None else {})
        rows.append(row)
        if frames is not None:
            from vicesbook.tasks.video import save_video
            save_video(frames, video)
        env.close()
    if episodes > 1 and len(starts) == 1:
        warnings.warn(f"all {episodes} evaluation episodes started from the same state (is the "
                      f"task's start_noise 0?): their spread says nothing about robustness, and a "
                      f"confidence interval over them is 0", stacklevel=2)
    return pd.DataFrame(rows)

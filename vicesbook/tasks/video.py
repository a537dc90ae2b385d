"""Videos of episodes for people: pretty rendering (shadows, meshes, anti-aliasing) via mediapy.

The agent's own camera uses cheap settings (see the wiping task); these frames are for humans.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from vicesbook.glstate import note_context

FPS = 20  # one frame per control step (50 ms): real time


def _ffmpeg() -> None:
    import imageio_ffmpeg
    import mediapy

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def render_episode(env, policy: Callable, max_steps: int | None = None, camera: str | None = None,
                   height: int = 360, width: int = 480,
                   every: int = 1) -> tuple[list[np.ndarray], list[dict]]:
    """Run one episode with ``policy(env, timestep) -> action`` and render every control step
    (``every`` > 1: the first state and every ``every``-th step, for a video at ``FPS / every``
    frames per second in real time; a pretty frame costs far more than a step on a software
    renderer).

    ``camera``: default the task's ``video_camera``. Returns the frames (H x W x 3 uint8) and,
    per step, the reward terms and meters (of every step, whichever are rendered).
    """
    if int(every) != every or every < 1:
        raise ValueError(f"every must be a positive whole number of steps, got {every!r}")
    camera = camera or getattr(env.task, "video_camera", "overview")
    note_context()
    ts = env.reset()
    physics = env.physics
    frames = [physics.render(height, width, camera_id=camera)]
    log = []
    steps = 0
    while not ts.last() and (max_steps is None or steps < max_steps):
        ts = env.step(policy(env, ts))
        steps += 1
        if steps % every == 0:
            frames.append(physics.render(height, width, camera_id=camera))
        record = env.task.step_record()
        log.append({"step": steps, "reward": ts.reward, **record.reward_terms,
                    "success": record.success, "energy": env.task.meters.energy})
    return frames, log


def save_video(frames: list[np.ndarray], path: str | Path, fps: int = FPS) -> Path:
    """Write frames to an mp4 (H.264 through imageio-ffmpeg's bundled ffmpeg)."""
    import mediapy

    _ffmpeg()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mediapy.write_video(str(path), frames, fps=fps)
    return path


def show_video(frames: list[np.ndarray], fps: int = FPS, **kwargs):
    """Show frames inline in a notebook (embedded, so the exported HTML plays it)."""
    import mediapy

    _ffmpeg()
    return mediapy.show_video(frames, fps=fps, **kwargs)


def show_video_file(path: str | Path):
    """Show an mp4 file inline, embedded as it is (so the exported HTML plays it).

    Unlike ``mediapy.show_video(mediapy.read_video(path))`` this decodes nothing: mediapy 1.2.7
    reads with ffmpeg's ``-vsync`` option, which the ffmpeg 9 bundled by imageio-ffmpeg 0.8.2
    no longer has ("Unrecognized option 'vsync'").
    """
    from IPython.display import Video

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no video file at {path}")
    return Video(str(path), embed=True, mimetype="video/mp4",
                 html_attributes="controls autoplay loop muted")

"""vicesbook: variable impedance control in end-effector space as an RL action space.

Importing vicesbook selects headless EGL rendering unless ``MUJOCO_GL`` is already set, so that
dm_control never tries to open a window (set ``MUJOCO_GL`` yourself before importing mujoco to
choose another backend).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

"""vicesbook: variable impedance control in end-effector space as an RL action space.

Importing vicesbook selects headless EGL rendering unless ``MUJOCO_GL`` is already set, so that
dm_control never tries to open a window (set ``MUJOCO_GL`` yourself before importing mujoco to
choose another backend).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

NOTEBOOK_MODES = ("quick", "default", "full")


def notebook_mode() -> str:
    """The notebooks' budget: ``VICESBOOK_MODE`` (quick | default | full; see
    :mod:`vicesbook.experiments.render_notebooks`), else ``quick`` where ``VICESBOOK_QUICK=1``
    (CI's nbval run), else ``default``."""
    mode = os.environ.get("VICESBOOK_MODE", "").strip().lower()
    if not mode:
        return "quick" if os.environ.get("VICESBOOK_QUICK", "0") == "1" else "default"
    if mode not in NOTEBOOK_MODES:
        raise ValueError(f"VICESBOOK_MODE={mode!r} is not a mode; choose one of "
                         f"{', '.join(NOTEBOOK_MODES)}")
    return mode

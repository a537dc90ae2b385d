"""Where the robot models come from: the robosuite 1.5.2 wheel's asset folder.

The wheel (MIT licence) ships complete MJCF models with meshes and ``<motor>`` torque actuators for
the Panda, Sawyer, IIWA, UR5e, Kinova3, Jaco and more. These are the models the VICES paper itself
used. We install the wheel with ``--no-deps`` and only read its files; robosuite is never imported
(importing it needs its own dependency set, and nothing here needs its code).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path


def robosuite_assets() -> Path:
    """Return the ``robosuite/models/assets`` folder of the installed robosuite wheel."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "robot models not found: the robosuite==1.5.2 wheel provides them; install it with "
            "`pip install --no-deps robosuite==1.5.2` (the Makefile does this)"
        )
    path = Path(next(iter(spec.submodule_search_locations))) / "models" / "assets"
    if not path.is_dir():
        raise FileNotFoundError(f"robosuite is installed but has no asset folder at {path}")
    return path

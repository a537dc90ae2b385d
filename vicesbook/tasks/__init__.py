"""The paper's three tasks as composer tasks, built by name with :func:`make`."""

from __future__ import annotations

from vicesbook.control.action_spaces import ACTION_SPACES
from vicesbook.robots.specs import ARMS
from vicesbook.tasks.base import ControlledEnvironment, ControlledTask, Meters


def _path_following(**kw):
    from vicesbook.tasks.path_following import PathFollowing
    return PathFollowing(**kw)


def _door(**kw):
    from vicesbook.tasks.door import DoorOpening
    return DoorOpening(**kw)


def _wiping(**kw):
    from vicesbook.tasks.wiping import SurfaceWiping
    return SurfaceWiping(**kw)


TASKS = {"path_following": _path_following, "door": _door, "wiping": _wiping}


def make(task: str, robot: str = "panda", action_space: str = "vices", seed: int | None = 0,
         **options) -> ControlledEnvironment:
    """Build any task x robot x action space as a composer (dm_env) environment.

    Args:
        task: ``path_following``, ``door`` or ``wiping``.
        robot: ``panda`` or ``sawyer``.
        action_space: one of the eight action-space names.
        seed: seeds every random draw of the episode initialisations.
        **options: task options (see each task class), e.g. ``energy_penalty`` for path
            following, ``observation="lowdim"`` for wiping, ``action_space_options={...}``, and
            for every task ``profile`` (the controller profile: ``"paper"``, the default, or
            ``"vicesbook"``, or a :class:`~vicesbook.control.profile.ControllerProfile`) and
            ``start_noise`` (joint noise of the start pose, rad; 0.02 by default, 0 for none).
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if robot not in ARMS:
        raise ValueError(f"unknown robot {robot!r}; choose one of {', '.join(ARMS)}")
    if action_space not in ACTION_SPACES:
        raise ValueError(f"unknown action space {action_space!r}; choose one of "
                         f"{', '.join(ACTION_SPACES)}")
    try:
        instance = TASKS[task](robot=robot, action_space=action_space, **options)
    except TypeError as e:
        raise ValueError(f"bad option for task {task!r}: {e}") from None
    return ControlledEnvironment(instance, random_state=seed)


__all__ = ["TASKS", "ControlledEnvironment", "ControlledTask", "Meters", "make"]

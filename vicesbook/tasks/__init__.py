"""The paper's three tasks as composer tasks, built by name with :func:`make`."""

from __future__ import annotations

import importlib
import inspect

from vicesbook.control.action_spaces import ACTION_SPACES
from vicesbook.robots.specs import ARMS, PROXY_ARMS
from vicesbook.tasks.base import ControlledTask
from vicesbook.tasks.environment import ControlledEnvironment
from vicesbook.tasks.meters import Meters, StepRecord


# task name -> (module, class), imported on first use
TASK_CLASSES = {"path_following": ("vicesbook.tasks.path_following", "PathFollowing"),
                "door": ("vicesbook.tasks.door", "DoorOpening"),
                "wiping": ("vicesbook.tasks.wiping", "SurfaceWiping")}
TASKS = tuple(TASK_CLASSES)


def task_class(task: str) -> type[ControlledTask]:
    if task not in TASK_CLASSES:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    module, name = TASK_CLASSES[task]
    return getattr(importlib.import_module(module), name)


def make(task: str, robot: str = "panda", action_space: str = "vices", seed: int | None = 0,
         **options) -> ControlledEnvironment:
    """Build any task x robot x action space as a composer (dm_env) environment.

    Args:
        task: ``path_following``, ``door`` or ``wiping``.
        robot: an arm name of ``vicesbook.robots.ARMS`` (``panda``, ``sawyer``, ``iiwa``, ``ur5e``,
            ``kinova3``, ``jaco``, ``xarm7``).
        action_space: one of the eight action-space names.
        seed: seeds every random draw of the episode initialisations.
        **options: task options (see each task class), e.g. ``energy_penalty`` for path
            following, ``observation="lowdim"`` for wiping, ``action_space_options={...}``, and
            for every task ``profile`` (the controller profile: ``"paper"``, the default, or
            ``"vicesbook"``, or a :class:`~vicesbook.control.profile.ControllerProfile`) and
            ``start_noise`` (joint noise of the start pose, rad; 0.02 by default, 0 for none).
    """
    valid = check_names(task, robot, action_space, options)
    try:
        instance = task_class(task)(robot=robot, action_space=action_space, **options)
    except TypeError as e:
        raise ValueError(f"bad option for task {task!r}: {e}; valid options: "
                         f"{', '.join(valid)}") from None
    return ControlledEnvironment(instance, random_state=seed)


def check_names(task: str, robot: str, action_space: str, options: dict) -> list[str]:
    """Validate the names of a task, robot, action space and task options without building
    anything (cheap); returns the task's valid option names. Raises ``ValueError`` naming what
    was wrong and the valid choices."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if robot not in ARMS and robot not in PROXY_ARMS:
        raise ValueError(f"unknown robot {robot!r}; choose one of {', '.join(ARMS)} (or the "
                         f"sim-to-real proxy {', '.join(PROXY_ARMS)})")
    if action_space not in ACTION_SPACES:
        raise ValueError(f"unknown action space {action_space!r}; choose one of "
                         f"{', '.join(ACTION_SPACES)}")
    valid = task_options(task)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for task {task!r}; valid "
                         f"options: {', '.join(valid)}")
    return valid


def task_options(task: str) -> list[str]:
    """The option names that :func:`make` accepts for ``task`` (its class's keyword arguments
    besides ``robot`` and ``action_space``)."""
    params = inspect.signature(task_class(task).__init__).parameters
    return [n for n in params if n not in ("self", "robot", "action_space")]


__all__ = ["TASKS", "TASK_CLASSES", "ControlledEnvironment", "ControlledTask", "Meters",
           "StepRecord", "make", "check_names", "task_class", "task_options"]

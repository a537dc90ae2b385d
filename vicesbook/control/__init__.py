"""Robot state, control laws, the eight action spaces, interpolation and the 500 Hz loop."""

from __future__ import annotations

from vicesbook.control.action_spaces import (
    ACTION_SPACES, EE_SPACES, JOINT_SPACES, N_SUBSTEPS, ActionSpace, KernelArguments,
    make_action_space,
)
from vicesbook.control.fields import Field
from vicesbook.control.joint import joint_impedance, joint_torque, joint_velocity, saturate
from vicesbook.control.loop import ArmController, free_space_controller
from vicesbook.control.operational import Posture, ee_acceleration, ee_impedance, orientation_error
from vicesbook.control.profile import PROFILES, ControllerProfile, resolve_profile
from vicesbook.control.real_proxy import RealProxyController
from vicesbook.control.state import RobotState, StateReader

__all__ = [
    "ACTION_SPACES", "EE_SPACES", "JOINT_SPACES", "N_SUBSTEPS", "PROFILES", "ActionSpace",
    "ArmController", "ControllerProfile", "Field", "KernelArguments", "Posture", "RobotState",
    "RealProxyController", "StateReader", "build_controller", "ee_acceleration", "ee_impedance", "free_space_controller", "joint_impedance", "joint_torque", "joint_velocity",
    "make_action_space", "orientation_error", "resolve_profile", "saturate",
]


def build_controller(physics, arm, action_space: str | ActionSpace, n_substeps: int = N_SUBSTEPS,
                     profile: str | ControllerProfile | None = None, backend: str | None = None,
                     **options) -> ArmController:
    """The controller of ``arm``: :class:`ArmController`, or for a sim-to-real proxy arm (its
    spec has a ``real_proxy``) :class:`RealProxyController`."""
    cls = ArmController if arm.spec.real_proxy is None else RealProxyController
    return cls(physics, arm, action_space, n_substeps, profile=profile, backend=backend,
               **options)

"""Robot state, control laws, the eight action spaces, interpolation and the 500 Hz loop."""

from vicesbook.control.action_spaces import (
    ACTION_SPACES, EE_SPACES, JOINT_SPACES, N_SUBSTEPS, ActionSpace, Field, make_action_space,
)
from vicesbook.control.joint import joint_impedance, joint_torque, joint_velocity, saturate
from vicesbook.control.loop import ArmController, free_space_controller
from vicesbook.control.operational import Posture, ee_acceleration, ee_impedance, orientation_error
from vicesbook.control.profile import PROFILES, ControllerProfile, resolve_profile
from vicesbook.control.state import RobotState, StateReader

__all__ = [
    "ACTION_SPACES", "EE_SPACES", "JOINT_SPACES", "N_SUBSTEPS", "PROFILES", "ActionSpace",
    "ArmController", "ControllerProfile", "Field", "Posture", "RobotState", "StateReader", "ee_acceleration", "ee_impedance",
    "free_space_controller", "joint_impedance", "joint_torque", "joint_velocity",
    "make_action_space", "orientation_error", "resolve_profile", "saturate",
]

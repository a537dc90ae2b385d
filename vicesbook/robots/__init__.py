"""Arms (Panda, Sawyer, IIWA, UR5e, Kinova3, Jaco, xArm7) under torque control, and their
tools."""

from vicesbook.robots.arm import INTEGRATOR, PHYSICS_TIMESTEP, Arm, free_space_model
from vicesbook.robots.specs import ARMS, ArmSpec, arm_spec
from vicesbook.robots.tools import TOOLS, ClosedGripper, Tool, WipingTool, make_tool

__all__ = [
    "ARMS", "Arm", "ArmSpec", "ClosedGripper", "INTEGRATOR", "PHYSICS_TIMESTEP", "TOOLS", "Tool",
    "WipingTool", "arm_spec", "free_space_model", "make_tool",
]

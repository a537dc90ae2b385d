"""Arms and tools: torque actuators with the documented limits, tool frames, physics options."""

import mujoco
import numpy as np
import pytest

from conftest import ROBOTS, Rig
from vicesbook.robots import INTEGRATOR, PHYSICS_TIMESTEP, arm_spec
from vicesbook.robots.specs import ARMS

LIMITS = {"panda": [80, 80, 80, 80, 80, 12, 12], "sawyer": [80, 80, 40, 40, 9, 9, 9]}


@pytest.mark.parametrize("robot", ROBOTS)
def test_motors_are_pure_torque_with_documented_limits(robot):
    rig = Rig(robot)
    m = rig.model
    assert m.nu == 7
    np.testing.assert_array_equal(m.actuator_gear[:, 0], 1.0)
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
    assert np.all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], LIMITS[robot])
    np.testing.assert_allclose(rig.arm.torque_limits, LIMITS[robot])
    assert m.opt.timestep == PHYSICS_TIMESTEP == 0.002
    assert m.opt.integrator == getattr(mujoco.mjtIntegrator, f"mjINT_{INTEGRATOR.upper()}")
    np.testing.assert_allclose(m.dof_armature, arm_spec(robot).armature)


@pytest.mark.parametrize("robot", list(ARMS))  # all seven arms
@pytest.mark.parametrize("tool", [None, "closed_gripper", "wiping_tool"])
def test_tool_frame_at_home_is_the_same_for_every_arm(robot, tool):
    """x forward, z down: tasks defined relative to the tool's home pose transfer across arms."""
    rig = Rig(robot, tool)
    mujoco.mj_forward(rig.model, rig.data)
    s = rig.reader.read(rig.data)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, s.ee_quat_world)
    np.testing.assert_allclose(R.reshape(3, 3), np.diag([1.0, -1.0, -1.0]), atol=2e-3)


@pytest.mark.parametrize("robot", ROBOTS)
def test_home_pose_is_within_joint_ranges_and_in_front(robot):
    rig = Rig(robot, "wiping_tool")
    mujoco.mj_forward(rig.model, rig.data)
    q = rig.data.qpos
    lo, hi = rig.joints.range[:, 0], rig.joints.range[:, 1]
    assert np.all((q > lo + 0.05) & (q < hi - 0.05))
    ee = rig.reader.read(rig.data).ee_pos_world
    assert 0.35 < ee[0] < 0.6 and abs(ee[1]) < 0.2  # m: in front of the base

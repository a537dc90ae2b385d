"""The five further arms: IIWA, UR5e (6 joints), Kinova3 (Gen3), Jaco, xArm7.

Each runs the physics checks of the Panda and Sawyer (torque motors, Lambda, Jacobian, gravity
hold, step response, home tool frame) and each task's scripted solution; where a solution fails
on an arm, the test asserts the measured failure mode and its numbers.
"""

import functools

import mujoco
import numpy as np
import pytest

from conftest import Rig
from vicesbook.control import free_space_controller
from vicesbook.control.operational import orientation_error
from vicesbook.control.profile import PAPER, PROFILES
from vicesbook.robots import ARMS, INTEGRATOR, PHYSICS_TIMESTEP, arm_spec
from vicesbook.tasks import door as door_module
from vicesbook.tasks import make, path_following, wiping

MORE_ARMS = ("iiwa", "ur5e", "kinova3", "jaco", "xarm7")

# N m: robosuite 1.5.2's <motor ctrlrange> for each model
LIMITS = {
    "iiwa": [176, 176, 110, 110, 110, 40, 40],
    "ur5e": [150, 150, 150, 28, 28, 28],
    "kinova3": [32, 32, 32, 32, 32, 13, 13],
    "jaco": [30.5, 30.5, 30.5, 30.5, 30.5, 6.8, 6.8],
    "xarm7": [80] * 7,
}


def test_registry_has_all_seven_arms_and_the_error_lists_them():
    assert tuple(ARMS) == ("panda", "sawyer") + MORE_ARMS
    with pytest.raises(ValueError, match="panda, sawyer, iiwa, ur5e, kinova3, jaco, xarm7"):
        free_space_controller("ur10", "vices")
    with pytest.raises(ValueError, match="panda, sawyer, iiwa, ur5e, kinova3, jaco, xarm7"):
        make("door", robot="ur10")


@pytest.mark.parametrize("robot", MORE_ARMS)
def test_motors_are_pure_torque_with_documented_limits_and_dynamics(robot):
    rig = Rig(robot)
    m, spec = rig.model, arm_spec(robot)
    assert m.nu == m.nv == spec.dof == len(LIMITS[robot])
    np.testing.assert_array_equal(m.actuator_gear[:, 0], 1.0)
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
    assert np.all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], LIMITS[robot])
    np.testing.assert_allclose(-m.actuator_ctrlrange[:, 0], LIMITS[robot])
    np.testing.assert_allclose(rig.arm.torque_limits, LIMITS[robot])
    assert len(spec.datasheet_torque_limits) == spec.dof
    assert m.opt.timestep == PHYSICS_TIMESTEP and m.opt.integrator == getattr(
        mujoco.mjtIntegrator, f"mjINT_{INTEGRATOR.upper()}")
    np.testing.assert_allclose(m.dof_armature, spec.armature)
    np.testing.assert_allclose(m.dof_damping, spec.damping)
    np.testing.assert_allclose(m.dof_frictionloss, spec.frictionloss)
    assert np.all(m.jnt_limited == 1) and np.all(np.isfinite(m.jnt_range))
    assert np.all(m.jnt_range[:, 1] - m.jnt_range[:, 0] > 1.0)  # Kinova3's continuous: +-2 pi
    assert len(rig.arm.collision_geoms) >= 5  # the task meters see the arm's links


@pytest.mark.parametrize("robot", MORE_ARMS)
def test_lambda_inverts_and_jacobian_matches_finite_differences(robot):
    rig = Rig(robot, "wiping_tool")
    rng = np.random.default_rng(0)
    site = rig.physics.bind(rig.arm.ee_site).element_id
    for _ in range(5):
        s = rig.random_config(rng)
        lam = s.operational_inertia()
        np.testing.assert_allclose(lam @ s.lambda_inv, np.eye(6), atol=1e-8)
        np.testing.assert_allclose(s.lambda_inv, s.jac_world @ np.linalg.solve(
            s.mass_matrix, s.jac_world.T), atol=1e-10)
        q0, h = rig.data.qpos.copy(), 1e-6
        fd = np.empty((6, q0.size))
        for j in range(q0.size):
            rig.data.qpos[:] = q0
            rig.data.qpos[j] += h
            mujoco.mj_kinematics(rig.model, rig.data)
            p, quat = rig.data.site_xpos[site].copy(), np.empty(4)
            mujoco.mju_mat2Quat(quat, rig.data.site_xmat[site])
            fd[:3, j] = (p - s.ee_pos_world) / h
            fd[3:, j] = orientation_error(quat, s.ee_quat_world) / h  # world-frame rotation
        rig.data.qpos[:] = q0
        mujoco.mj_forward(rig.model, rig.data)
        np.testing.assert_allclose(s.jac_world, fd, atol=1e-5)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("space", ["vices", "joint_position"])
@pytest.mark.parametrize("robot", MORE_ARMS)
def test_zero_action_holds_the_arm(robot, space, profile):
    """Gravity compensation: zero action for 2 s moves the tool < 1 mm (measured: < 1 um)."""
    c = free_space_controller(robot, space, tool="wiping_tool", profile=profile)
    p0 = c.read_state().ee_pos_world.copy()
    for _ in range(40):
        assert c.step(c.space.zero_action())
    assert np.linalg.norm(c.last_state.ee_pos_world - p0) < 1e-3


# m: the error 2 s after a 10 cm step (kp 150, zeta 1, the paper's decoupled Lambda, no tool),
# worst of x, y, z, measured and rounded up. With the models' dry friction the arm stops where
# the impedance force through J^T no longer beats the joints' frictionloss: measured 0.56 mm
# (iiwa), 0.14 (ur5e), 3.4 (kinova3: 0.1 N m on a light arm, Lambda_xx 4.6 kg), 0.36 (jaco),
# 15.0 (xarm7: robosuite's 1 N m on every joint). Without dry friction every arm settles to
# < 0.33 mm (decoupled; the full form: < 1 um), so the rest is friction, not the law.
STEP_FINAL = {"iiwa": 1e-3, "ur5e": 1e-3, "kinova3": 4e-3, "jaco": 1e-3, "xarm7": 20e-3}
STEP_FINAL_FRICTIONLESS = 5e-4
# measured worst over x, y, z and the five arms: overshoot 5.1 % (jaco y), off the line 7.8 mm,
# tool rotation 5.6 deg (xarm7 z), rounded up
STEP_SHAPE = dict(overshoot=0.06, off_line=0.012, rotation=6.5)


def _step(robot, axis, frictionless=False):
    c = free_space_controller(robot, "ee_medium", profile=PAPER)
    if frictionless:
        c.physics.bind(c.arm.joints).frictionloss = 0.0
    s0 = c.read_state()
    direction = np.eye(3)[axis]
    p0, goal = s0.ee_pos_world.copy(), s0.ee_pos_world + 0.1 * direction
    kp, zeta = np.full(6, 150.0), np.ones(6)
    path, rotation = [], 0.0
    for _ in range(40):  # 2 s
        assert c.substeps(lambda s: c.space.set_goal(goal, s0.ee_quat_world, kp, zeta))
        path.append(c.last_state.ee_pos_world.copy())
        rotation = max(rotation, np.linalg.norm(orientation_error(c.last_state.ee_quat_world,
                                                                  s0.ee_quat_world)))
    path = np.array(path)
    rel = path - p0
    along = rel @ direction
    off_line = np.linalg.norm(rel - np.outer(along, direction), axis=1).max()
    return np.linalg.norm(path[-1] - goal), along, off_line, np.rad2deg(rotation)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("robot", MORE_ARMS)
def test_critically_damped_step_with_the_papers_decoupled_form(robot, axis):
    final, along, off_line, rotation_deg = _step(robot, axis)
    assert final < STEP_FINAL[robot]
    assert along.max() < 0.1 * (1 + STEP_SHAPE["overshoot"])
    assert off_line < STEP_SHAPE["off_line"] and rotation_deg < STEP_SHAPE["rotation"]
    assert 0.5 * 0.1 < along[5] < 0.1  # 0.3 s: well on its way (measured 70-84 %)
    final_frictionless, *_ = _step(robot, axis, frictionless=True)
    assert final_frictionless < STEP_FINAL_FRICTIONLESS


@pytest.mark.parametrize("robot", MORE_ARMS)
def test_home_pose_is_within_joint_ranges_and_in_front(robot):
    rig = Rig(robot, "wiping_tool")
    mujoco.mj_forward(rig.model, rig.data)
    q = rig.data.qpos
    lo, hi = rig.joints.range[:, 0], rig.joints.range[:, 1]
    assert np.all((q > lo + 0.05) & (q < hi - 0.05))
    ee = rig.reader.read(rig.data).ee_pos_world - rig.physics.bind(rig.arm.base_body).xpos
    # m, measured: x 0.34 (ur5e) to 0.48 (xarm7), |y| <= 0.025, z 0.13 (kinova3) to 0.39 (xarm7)
    assert 0.3 < ee[0] < 0.6 and abs(ee[1]) < 0.05 and 0.1 < ee[2] < 0.45


def test_six_joint_arm_gets_the_lineage_numbers_by_joint_role():
    """UR5e: the 7-joint lineage arrays without their joint 3 (upper-arm roll) entry."""
    c = free_space_controller("ur5e", "joint_impedance")
    field = c.space.field("stiffness")
    np.testing.assert_array_equal(field.low, [10, 10, 10, 10, 1, 1])
    np.testing.assert_array_equal(field.high, [100, 100, 100, 50, 30, 10])
    c = free_space_controller("ur5e", "joint_torque")
    np.testing.assert_allclose(c.space.field("torque").high,
                               np.array([0.5, 0.5, 0.2, 0.2, 0.1, 0.1]) * LIMITS["ur5e"])
    c = free_space_controller("ur5e", "joint_velocity", profile="paper")
    np.testing.assert_array_equal(c.space.kv, [8.0, 7.0, 4.0, 2.0, 0.5, 0.1])
    # the 7-joint arms keep the lineage's numbers unchanged
    c = free_space_controller("iiwa", "joint_impedance")
    np.testing.assert_array_equal(c.space.field("stiffness").high, [100, 100, 100, 100, 50, 30, 10])


# ------------------------------------------------------------------------------------------------
# The tasks' scripted solutions
# ------------------------------------------------------------------------------------------------
def _run(env, policy):
    ts = env.reset()
    while not ts.last():
        ts = env.step(policy(env))
    return env.task


@pytest.mark.parametrize("robot", MORE_ARMS)
def test_scripted_path_following_passes_all_via_points(robot):
    task = _run(make("path_following", robot, "ee_medium"), path_following.scripted_policy)
    assert task.n_hit == 4 and task.meters.success == 1.0
    assert task.meters.joint_limit_hits == 0


# degrees reached by the scripted door solution (vices, 200 steps), measured: iiwa 59.1, ur5e 58.1,
# jaco 55.7, xarm7 57.7, kinova3 54.8
DOOR_STALLS = {"kinova3"}


@pytest.mark.parametrize("robot", MORE_ARMS)
def test_scripted_door(robot):
    """Within 5 degrees of the 60 degree goal, or, on the Kinova3, its measured stall.

    Kinova3: the door stops at 54.8 degrees (success 0.914, 5.2 degrees short), within reach and
    below every limit: the cage is 0.70 m from the base (Gen3 reach 0.90 m), the smallest
    translational singular value of J is 0.30 m (0.33 at home), no joint is at its limit and the
    largest torque is 83 % of its motor's (joint 2). A 20 degree lead instead of 15 changes
    nothing (54.9): on this light arm (Lambda_xx 4.6 kg, against the Panda's 10-19) the
    decoupled law's push at kp 150 balances the hinge's friction and damping short of the goal.
    """
    env = make("door", robot, "vices")
    task = _run(env, door_module.scripted_policy)
    angle = np.rad2deg(task.door_angle(env.physics))
    assert task.meters.collisions == 0 and task.meters.joint_limit_hits == 0
    assert not task.meters.diverged
    if robot not in DOOR_STALLS:
        assert abs(angle - 60.0) < 5.0
        return
    s = task.controller.read_state()
    base = env.physics.bind(task.arm.base_body).xpos
    assert 50.0 < angle < 55.0  # the measured stall: 54.8
    assert np.linalg.norm(s.ee_pos_world - base) < 0.8  # within the Gen3's 0.902 m reach
    assert np.linalg.svd(s.jac_world[:3], compute_uv=False).min() > 0.25  # far from singular
    assert np.all(np.abs(task.controller.last_torque) < 0.9 * s.torque_limit)


# Wiping (vices, lowdim, seeds 0 and 1). The scripted solution presses with kp_z = 200 1/s^2 to
# 1.5 cm below the surface: a force of about kp_z Lambda_zz x depth, so the lighter arms press
# less than the 10 N the task needs to wipe (WIPE_FORCE_THRESHOLD): measured in-contact mean pad
# forces (seed 0 / 1) 9.4 N / - (kinova3), 6.3 / 8.2 N (jaco), 6.7 / 5.5 N (xarm7, whose 1 N m
# joint friction also holds it back), in contact 94-96 % of the time; the Panda-sized arms press
# 34 / 51 N (iiwa) and 25 / 35 N (ur5e). Reach and joint limits are not the cause (no limit hits,
# peak torques 27-58 % of the motors'). The same solution with VICES's top z stiffness, 300
# 1/s^2 (a gain a VICES policy can choose), wipes >= 90 % on all of them but Jaco seed 0, which
# also needs a 2.5 cm press depth. Measured successes, default -> fixed (in-contact force):
# kinova3 seed 0 0.0 -> 1.0 (17.7 N); jaco 0.0 -> 1.0 (17.3 N) and 0.0 -> 1.0 (22.2 N); xarm7
# 0.5 -> 1.0 (18.0 N) and 0.0 -> 1.0 (30.5 N).
WIPING_TOO_LIGHT = {
    ("kinova3", 0): {"stiffness_z": 300.0},
    ("jaco", 0): {"stiffness_z": 300.0, "press_depth": 0.025},
    ("jaco", 1): {"stiffness_z": 300.0},
    ("xarm7", 0): {"stiffness_z": 300.0},
    ("xarm7", 1): {"stiffness_z": 300.0},
}


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("robot", MORE_ARMS)
def test_scripted_wiping(robot, seed):
    env = make("wiping", robot, "vices", seed=seed, observation="lowdim")
    task = _run(env, wiping.scripted_policy)
    m = task.meters.summary()
    assert m["collisions"] == 0 and m["joint_limit_hits"] == 0 and not m["diverged"]
    fix = WIPING_TOO_LIGHT.get((robot, seed))
    if fix is None:
        assert m["success"] >= 0.9
        return
    # the measured failure mode: in contact, but pressing below the wiping threshold
    assert m["success"] < 0.9
    assert m["contact_fraction"] > 0.5
    assert m["force_mean_contact"] < wiping.WIPE_FORCE_THRESHOLD
    env = make("wiping", robot, "vices", seed=seed, observation="lowdim")
    task = _run(env, functools.partial(wiping.scripted_policy, **fix))
    m = task.meters.summary()
    assert m["success"] >= 0.9 and m["collisions"] == 0 and m["joint_limit_hits"] == 0
    assert m["force_mean_contact"] > wiping.WIPE_FORCE_THRESHOLD

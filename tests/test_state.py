"""RobotState: inertia, operational-space inertia and the Jacobian checked against math."""

import mujoco
import numpy as np


def test_operational_inertia_inverts_lambda_inv(rig):
    rng = np.random.default_rng(0)
    for _ in range(5):
        s = rig.random_config(rng, speed=0.5)
        lam = s.operational_inertia()
        np.testing.assert_allclose(lam @ s.lambda_inv, np.eye(6), atol=1e-8)
        # lambda_inv is J M^-1 J^T with M the dense inertia of the same snapshot
        expected = s.jac_world @ np.linalg.solve(s.mass_matrix, s.jac_world.T)
        np.testing.assert_allclose(s.lambda_inv, expected, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s.mass_matrix, s.mass_matrix.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(s.mass_matrix) > 0)


def test_jacobian_matches_finite_differences(rig):
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(3):
        s = rig.random_config(rng)
        site = rig.reader._site
        fd = np.zeros((6, s.q.size))
        for i in range(s.q.size):
            rig.data.qpos[:] = s.q
            rig.data.qpos[i] += eps
            mujoco.mj_kinematics(rig.model, rig.data)
            fd[:3, i] = (rig.data.site_xpos[site] - s.ee_pos_world) / eps
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, rig.data.site_xmat[site])
            local = np.empty(3)
            mujoco.mju_subQuat(local, quat, s.ee_quat_world)
            world = np.empty(3)
            mujoco.mju_rotVecQuat(world, local, s.ee_quat_world)
            fd[3:, i] = world / eps
        np.testing.assert_allclose(s.jac_world, fd, atol=2e-5)


def test_twist_is_jacobian_times_qdot(rig):
    s = rig.random_config(np.random.default_rng(2), speed=1.0)
    np.testing.assert_allclose(s.ee_twist_world, s.jac_world @ s.qdot, atol=1e-12)
    # MuJoCo's own site velocity (mj_objectVelocity, world-aligned) agrees
    vel = np.empty(6)
    mujoco.mj_objectVelocity(rig.model, rig.data, mujoco.mjtObj.mjOBJ_SITE, rig.reader._site, vel, 0)
    np.testing.assert_allclose(s.ee_twist_world, np.concatenate((vel[3:], vel[:3])), atol=1e-10)


def test_bias_is_gravity_at_rest(rig):
    """At rest qfrc_bias is pure gravity: equal to the torque that holds the arm (inverse dynamics)."""
    s = rig.random_config(np.random.default_rng(3))
    rig.data.qacc[:] = 0.0
    mujoco.mj_inverse(rig.model, rig.data)
    np.testing.assert_allclose(s.bias, rig.data.qfrc_inverse, atol=1e-9)

"""RobotState: inertia, operational-space inertia and the Jacobian checked against math."""

import mujoco
import numpy as np


def test_lambda_inv_is_the_apparent_inverse_inertia(rig):
    """Push the end effector with a wrench F (qfrc_applied = J^T F) from rest, gravity and dry
    friction off: MuJoCo's own forward dynamics gives the end-effector acceleration
    J qacc = (J M^-1 J^T) F, so lambda_inv is the inverse of the inertia the end effector shows."""
    rng = np.random.default_rng(0)
    m, d = rig.model, rig.data
    gravity, friction = m.opt.gravity.copy(), m.dof_frictionloss.copy()
    m.opt.gravity[:] = 0.0
    m.dof_frictionloss[:] = 0.0
    try:
        for _ in range(5):
            s = rig.random_config(rng, speed=0.0)
            wrench = rng.uniform(-5.0, 5.0, 6)  # N, N m
            d.qfrc_applied[:] = s.jac_world.T @ wrench
            mujoco.mj_forward(m, d)
            np.testing.assert_allclose(s.jac_world @ d.qacc, s.lambda_inv @ wrench,
                                       rtol=1e-8, atol=1e-9)
            d.qfrc_applied[:] = 0.0
            lam = s.operational_inertia()
            np.testing.assert_allclose(lam, lam.T, atol=1e-8)
            assert np.all(np.linalg.eigvalsh(lam) > 0)
            np.testing.assert_allclose(s.mass_matrix, s.mass_matrix.T, atol=1e-12)
            assert np.all(np.linalg.eigvalsh(s.mass_matrix) > 0)
    finally:
        m.opt.gravity[:] = gravity
        m.dof_frictionloss[:] = friction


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


def test_twist_is_the_time_derivative_of_the_pose(rig):
    """[v; w] from the snapshot equals the finite difference of the site pose along q + h qdot."""
    s = rig.random_config(np.random.default_rng(2), speed=1.0)
    site, h = rig.reader._site, 1e-7
    rig.data.qpos[:] = s.q + h * s.qdot
    mujoco.mj_kinematics(rig.model, rig.data)
    v = (rig.data.site_xpos[site] - s.ee_pos_world) / h
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rig.data.site_xmat[site])
    local, w = np.empty(3), np.empty(3)
    mujoco.mju_subQuat(local, quat, s.ee_quat_world)
    mujoco.mju_rotVecQuat(w, local, s.ee_quat_world)
    np.testing.assert_allclose(s.ee_twist_world, np.concatenate((v, w / h)), atol=1e-5)
    assert np.linalg.norm(s.ee_twist_world) > 0.1  # the arm really moves
    # MuJoCo's own site velocity (mj_objectVelocity, world-aligned) agrees
    rig.data.qpos[:] = s.q
    mujoco.mj_forward(rig.model, rig.data)
    vel = np.empty(6)
    mujoco.mj_objectVelocity(rig.model, rig.data, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
    np.testing.assert_allclose(s.ee_twist_world, np.concatenate((vel[3:], vel[:3])), atol=1e-10)


def _gravity_torque(rig) -> np.ndarray:
    """-sum_i m_i J_com,i^T g over every body: the torque that holds the arm against gravity."""
    m, d = rig.model, rig.data
    total = np.zeros(m.nv)
    jacp = np.zeros((3, m.nv))
    for body in range(1, m.nbody):
        mujoco.mj_jacBodyCom(m, d, jacp, None, body)
        total -= m.body_mass[body] * jacp.T @ m.opt.gravity
    return total


def test_bias_is_gravity_at_rest(rig):
    """At rest qfrc_bias is the gravity torque -sum m_i J_com,i^T g (no Coriolis term); with
    gravity off it vanishes, and with joint velocities the Coriolis terms appear."""
    rng = np.random.default_rng(3)
    s = rig.random_config(rng)
    expected = _gravity_torque(rig)
    assert np.abs(expected).max() > 1.0  # N m: gravity really loads the arm
    np.testing.assert_allclose(s.bias, expected[rig.reader.dofs], atol=1e-9)
    gravity = rig.model.opt.gravity.copy()
    rig.model.opt.gravity[:] = 0.0
    try:
        mujoco.mj_forward(rig.model, rig.data)
        np.testing.assert_allclose(rig.reader.read(rig.data).bias, 0.0, atol=1e-12)
        rig.data.qvel[:] = rng.standard_normal(rig.model.nv)
        mujoco.mj_forward(rig.model, rig.data)
        assert np.abs(rig.reader.read(rig.data).bias).max() > 1e-3  # Coriolis / centrifugal
    finally:
        rig.model.opt.gravity[:] = gravity
        rig.data.qvel[:] = 0.0

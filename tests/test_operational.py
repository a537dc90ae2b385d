"""End-effector impedance: the closed form against an independent QP, null-space consistency,
and closed-loop step responses on both robots."""

import cvxpy as cp
import numpy as np
import pytest

from vicesbook.control import Posture, ee_acceleration, ee_impedance, free_space_controller
from vicesbook.control.interpolation import rotate_quat

from conftest import ROBOTS


def _unsaturated(tau, s):
    return np.all(np.abs(tau) < s.torque_limit - 1e-9)


def _qp_torque(s, a, a0):
    """min 1/2 (x - a0)^T M (x - a0)  s.t.  J x = a, solved by cvxpy; tau = M x + h."""
    chol = np.linalg.cholesky(s.mass_matrix)  # M = L L^T
    x = cp.Variable(s.q.size)
    problem = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(chol.T @ (x - a0))),
                         [s.jac_world @ x == a])
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert problem.status == cp.OPTIMAL
    return s.mass_matrix @ x.value + s.bias


@pytest.mark.parametrize("with_posture", [False, True])
def test_ee_law_equals_inertia_weighted_least_squares(rig, with_posture):
    rng = np.random.default_rng(10)
    checked = 0
    for _ in range(30):
        s = rig.random_config(rng, speed=0.1)
        pos_goal = s.ee_pos_world + rng.uniform(-0.02, 0.02, 3)
        quat_goal = rotate_quat(rng.uniform(-0.05, 0.05, 3), s.ee_quat_world)
        kp = rng.uniform(10, 300, 6)
        kd = 2 * np.sqrt(kp) * rng.uniform(0.2, 2.0, 6)
        posture = Posture(q0=s.q + rng.uniform(-0.3, 0.3, s.q.size)) if with_posture else None
        tau = ee_impedance(s, pos_goal, quat_goal, kp, kd, posture)
        if not _unsaturated(tau, s):
            continue
        a = ee_acceleration(s, pos_goal, quat_goal, kp, kd)
        a0 = (posture.kp * (posture.q0 - s.q) - posture.kd * s.qdot) if posture else np.zeros(7)
        np.testing.assert_allclose(tau, _qp_torque(s, a, a0), atol=1e-6)
        checked += 1
        if checked == 5:
            break
    assert checked == 5


def test_posture_term_leaves_ee_acceleration_unchanged(rig):
    """J M^-1 (tau_with - tau_without) = 0: the null-space term is dynamically consistent."""
    rng = np.random.default_rng(11)
    s = rig.random_config(rng, speed=0.3)
    args = (s, s.ee_pos_world + 0.01, s.ee_quat_world, np.full(6, 150.0), np.full(6, 24.5))
    diff = ee_impedance(*args, Posture(q0=s.q + 0.3)) - ee_impedance(*args)
    assert np.linalg.norm(diff) > 1e-2  # the term does something ...
    ee_acc = s.jac_world @ np.linalg.solve(s.mass_matrix, diff)
    np.testing.assert_allclose(ee_acc, 0.0, atol=1e-9)  # ... but not to the end effector


def _step_response(robot, space, direction, **gains):
    c = free_space_controller(robot, space)
    s0 = c.read_state()
    p0, goal = s0.ee_pos_world.copy(), s0.ee_pos_world + 0.1 * direction
    kp, zeta = gains.get("kp", np.full(6, 150.0)), gains.get("zeta", np.ones(6))
    path = []
    for _ in range(40):  # 2 s
        assert c.substeps(lambda s: c.space.set_goal(goal, s0.ee_quat_world, kp, zeta))
        path.append(c.last_state.ee_pos_world.copy())
    return p0, goal, np.array(path)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("space", ["ee_medium", "vices"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_critically_damped_step(robot, space, axis):
    """10 cm step at kp = 150, zeta = 1: < 1 mm after 2 s, < 5 % overshoot, straight path."""
    direction = np.eye(3)[axis]
    p0, goal, path = _step_response(robot, space, direction)
    rel = path - p0
    along = rel @ direction
    off_line = np.linalg.norm(rel - np.outer(along, direction), axis=1)
    assert np.linalg.norm(path[-1] - goal) < 1e-3
    assert along.max() < 0.1 * 1.05
    assert off_line.max() < 0.01
    # a unit-mass critically damped system covers 1 - (1 + w t) e^{-w t} = 26 % of the step by
    # t = 0.05 s ... and 99.9 % by 0.75 s (w = sqrt(150)); the interpolation delays it ~25 ms.
    assert 0.5 * 0.1 < along[5] < 0.1  # 0.3 s: well on its way (ideal: 87 %)


def test_same_ee_actions_give_same_path_on_both_robots():
    """Embodiment independence: one ee_medium action sequence, Panda and Sawyer, paths < 1 cm."""
    t = np.arange(60) * 0.05
    actions = np.zeros((60, 6))
    actions[:, 0] = 0.6 * np.sin(2 * np.pi * t / 3.0)
    actions[:, 1] = 0.5 * np.cos(2 * np.pi * t / 2.0)
    actions[:, 2] = 0.4 * np.sin(2 * np.pi * t / 1.5)
    paths = {}
    for robot in ROBOTS:
        c = free_space_controller(robot, "ee_medium")
        p0 = c.read_state().ee_pos_world.copy()
        path = []
        for a in actions:
            assert c.step(a)
            path.append(c.last_state.ee_pos_world - p0)
        paths[robot] = np.array(path)
    extent = np.ptp(paths["panda"], axis=0)
    assert np.all(extent > 0.04)  # the path really goes somewhere (> 4 cm on every axis)
    assert np.abs(paths["panda"] - paths["sawyer"]).max() < 0.01

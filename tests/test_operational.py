"""End-effector impedance: the closed form against an independent QP, null-space consistency,
and closed-loop step responses on both robots."""

import cvxpy as cp
import mujoco
import numpy as np
import pytest

from vicesbook.control import (Posture, StateReader, ee_acceleration, ee_impedance,
                               free_space_controller)
from vicesbook.control.interpolation import rotate_quat
from vicesbook.control.operational import orientation_error
from vicesbook.control.profile import PAPER, VICESBOOK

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


def _independent_torque(s, a, form, a0=None):
    """The three Lambda forms written out with dense numpy inverses (no shared code)."""
    minv = np.linalg.inv(s.mass_matrix)
    jac, jp, jo = s.jac_world, s.jac_world[:3], s.jac_world[3:]
    lam = np.linalg.inv(jac @ minv @ jac.T)
    if form == "full":
        force = lam @ a
    elif form == "decoupled":
        force = np.concatenate((np.linalg.inv(jp @ minv @ jp.T) @ a[:3],
                                np.linalg.inv(jo @ minv @ jo.T) @ a[3:]))
    else:  # blocks
        force = np.concatenate((lam[:3, :3] @ a[:3], lam[3:, 3:] @ a[3:]))
    tau = jac.T @ force + s.bias
    if a0 is not None:  # dynamically consistent null space, always with the full Lambda
        tau += s.mass_matrix @ a0 - jac.T @ lam @ jac @ a0
    return tau


@pytest.mark.parametrize("with_posture", [False, True])
def test_each_lambda_form_equals_its_independent_computation(rig, with_posture):
    """At states where the forms differ by newton-metres, each equals its written-out formula."""
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(40):
        s = rig.random_config(rng, speed=0.2)
        pos_goal = s.ee_pos_world + rng.uniform(-0.02, 0.02, 3)
        quat_goal = rotate_quat(rng.uniform(-0.05, 0.05, 3), s.ee_quat_world)
        kp, kd = np.full(6, 150.0), np.full(6, 2 * np.sqrt(150.0))
        posture = Posture(q0=s.q + rng.uniform(-0.3, 0.3, s.q.size)) if with_posture else None
        a = ee_acceleration(s, pos_goal, quat_goal, kp, kd)
        a0 = (posture.kp * (posture.q0 - s.q) - posture.kd * s.qdot) if posture else None
        taus = {form: ee_impedance(s, pos_goal, quat_goal, kp, kd, posture, form)
                for form in ("full", "decoupled", "blocks")}
        if not all(_unsaturated(t, s) for t in taus.values()):
            continue
        for form, tau in taus.items():
            np.testing.assert_allclose(tau, _independent_torque(s, a, form, a0), atol=1e-8)
        assert np.linalg.norm(taus["full"] - taus["decoupled"]) > 0.5  # N m: they differ ...
        assert np.linalg.norm(taus["full"] - taus["blocks"]) > 0.1
        assert np.linalg.norm(taus["blocks"] - taus["decoupled"]) > 0.1
        # ... and only the full form realises the commanded ee acceleration: J M^-1 (tau - h) = a
        acc = {f: s.jac_world @ np.linalg.solve(s.mass_matrix, t - s.bias) for f, t in taus.items()}
        if posture is None:
            np.testing.assert_allclose(acc["full"], a, atol=1e-8)
            assert np.abs(acc["decoupled"] - a).max() > 1e-2
        checked += 1
        if checked == 4:
            break
    assert checked == 4


def test_jdot_qdot_matches_finite_differences(rig):
    """StateReader's Jdot qdot (mj_jacDot) equals (J(q + h qdot) - J(q)) / h @ qdot."""
    reader = StateReader(rig.model, rig.reader.dofs.start, 0, 7, rig.reader._site,
                         np.full(7, 100.0), with_jdot=True)
    rng = np.random.default_rng(13)
    for _ in range(3):
        s = rig.random_config(rng, speed=1.0)
        s = reader.read(rig.data)
        h = 1e-7
        rig.data.qpos[:] = s.q + h * s.qdot
        mujoco.mj_forward(rig.model, rig.data)
        j_next = reader.read(rig.data).jac_world
        expected = (j_next - s.jac_world) / h @ s.qdot
        np.testing.assert_allclose(s.jdot_qdot, expected, atol=2e-4 * max(1, np.abs(expected).max()))
        assert np.abs(expected).max() > 0.1  # m/s^2, rad/s^2: large enough to matter at 1 rad/s


def test_jdot_term_makes_the_ee_acceleration_exact(rig):
    """With jdot=True the full law gives xddot = J qddot + Jdot qdot = a; without it the
    acceleration is off by exactly Jdot qdot."""
    reader = StateReader(rig.model, rig.reader.dofs.start, 0, 7, rig.reader._site,
                         np.full(7, 1e4), with_jdot=True)
    s = rig.random_config(np.random.default_rng(14), speed=1.0)
    s = reader.read(rig.data)
    kp, kd = np.full(6, 150.0), np.full(6, 24.5)
    goal = s.ee_pos_world + 0.01
    a = ee_acceleration(s, goal, s.ee_quat_world, kp, kd)
    for jdot in (True, False):
        tau = ee_impedance(s, goal, s.ee_quat_world, kp, kd, None, "full", jdot)
        xddot = s.jac_world @ np.linalg.solve(s.mass_matrix, tau - s.bias) + s.jdot_qdot
        np.testing.assert_allclose(xddot, a if jdot else a + s.jdot_qdot, atol=1e-8)


@pytest.mark.parametrize("form", ["full", "decoupled", "blocks"])
def test_posture_term_leaves_ee_acceleration_unchanged(rig, form):
    """J M^-1 (tau_with - tau_without) = 0: the null-space term is dynamically consistent
    (for every Lambda form, since the projection always uses the full Lambda)."""
    rng = np.random.default_rng(11)
    s = rig.random_config(rng, speed=0.3)
    args = (s, s.ee_pos_world + 0.01, s.ee_quat_world, np.full(6, 150.0), np.full(6, 24.5))
    diff = (ee_impedance(*args, Posture(q0=s.q + 0.3), lambda_form=form)
            - ee_impedance(*args, lambda_form=form))
    assert np.linalg.norm(diff) > 1e-2  # the term does something ...
    ee_acc = s.jac_world @ np.linalg.solve(s.mass_matrix, diff)
    np.testing.assert_allclose(ee_acc, 0.0, atol=1e-9)  # ... but not to the end effector


def _step_response(robot, space, direction, profile, **gains):
    c = free_space_controller(robot, space, profile=profile)
    s0 = c.read_state()
    p0, goal = s0.ee_pos_world.copy(), s0.ee_pos_world + 0.1 * direction
    kp, zeta = gains.get("kp", np.full(6, 150.0)), gains.get("zeta", np.ones(6))
    path, rotation = [], []
    for _ in range(40):  # 2 s
        assert c.substeps(lambda s: c.space.set_goal(goal, s0.ee_quat_world, kp, zeta))
        path.append(c.last_state.ee_pos_world.copy())
        rotation.append(np.linalg.norm(orientation_error(c.last_state.ee_quat_world,
                                                         s0.ee_quat_world)))
    return p0, goal, np.array(path), np.rad2deg(max(rotation))


# Measured bounds per Lambda form (10 cm steps along x, y, z at kp = 150, zeta = 1, both robots;
# measured maxima in notebook 01 / lambda_form_comparison, rounded up): path deviation off the
# line (m), peak tool rotation (deg), overshoot (fraction of the step), error after 2 s (m).
STEP_BOUNDS = {
    "full": dict(off_line=2.5e-3, rotation=1.0, overshoot=0.01, final=1e-3),  # 1.8 mm, 0.7 deg
    "blocks": dict(off_line=4e-3, rotation=3.0, overshoot=0.01, final=1e-3),  # 2.7 mm, 2.4 deg
    "decoupled": dict(off_line=8e-3, rotation=5.0, overshoot=0.05, final=2.5e-3),  # 6 mm, 3.7 deg
}
PROFILE_CASES = {"vicesbook (full + Jdot)": VICESBOOK, "paper (decoupled)": PAPER,
                 "blocks": PAPER.replace(lambda_form="blocks")}


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("space", ["ee_medium", "vices"])
@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("case", list(PROFILE_CASES))
def test_critically_damped_step(robot, space, axis, case):
    """10 cm step at kp = 150, zeta = 1, within the measured bounds of each Lambda form (the
    full form's bounds reject the decoupled law: 6 mm off the line, 3.7 degrees)."""
    profile = PROFILE_CASES[case]
    bound = STEP_BOUNDS[profile.lambda_form]
    direction = np.eye(3)[axis]
    p0, goal, path, rotation_deg = _step_response(robot, space, direction, profile)
    rel = path - p0
    along = rel @ direction
    off_line = np.linalg.norm(rel - np.outer(along, direction), axis=1)
    assert np.linalg.norm(path[-1] - goal) < bound["final"]
    assert along.max() < 0.1 * (1 + bound["overshoot"])
    assert off_line.max() < bound["off_line"]
    assert rotation_deg < bound["rotation"]
    # a unit-mass critically damped system covers 1 - (1 + w t) e^{-w t} = 26 % of the step by
    # t = 0.05 s ... and 99.9 % by 0.75 s (w = sqrt(150)); the interpolation delays it ~25 ms.
    assert 0.5 * 0.1 < along[5] < 0.1  # 0.3 s: well on its way (ideal: 87 %)


def test_decoupled_form_breaks_the_full_forms_bounds():
    """The bounds tell the forms apart: the paper's decoupled law leaves the full form's path
    bound on at least one axis of one robot (measured: 6 mm on the Panda's z step)."""
    worst = 0.0
    for axis in range(3):
        direction = np.eye(3)[axis]
        p0, _, path, rotation_deg = _step_response("panda", "ee_medium", direction, PAPER)
        rel = path - p0
        along = rel @ direction
        worst = max(worst, np.linalg.norm(rel - np.outer(along, direction), axis=1).max())
    assert worst > STEP_BOUNDS["full"]["off_line"]


@pytest.mark.parametrize("profile", [PAPER, VICESBOOK], ids=["paper", "vicesbook"])
def test_same_ee_actions_give_same_path_on_both_robots(profile):
    """Embodiment independence: one ee_medium action sequence, Panda and Sawyer, paths < 1 cm."""
    t = np.arange(60) * 0.05
    actions = np.zeros((60, 6))
    actions[:, 0] = 0.6 * np.sin(2 * np.pi * t / 3.0)
    actions[:, 1] = 0.5 * np.cos(2 * np.pi * t / 2.0)
    actions[:, 2] = 0.4 * np.sin(2 * np.pi * t / 1.5)
    paths = {}
    for robot in ROBOTS:
        c = free_space_controller(robot, "ee_medium", profile=profile)
        p0 = c.read_state().ee_pos_world.copy()
        path = []
        for a in actions:
            assert c.step(a)
            path.append(c.last_state.ee_pos_world - p0)
        paths[robot] = np.array(path)
    extent = np.ptp(paths["panda"], axis=0)
    assert np.all(extent > 0.04)  # the path really goes somewhere (> 4 cm on every axis)
    assert np.abs(paths["panda"] - paths["sawyer"]).max() < 0.01

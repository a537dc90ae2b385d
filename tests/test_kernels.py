"""The compiled (numba) end-effector law against the numpy reference: same torques to 1e-9 N m
on random states of both robots, for every Lambda form, with and without the posture and Jdot
terms, saturated or not; and whole episodes of every action space identical on both paths."""

import numpy as np
import pytest

from vicesbook.control import StateReader, free_space_controller, kernels
from vicesbook.control.interpolation import rotate_quat
from vicesbook.control.operational import Posture, ee_impedance, orientation_error
from vicesbook.control.profile import PROFILES

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


def test_orientation_error_equals_mujocos():
    rng = np.random.default_rng(0)
    out = np.empty(3)
    for _ in range(200):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        goal = rotate_quat(rng.uniform(-3, 3, 3), q)  # up to and beyond pi: the wrap-around
        kernels.orientation_error(goal, q, out)
        np.testing.assert_allclose(out, orientation_error(goal, q), atol=1e-12)
    kernels.orientation_error(q, q, out)
    np.testing.assert_allclose(out, 0.0, atol=1e-15)


@pytest.mark.parametrize("form", ["full", "decoupled", "blocks"])
@pytest.mark.parametrize("posture_on", [False, True])
@pytest.mark.parametrize("jdot", [False, True])
def test_kernel_equals_the_reference_law(rig, form, posture_on, jdot):
    reader = StateReader(rig.model, rig.reader.dofs.start, 0, 7, rig.reader._site,
                         rig.reader.read(rig.data).torque_limit, with_jdot=True)
    rng = np.random.default_rng(1)
    out = np.empty(7)
    saturated = 0
    for _ in range(25):
        rig.random_config(rng, speed=(0.05, 0.5)[_ % 2])
        s = reader.read(rig.data)
        scale = (0.005, 0.1)[_ % 2]  # small errors (unsaturated) and large ones (saturated)
        pos_goal = s.ee_pos_world + rng.uniform(-scale, scale, 3)
        quat_goal = rotate_quat(rng.uniform(-5 * scale, 5 * scale, 3), s.ee_quat_world)
        kp = rng.uniform(10, 300, 6)
        kd = 2 * np.sqrt(kp) * rng.uniform(0.0, 2.0, 6)
        posture = Posture(q0=s.q + rng.uniform(-0.3, 0.3, 7)) if posture_on else None
        ref = ee_impedance(s, pos_goal, quat_goal, kp, kd, posture, form, jdot)
        kernels.ee_impedance_torque(
            s.jac_world, s.lambda_inv, s.mass_matrix, s.bias, s.q, s.qdot, s.ee_twist_world,
            s.ee_pos_world, s.ee_quat_world, pos_goal, quat_goal, kp, kd,
            posture.q0 if posture else s.q, posture.kp if posture else 0.0,
            posture.kd if posture else 0.0, posture_on, kernels.FORM_CODES[form],
            s.jdot_qdot, jdot, s.torque_limit, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9)
        saturated += int(np.any(np.abs(ref) >= s.torque_limit - 1e-12))
    assert 0 < saturated < 25  # both regimes were exercised


@pytest.mark.parametrize("profile", list(PROFILES))
@pytest.mark.parametrize("robot", ["panda", "sawyer"])
@pytest.mark.parametrize("space", ["joint_torque", "joint_velocity", "joint_position",
                                   "joint_impedance", "ee_low", "ee_medium", "ee_high", "vices"])
def test_backends_give_the_same_trajectory(robot, space, profile):
    """30 random actions (1.5 s of 500 Hz control): joint states equal to 1e-9 on both paths."""
    rng = np.random.default_rng(2)
    runs = {}
    for backend in ("numpy", "compiled"):
        c = free_space_controller(robot, space, profile=profile, backend=backend)
        actions = np.random.default_rng(3).uniform(-1, 1, (30, c.space.dim))
        q, tau = [], []
        for a in actions:
            assert c.step(a)
            q.append(c.last_state.q)
            tau.append(c.last_torque)
        runs[backend] = np.array(q), np.array(tau)
    np.testing.assert_allclose(runs["compiled"][1], runs["numpy"][1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(runs["compiled"][0], runs["numpy"][0], rtol=0, atol=1e-9)
    del rng


def test_bad_backend_names_the_choices():
    with pytest.raises(ValueError, match="unknown backend 'cuda'; choose one of compiled, numpy"):
        free_space_controller("panda", "vices", backend="cuda")


@pytest.mark.parametrize("interpolate", [True, False])
@pytest.mark.parametrize("profile", list(PROFILES))
@pytest.mark.parametrize("space", ["joint_position", "joint_impedance", "ee_low", "vices"])
def test_the_compiled_plan_gives_the_reference_schedules(space, profile, interpolate):
    """The compiled backend's per-substep targets and gains (plan and set_goal) equal the numpy
    interpolation's, action after action."""
    spaces = [free_space_controller("panda", space, profile=profile, backend=b,
                                    interpolate=interpolate).space for b in ("numpy", "compiled")]
    state = free_space_controller("panda", space, profile=profile).read_state()
    for s in spaces:
        s.reset(state)
    rng = np.random.default_rng(11)
    names = ("_pos", "_quat", "_kp", "_kd") if space.startswith(("ee", "vices")) else \
        ("_q", "_kp", "_kd")
    for _ in range(5):
        a = rng.uniform(-1, 1, spaces[0].dim)
        for s in spaces:
            s.plan(a, state)
        for name in names:
            ref, fast = getattr(spaces[0], name), getattr(spaces[1], name)
            assert fast.shape == ref.shape
            np.testing.assert_allclose(fast, ref, rtol=1e-13, atol=1e-13, err_msg=name)

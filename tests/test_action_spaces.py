"""The eight action spaces: layouts, mappings, holding, joint-space responses, bad input."""

import numpy as np
import pytest

from vicesbook.control import ACTION_SPACES, PROFILES, free_space_controller
from vicesbook.control.fields import Field
from vicesbook.control.interpolation import linear_schedule, slerp_schedule, rotate_quat
from vicesbook.control.operational import orientation_error
from vicesbook.robots import arm_spec

from conftest import ROBOTS

EXPECTED_DIMS = {"joint_torque": 7, "joint_velocity": 7, "joint_position": 7,
                 "joint_impedance": 21, "ee_low": 6, "ee_medium": 6, "ee_high": 6, "vices": 18}


def test_registry_has_the_papers_eight_spaces():
    assert tuple(ACTION_SPACES) == tuple(EXPECTED_DIMS)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("name", list(EXPECTED_DIMS))
def test_layout_dimensions(name, profile):
    c = free_space_controller("panda", name, profile=profile)
    assert c.space.dim == EXPECTED_DIMS[name]
    layout = c.space.layout
    assert sum(s.stop - s.start for s in layout.values()) == c.space.dim
    if name == "vices":
        assert list(layout) == ["delta_pos", "delta_ori", "stiffness", "damping_ratio"]
        assert c.space.field("stiffness").scale == {"paper": "linear", "vicesbook": "log"}[profile]


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("name", list(EXPECTED_DIMS))
def test_zero_action_holds_the_arm(robot, name, profile):
    """Gravity compensation: zero action for 2 s moves the end effector < 1 mm (both profiles)."""
    c = free_space_controller(robot, name, profile=profile)
    p0 = c.read_state().ee_pos_world.copy()
    for _ in range(40):
        assert c.step(c.space.zero_action())
    assert np.linalg.norm(c.last_state.ee_pos_world - p0) < 1e-3


def test_field_log_scale_maps_ends_and_geometric_mean():
    f = Field("stiffness", [10.0], [300.0], "1/s^2", "log")
    np.testing.assert_allclose(f.to_physical(np.array([-1.0, 0.0, 1.0])),
                               [10.0, np.sqrt(3000.0), 300.0])
    np.testing.assert_allclose(f.to_action(f.to_physical(np.array([0.3]))), [0.3])
    g = Field("damping_ratio", [0.0], [2.0], "1")
    np.testing.assert_allclose(g.to_physical(np.array([0.0])), [1.0])  # critical at a = 0


def test_encode_decode_roundtrip():
    c = free_space_controller("panda", "vices")
    a = c.space.encode(delta_pos=[0.01, -0.02, 0.03], stiffness=150.0, damping_ratio=1.0)
    v = c.space.decode(a)
    np.testing.assert_allclose(v["delta_pos"], [0.01, -0.02, 0.03])
    np.testing.assert_allclose(v["stiffness"], 150.0)
    np.testing.assert_allclose(v["delta_ori"], 0.0)


def test_out_of_box_actions_are_clipped():
    c = free_space_controller("panda", "ee_medium")
    v = c.space.decode(np.array([5.0, -5.0, 0, 0, 0, 0]))
    np.testing.assert_allclose(v["delta_pos"], [0.05, -0.05, 0.0])


def test_interpolation_reaches_target_linearly():
    rows = linear_schedule(np.zeros(2), np.array([1.0, -2.0]), 25)
    np.testing.assert_allclose(rows[-1], [1.0, -2.0])
    np.testing.assert_allclose(rows[0], [0.04, -0.08])
    np.testing.assert_allclose(np.diff(rows, axis=0), np.tile([0.04, -0.08], (24, 1)))
    q0 = np.array([1.0, 0, 0, 0])
    q1 = rotate_quat(np.array([0.0, 0.0, 0.5]), q0)
    quats = slerp_schedule(q0, q1, 25)
    np.testing.assert_allclose(quats[-1], q1, atol=1e-12)
    angles = [np.linalg.norm(orientation_error(q, q0)) for q in quats]
    np.testing.assert_allclose(angles, 0.5 * np.arange(1, 26) / 25, atol=1e-12)


@pytest.mark.parametrize("profile, zero_kp", [("paper", 155.0), ("vicesbook", np.sqrt(3000.0))])
def test_vices_gains_are_interpolated_within_a_step(profile, zero_kp):
    """The zero action's stiffness is the profile's: linear midpoint 155 (paper, the lineage's)
    or geometric mean sqrt(10 * 300) = 54.8 (vicesbook); the next action's is reached linearly."""
    c = free_space_controller("panda", "vices", profile=profile)
    np.testing.assert_allclose(c.space.decode(c.space.zero_action())["stiffness"], zero_kp)
    c.step(c.space.encode(stiffness=300.0, damping_ratio=1.0))
    kp = c.space._kp[:, 0]
    assert kp[0] < kp[12] < kp[-1]  # from the zero action's kp towards 300 over the substeps
    np.testing.assert_allclose([kp[0], kp[-1]], [zero_kp + (300 - zero_kp) / 25, 300])


@pytest.mark.parametrize("profile, zero_kp", [("paper", 55.0), ("vicesbook", np.sqrt(1000.0))])
def test_joint_impedance_zero_stiffness_follows_the_profile_scale(profile, zero_kp):
    c = free_space_controller("panda", "joint_impedance", profile=profile)
    assert c.space.decode(c.space.zero_action())["stiffness"][0] == pytest.approx(zero_kp)


@pytest.mark.parametrize("robot", ROBOTS)
def test_joint_position_step_settles(robot):
    """Critically damped joint step: settles to the offset that dry friction dictates."""
    c = free_space_controller(robot, "joint_position")
    s0 = c.read_state()
    step = np.array([0.2, -0.1, 0.1, 0.1, -0.1, 0.1, 0.2])
    goal = s0.q + step
    kp, zeta = np.full(7, 50.0), np.ones(7)
    for _ in range(40):  # 2 s; omega = sqrt(50): 1 - (1 + w t) e^{-w t} > 99.999 %
        assert c.substeps(lambda s: c.space.set_goal(goal, kp, zeta))
    s = c.last_state
    # at rest M kp e balances the dry friction f (|f_j| <= frictionloss_j): e = M^-1 f / kp,
    # so |e_i| <= sum_j |M^-1_ij| frictionloss_j / kp
    friction = np.array(arm_spec(robot).frictionloss)
    bound = np.abs(np.linalg.inv(s.mass_matrix)) @ friction / kp
    assert np.all(np.abs(s.q - goal) <= 1.05 * bound + 1e-4)
    assert np.abs(s.qdot).max() < 5e-3  # rad/s: at rest up to stick-slip creep
    assert np.all((s.q - goal) * np.sign(step) < 0.05 * np.abs(step))  # no overshoot beyond 5 %


@pytest.mark.parametrize("profile, steps", [("vicesbook", 10), ("paper", 60)])
@pytest.mark.parametrize("robot", ROBOTS)
def test_joint_velocity_tracks_constant_command(robot, profile, steps):
    """Steady state of kv (qd* - qd) = b qd + f sign(qd): qd = (kv qd* - f) / (kv + b), and
    qd = 0 where kv |qd*| cannot overcome the dry friction f. Gains: M_ii(home) / 0.05 s
    (vicesbook; 10 steps = 10 time constants) or the lineage's (8 7 6 4 2 .5 .1) N m s/rad
    (paper; slower: 3 s for M_77 / kv_7 ~ 1 s)."""
    c = free_space_controller(robot, "joint_velocity", profile=profile)
    if profile == "paper":
        np.testing.assert_allclose(c.space.kv, [8, 7, 6, 4, 2, 0.5, 0.1])
    # rad/s; the paper's slower loop runs 3 s, so its command keeps every joint inside its range
    cmd = np.array([0.5, 0.0, 0.0, -0.3, 0.0, 0.4, 0.5] if profile == "vicesbook" else
                   [0.5, 0.0, 0.0, 0.2, 0.0, -0.3, 0.5])
    a = c.space.encode(velocity=cmd)
    for _ in range(steps):
        assert c.step(a)
    spec = arm_spec(robot)
    kv, b, f = c.space.kv, np.array(spec.damping), np.array(spec.frictionloss)
    moving = kv * np.abs(cmd) > f
    expected = np.where(moving, (kv * cmd - f * np.sign(cmd)) / (kv + b), 0.0)
    # the lineage's weak wrist gains (0.5 N m s/rad) reject the ~1 mN m of inertial coupling
    # from the moving joint 1 less well: 2 mrad/s of it shows on joint 6
    np.testing.assert_allclose(c.last_state.qdot, expected, atol=2e-3 if profile == "vicesbook"
                               else 4e-3)


def test_joint_torque_action_accelerates_as_M_inverse_dictates():
    """From rest, tau_des ramps 0 -> tau over T = 50 ms: dq = M^-1 tau T^2 / 6 (friction aside)."""
    c = free_space_controller("panda", "joint_torque")
    s0 = c.read_state()
    a = np.array([0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0])  # 20 N m on joint 1, 8 N m on joint 5
    tau = c.space.decode(a)["torque"]
    c.step(a)
    dq = c.last_state.q - s0.q
    expected = np.linalg.solve(s0.mass_matrix, tau) * 0.05**2 / 6
    driven = [0, 4]  # joints pulled only through inertial coupling are held back by dry friction
    np.testing.assert_allclose(dq[driven], expected[driven], rtol=0.1)
    assert np.all(np.abs(dq) <= np.abs(expected) + 1e-6)


# --- bad input ------------------------------------------------------------------------------
def test_wrong_shape_names_the_layout():
    c = free_space_controller("panda", "vices")
    with pytest.raises(ValueError, match=r"shape \(18,\).*delta_pos\[3\].*got shape \(6,\)"):
        c.step(np.zeros(6))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_names_the_field(bad):
    c = free_space_controller("panda", "vices")
    a = np.zeros(18)
    a[7] = bad
    with pytest.raises(ValueError, match="NaN or inf in field.*stiffness"):
        c.step(a)


def test_unknown_names_list_the_valid_choices():
    with pytest.raises(ValueError, match="unknown action space 'vice'; choose one of joint_torque"):
        free_space_controller("panda", "vice")
    with pytest.raises(ValueError, match="unknown robot 'franka'; choose one of panda, sawyer"):
        arm_spec("franka")
    with pytest.raises(ValueError, match="unknown option.*kp_maxx.*valid options"):
        free_space_controller("panda", "vices", kp_maxx=3.0)
    with pytest.raises(ValueError, match="unknown tool 'hammer'"):
        free_space_controller("panda", "vices", tool="hammer")

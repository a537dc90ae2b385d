"""The three tasks: specs, determinism, scripted solutions, success definitions, meters."""

import numpy as np
import pytest
from dm_control import mjcf

from conftest import ROBOTS
from vicesbook.control import ACTION_SPACES
from vicesbook.robots import PHYSICS_TIMESTEP
from vicesbook.tasks import make
from vicesbook.tasks import door as door_module
from vicesbook.tasks import path_following, wiping
from vicesbook.tasks.meters import ContactForceMeter

TASK_OPTIONS = {"path_following": {}, "door": {}, "wiping": {"observation": "lowdim"}}


def _check_obs(spec, obs):
    assert set(spec) == set(obs)
    for key, value in obs.items():
        spec[key].validate(value) if hasattr(spec[key], "validate") else None
        assert value.shape == spec[key].shape, key
        assert np.all(np.isfinite(value)), key


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("space", list(ACTION_SPACES))
@pytest.mark.parametrize("task", list(TASK_OPTIONS))
def test_random_actions_give_finite_steps(task, space, robot):
    env = make(task, robot, space, seed=3, **TASK_OPTIONS[task])
    spec = env.action_spec()
    assert spec.shape == (env.task.controller.space.dim,)
    assert np.all(spec.minimum == -1) and np.all(spec.maximum == 1)
    obs_spec = env.observation_spec()
    ts = env.reset()
    _check_obs(obs_spec, ts.observation)
    rng = np.random.default_rng(0)
    for _ in range(200):
        ts = env.step(rng.uniform(-1, 1, spec.shape))
        _check_obs(obs_spec, ts.observation)
        assert np.isfinite(ts.reward)
        if ts.last():
            ts = env.reset()
    assert not env.task.meters.diverged


def _rollout(env, steps=60):
    rng = np.random.default_rng(1)
    ts = env.reset()
    out = [ts.observation]
    rewards = []
    for _ in range(steps):
        ts = env.step(rng.uniform(-1, 1, env.action_spec().shape))
        out.append(ts.observation)
        rewards.append(ts.reward)
        if ts.last():
            break
    return out, rewards


@pytest.mark.parametrize("task", list(TASK_OPTIONS))
def test_same_seed_same_episode(task):
    a_obs, a_rew = _rollout(make(task, "panda", "vices", seed=7, **TASK_OPTIONS[task]))
    b_obs, b_rew = _rollout(make(task, "panda", "vices", seed=7, **TASK_OPTIONS[task]))
    assert a_rew == b_rew
    for x, y in zip(a_obs, b_obs):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    c_obs, _ = _rollout(make(task, "panda", "vices", seed=8, **TASK_OPTIONS[task]))
    if task == "wiping":  # randomised start and stain: another seed, another episode
        assert not np.array_equal(a_obs[0]["stain_xy"], c_obs[0]["stain_xy"])


def _run_scripted(env, policy):
    ts = env.reset()
    while not ts.last():
        ts = env.step(policy(env))
    return env.task


@pytest.mark.parametrize("robot", ROBOTS)
def test_scripted_path_following_passes_all_via_points(robot):
    task = _run_scripted(make("path_following", robot, "ee_medium"), path_following.scripted_policy)
    assert task.n_hit == 4 and task.meters.success == 1.0


@pytest.mark.parametrize("robot", ROBOTS)
def test_scripted_door_opens_to_within_5_degrees(robot):
    env = make("door", robot, "vices")
    task = _run_scripted(env, door_module.scripted_policy)
    assert abs(np.rad2deg(task.door_angle(env.physics)) - 60.0) < 5.0
    assert task.meters.collisions == 0 and task.meters.joint_limit_hits == 0


def test_low_impedance_cannot_beat_the_door_friction():
    """The paper's finding, from the physics: ee_low pushes < 10 N, the friction needs 10 N."""
    env = make("door", "panda", "ee_low")
    task = _run_scripted(env, door_module.scripted_policy)
    assert np.rad2deg(task.door_angle(env.physics)) < 5.0


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("seed", [0, 1])
def test_scripted_wiping_cleans_90_percent(robot, seed):
    task = _run_scripted(make("wiping", robot, "vices", seed=seed, observation="lowdim"),
                         wiping.scripted_policy)
    assert task.meters.success >= 0.9
    assert task.meters.collisions == 0


def test_success_definitions_on_hand_set_states():
    env = make("door", "panda", "vices")
    env.reset()
    for deg, expected in ((30, 0.5), (60, 1.0), (0, 0.0), (75, 0.75)):
        env.physics.bind(env.task.door.hinge).qpos = np.deg2rad(deg)
        assert env.task._success(env.physics) == pytest.approx(expected)
    env = make("path_following", "panda", "vices")
    env.reset()
    env.task.n_hit = 3
    assert env.task._success(env.physics) == 0.75
    env = make("wiping", "panda", "vices", observation="lowdim")
    env.reset()
    env.task.wiped[:12] = True
    assert env.task._success(env.physics) == pytest.approx(12 / wiping.N_ELEMENTS)


def test_energy_meter_is_the_integral_of_logged_torques():
    env = make("door", "panda", "vices", seed=0)
    logged = []
    env.add_extra_hook("after_substep",
                       lambda physics, random_state: logged.append(
                           physics.data.actuator_force.copy()))
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(rng.uniform(-1, 1, 18))
    expected = np.abs(np.array(logged)).sum() * PHYSICS_TIMESTEP
    assert len(logged) == 40 * 25
    assert env.task.meters.energy == pytest.approx(expected, rel=1e-9)


def test_force_meter_reads_the_weight_of_a_resting_box():
    root = mjcf.RootElement()
    root.option.timestep = PHYSICS_TIMESTEP
    table = root.worldbody.add("geom", type="box", size=[0.3, 0.3, 0.02], pos=[0, 0, -0.02])
    body = root.worldbody.add("body", pos=[0, 0, 0.05])
    body.add("freejoint")
    mass = 2.5  # kg
    box = body.add("geom", type="box", size=[0.05, 0.05, 0.05], mass=mass)
    physics = mjcf.Physics.from_mjcf_model(root)
    for _ in range(1000):  # 2 s to settle
        physics.step()
    meter = ContactForceMeter(physics, [box], [table])
    force = meter.net_force()
    weight = mass * 9.81
    assert np.linalg.norm(force) == pytest.approx(weight, rel=0.02)
    assert force[2] < 0  # the box pushes the table down


@pytest.mark.parametrize("task, penalty", [("path_following", path_following.HIT_BONUS),
                                           ("door", door_module.JOINT_LIMIT_PENALTY),
                                           ("wiping", wiping.UNSAFE_PENALTY)])
def test_divergence_costs_the_harshest_penalty_and_fails(task, penalty):
    env = make(task, "panda", "vices", seed=0, **TASK_OPTIONS[task])
    env.reset()
    env.step(np.zeros(env.action_spec().shape))
    env.physics.data.qvel[:] = 1e12  # an exploded state: MuJoCo flags it and resets
    ts = env.step(np.zeros(env.action_spec().shape))  # must not raise
    # phase 1 (no energy penalty): exactly the task's harshest termination penalty
    assert ts.last() and ts.discount == 0.0 and ts.reward == -penalty
    assert env.task.divergence_penalty() == penalty == env.task.DIVERGENCE_PENALTY
    assert env.task.meters.diverged and env.task.meters.success == 0.0
    assert env.task.last_reward_terms == {"diverged": -penalty}
    assert env.task.meters.summary()["success"] == 0.0


def test_unknown_task_and_options_are_named():
    with pytest.raises(ValueError, match="unknown task 'doors'; choose one of path_following"):
        make("doors")
    with pytest.raises(ValueError, match="unknown observation 'rgb'; choose one of image, lowdim"):
        make("wiping", observation="rgb")
    with pytest.raises(ValueError, match="unknown option.*energy_penalty for task 'door'; valid "
                                         "options: time_limit, action_space_options, profile"):
        make("door", energy_penalty=1.0)


def test_wiping_image_observation_is_48x48_rgb():
    env = make("wiping", "panda", "vices", seed=0)
    ts = env.reset()
    image = ts.observation["image"]
    assert image.shape == (48, 48, 3) and image.dtype == np.uint8
    assert image.std() > 5  # not a blank frame: table, stain and arm are visible


@pytest.mark.parametrize("task", list(TASK_OPTIONS))
def test_observations_read_the_same_on_both_robots_at_home(task):
    """Task frame: the same situation gives the same numbers on the Panda and the Sawyer."""
    obs = {}
    for robot in ROBOTS:
        options = dict(TASK_OPTIONS[task])
        # at home: without the start's joint noise (its effect differs between the arms)
        env = make(task, robot, "vices", seed=0, start_noise=0.0, **options)
        obs[robot] = env.reset().observation
    for key in obs["panda"]:
        if key in ("stain_xy",):  # the wiping start is randomised around home: same seed, same draw
            np.testing.assert_allclose(obs["panda"][key], obs["sawyer"][key], atol=1e-3)
        elif key == "ee_pos" and task == "wiping":
            np.testing.assert_allclose(obs["panda"][key], obs["sawyer"][key], atol=1e-3)
        else:
            np.testing.assert_allclose(obs["panda"][key], obs["sawyer"][key], atol=2e-3, err_msg=key)

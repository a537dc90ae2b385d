"""Controller fidelity in the tasks: profiles reach the task's controller, every task randomises
its start, and the orientation observation is continuous."""

import mujoco
import numpy as np
import pytest

from vicesbook.control.profile import PAPER, VICESBOOK, ControllerProfile, resolve_profile
from vicesbook.tasks import make

TASKS = {"path_following": {}, "door": {}, "wiping": {"observation": "lowdim"}}


def _first_observation(task, seed, **options):
    env = make(task, "panda", "vices", seed=seed, **TASKS[task], **options)
    obs = env.reset().observation
    return env, np.concatenate([np.ravel(obs[k]) for k in ("ee_pos", "ee_ori")])


@pytest.mark.parametrize("task", list(TASKS))
def test_seeds_change_the_start_and_the_same_seed_repeats_it(task):
    _, a0 = _first_observation(task, 0)
    _, a1 = _first_observation(task, 1)
    env, b0 = _first_observation(task, 0)
    assert np.abs(a0 - a1).max() > 1e-3  # a different start (m, or rotation-matrix entries)
    np.testing.assert_array_equal(a0, b0)
    # the second episode of one environment starts elsewhere again
    _, again = env.reset(), None
    obs = env.reset().observation
    assert np.abs(np.concatenate([obs["ee_pos"], obs["ee_ori"]]) - a0).max() > 1e-3


@pytest.mark.parametrize("task", list(TASKS))
def test_start_noise_zero_gives_the_home_pose(task):
    _, a0 = _first_observation(task, 0, start_noise=0.0)
    _, a1 = _first_observation(task, 1, start_noise=0.0)
    if task == "wiping":  # the pad's start still varies in x, y by design
        np.testing.assert_allclose(a0[3:], a1[3:], atol=1e-4)
    else:
        np.testing.assert_allclose(a0, a1, atol=1e-12)
        np.testing.assert_allclose(a0, [0, 0, 0, 1, 0, 0, 0, 1, 0], atol=1e-9)


def test_door_start_keeps_the_handle_caged():
    """Over 20 starts the cage centre stays within 1 cm + IK tolerance of the handle axis line's
    home point, the door is closed, and no finger touches the handle yet."""
    env = make("door", "panda", "vices", seed=3)
    task = env.task
    for _ in range(20):
        obs = env.reset().observation
        offset = obs["ee_pos"]
        assert abs(offset[0]) < 1e-3 and np.abs(offset[1:]).max() < 0.0101
        assert task.door_angle(env.physics) == 0.0
        tilt = np.rad2deg(np.arccos(np.clip(obs["ee_ori"][0], -1, 1)))
        assert tilt < 10.0  # degrees: the tool's x axis still points at the door


@pytest.mark.parametrize("task", list(TASKS))
def test_orientation_observation_is_continuous(task):
    """200 steps of small random orientation actions: no pose observation component jumps by
    more than 0.2 between steps, while the w >= 0 quaternion it replaces does jump by ~2."""
    env = make(task, "panda", "ee_medium", seed=0, **TASKS[task])
    site = env.task.arm.ee_site
    rng = np.random.default_rng(0)
    ts = env.reset()
    prev = np.concatenate([ts.observation["ee_pos"], ts.observation["ee_ori"]])
    quat_prev, worst, quat_worst = None, 0.0, 0.0
    for t in range(200):
        action = np.zeros(6)
        action[3:] = rng.uniform(-0.3, 0.3, 3)  # up to 0.06 rad per step
        # plus a slow rocking about world x, which takes the tool's quaternion w through 0
        action[3] = 0.5 * np.cos(2 * np.pi * t / 40) + 0.2 * action[3]
        ts = env.step(action)
        now = np.concatenate([ts.observation["ee_pos"], ts.observation["ee_ori"]])
        worst = max(worst, np.abs(now - prev).max())
        prev = now
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, env.physics.bind(site).xmat)
        quat = quat if quat[0] >= 0 else -quat
        if quat_prev is not None:
            quat_worst = max(quat_worst, np.abs(quat - quat_prev).max())
        quat_prev = quat
        if ts.last():
            break
    assert worst < 0.2
    assert quat_worst > 1.0  # the old observation flipped sign near w = 0


@pytest.mark.parametrize("profile", ["paper", "vicesbook", VICESBOOK.replace(torque_limits="datasheet")])
def test_profile_reaches_the_tasks_controller(profile):
    env = make("door", "panda", "vices", seed=0, profile=profile)
    expected = resolve_profile(profile)
    assert env.task.controller.profile == expected
    assert env.task.controller.space.profile == expected
    limits = env.task.controller.reader.read(env.physics.data.ptr).torque_limit
    if expected.torque_limits == "datasheet":
        np.testing.assert_allclose(limits, [87, 87, 87, 87, 12, 12, 12])
    else:
        np.testing.assert_allclose(limits, [80, 80, 80, 80, 80, 12, 12])
    zero_kp = env.task.controller.space.decode(np.zeros(18))["stiffness"][0]
    assert zero_kp == pytest.approx(155.0 if expected.stiffness_scale == "linear" else 54.77, 1e-3)


def test_datasheet_limits_saturate_the_wrist():
    """Under random vices actions joint 5 asks for more than 12 N m; the datasheet profile
    clips it there, the model profile lets it through (up to 80 N m)."""
    peaks = {}
    for name, profile in (("model", PAPER), ("datasheet", PAPER.replace(torque_limits="datasheet"))):
        env = make("path_following", "panda", "ee_high", seed=0, profile=profile)
        env.reset()
        rng = np.random.default_rng(1)
        peak = 0.0
        for _ in range(60):
            env.step(rng.uniform(-1, 1, 6))
            peak = max(peak, abs(env.task.controller.last_torque[4]))
        peaks[name] = peak
    assert peaks["datasheet"] <= 12.0 + 1e-9
    assert peaks["model"] > 12.0


def test_bad_profile_names_the_choices():
    with pytest.raises(ValueError, match="unknown controller profile 'papr'; choose one of paper"):
        make("door", profile="papr")
    with pytest.raises(ValueError, match="unknown lambda_form 'diag'; choose one of decoupled"):
        ControllerProfile(lambda_form="diag")
    with pytest.raises(ValueError, match="unknown profile field.*lambda"):
        PAPER.replace(lambda_=1)
    with pytest.raises(ValueError, match="start_noise"):
        make("door", start_noise=-1.0)

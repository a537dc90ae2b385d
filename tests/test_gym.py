"""The Gymnasium face (vicesbook.gym): check_env on every task, seeding, terminated vs truncated,
and the optional-extra import path."""

import importlib.util
import subprocess
import sys
import warnings

import numpy as np
import pytest

HAS_GYMNASIUM = importlib.util.find_spec("gymnasium") is not None
needs_gym = pytest.mark.skipif(not HAS_GYMNASIUM, reason="gymnasium (the gym extra) missing")

CONFIGS = [("path_following", {}), ("door", {}), ("wiping", {"observation": "image"}),
           ("wiping", {"observation": "lowdim"})]
CONFIG_IDS = ["path_following", "door", "wiping-image", "wiping-lowdim"]


@needs_gym
@pytest.mark.parametrize("flatten", [False, True], ids=["dict", "flat"])
@pytest.mark.parametrize("task,options", CONFIGS, ids=CONFIG_IDS)
def test_check_env_passes(task, options, flatten):
    from gymnasium import spaces
    from gymnasium.utils.env_checker import check_env

    import vicesbook.gym

    env = vicesbook.gym.make(task, robot="panda", flatten_observation=flatten,
                             render_mode="rgb_array", **options)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the infinite Box bounds, the missing gym spec
            check_env(env)
        assert isinstance(env.action_space, spaces.Box)
        assert env.action_space.dtype == np.float32
        assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
        if flatten:
            assert isinstance(env.observation_space, spaces.Box)
            assert env.observation_space.dtype == np.float32
        else:
            assert isinstance(env.observation_space, spaces.Dict)
            assert {"ee_pos", "ee_ori", "ee_vel"} <= set(env.observation_space.spaces)
            if options.get("observation") == "image":
                image = env.observation_space["image"]
                assert image.dtype == np.uint8 and image.shape == (48, 48, 3)
                assert image.low.min() == 0 and image.high.max() == 255
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (240, 320, 3) and frame.std() > 0
    finally:
        env.close()
        env.close()  # idempotent


@needs_gym
@pytest.mark.parametrize("task,options", [("door", {}), ("wiping", {"observation": "image"})],
                         ids=["door", "wiping-image"])
def test_same_seed_same_first_observation(task, options):
    import vicesbook.gym
    from vicesbook.tasks import make as make_dm_env

    env_a = vicesbook.gym.make(task, **options)
    env_b = vicesbook.gym.make(task, seed=99, **options)  # a different construction stream
    try:
        obs_a, _ = env_a.reset(seed=7)
        env_b.reset()
        env_b.step(env_b.action_space.sample())
        obs_b, _ = env_b.reset(seed=7)
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        # a different seed starts elsewhere (the start pose is randomised)
        obs_c, _ = env_a.reset(seed=8)
        assert not np.array_equal(obs_a["ee_pos"], obs_c["ee_pos"])
        # the same episode as the dm_env face's make(seed=7)
        dm_obs = make_dm_env(task, seed=7, **options).reset().observation
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], dm_obs[key].astype(obs_a[key].dtype))
        # the same seed gives the same trajectory too
        action = np.linspace(-0.5, 0.5, env_a.action_space.shape[0]).astype(np.float32)
        env_a.reset(seed=3)
        first = [env_a.step(action)[0]["ee_pos"] for _ in range(3)]
        env_a.reset(seed=3)
        second = [env_a.step(action)[0]["ee_pos"] for _ in range(3)]
        np.testing.assert_array_equal(first, second)
    finally:
        env_a.close()
        env_b.close()


@needs_gym
def test_time_limit_is_truncated():
    import vicesbook.gym

    env = vicesbook.gym.make("door", time_limit=0.5)  # 10 control steps
    try:
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, np.float32)
        for step in range(1, 50):
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert step == 10
        assert truncated is True and terminated is False
        assert info["discount"] == 1.0 and info["meters"]["joint_limit_hits"] == 0
        with pytest.raises(RuntimeError, match="reset"):
            env.step(action)
    finally:
        env.close()


@needs_gym
def test_joint_limit_is_terminated():
    import vicesbook.gym

    # full positive torque on the Panda's joint 6 drives it into its 3.752 rad limit (14 steps)
    env = vicesbook.gym.make("door", action_space="joint_torque")
    try:
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, np.float32)
        action[5] = 1.0
        for _ in range(100):
            _, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert terminated is True and truncated is False
        assert info["discount"] == 0.0
        assert info["meters"]["joint_limit_hits"] == 1
        assert info["reward_terms"]["joint_limit"] == -10.0
    finally:
        env.close()


def test_import_without_gymnasium_says_how_to_install():
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "import vicesbook, vicesbook.tasks, vicesbook.gym\n"
            "try:\n    vicesbook.gym.make('door')\n"
            "except ImportError as e:\n    print('HINT', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "HINT" in out.stdout and 'pip install -e ".[gym]"' in out.stdout

"""The compiled control period (vicesbook.control.period) against the reference loop.

The reference is the Python loop of ``ArmController.substep`` with the numpy laws
(``backend="numpy"``). Contacts amplify round-off (a 1e-15 difference in a torque can change an
impact, and then the trajectories part by 1e-5 within a few steps, between the two reference
backends too), so the task tests copy the reference's state into the compiled task before every
control step and compare what one step computes from the same state. Even so, in some
contact-rich steps the contact solution amplifies round-off to 1e-6..1e-4 within the 25 substeps
(the reference loop with the numpy law and with the compiled law part as much, in other steps):
such steps are counted and skipped, and must be as rare as between the two reference paths.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from vicesbook.control import ACTION_SPACES, free_space_controller
from vicesbook.control import period as compiled_period
from vicesbook.tasks import make
from vicesbook.tasks.wiping import scripted_policy

pytestmark = pytest.mark.skipif(not compiled_period.AVAILABLE, reason="needs numba")
TOL = 1e-9


@pytest.mark.parametrize("profile", ["paper", "vicesbook"])
@pytest.mark.parametrize("robot", ["panda", "sawyer"])
@pytest.mark.parametrize("space", list(ACTION_SPACES))
def test_the_compiled_period_applies_the_reference_torques(space, robot, profile):
    ref = free_space_controller(robot, space, profile=profile, backend="numpy")
    fast = free_space_controller(robot, space, profile=profile, backend="compiled")
    period = fast.compiled_period()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(8):
        a = rng.uniform(-1, 1, ref.space.dim)
        torques = []
        for k in range(ref.n_substeps):
            ref.substep(k, lambda s, a=a: ref.space.plan(ref.space.validate(a), s))
            torques.append(ref.last_torque.copy())
        record = period.run(lambda s, a=a: fast.space.plan(fast.space.validate(a), s))
        worst = max(worst, float(np.abs(record.torque - np.array(torques)).max()))
        assert np.abs(fast._data.qpos - ref._data.qpos).max() < TOL
    assert worst < TOL  # N m
    # the last substep's state, rebuilt from the kernel's buffers
    s_ref, s_fast = ref.last_state, fast.last_state
    for name in ("q", "qdot", "mass_matrix", "bias", "ee_pos_world", "ee_quat_world",
                 "jac_world", "ee_twist_world", "lambda_inv"):
        np.testing.assert_allclose(getattr(s_fast, name), getattr(s_ref, name), atol=1e-9,
                                   err_msg=name)
    assert (s_fast.jdot_qdot is None) == (s_ref.jdot_qdot is None)


def test_the_raw_memory_layout_agrees_with_the_bindings_in_contact():
    env = make("wiping", "panda", "vices", seed=0, observation="lowdim")
    env.reset()
    data = env.physics.data.ptr
    press = np.zeros(env.action_spec().shape)
    press[2] = -0.6
    seen = 0
    for _ in range(15):
        env.step(press)
        layout = compiled_period.DataLayout(data)  # checks ncon, the contact array and mjContact
        seen = max(seen, data.ncon)
        assert layout.read(data, layout.ncon, __import__("ctypes").c_int) == data.ncon
    assert seen >= 2  # the pad pressed on the table


def _sync(dst, src) -> None:
    """Copy the physics and the per-step state of ``src`` into ``dst``."""
    mujoco.mj_copyData(dst.physics.data.ptr, dst.physics.model.ptr, src.physics.data.ptr)
    for name in ("_prev", "_tau", "_qdot", "_q", "_kp", "_kd", "_pos", "_quat"):
        if hasattr(src.task.controller.space, name):
            setattr(dst.task.controller.space, name,
                    copy.deepcopy(getattr(src.task.controller.space, name)))
    for name in ("meters", "wiped", "_wiped_before", "_window_normal", "_pad_contact_substeps",
                 "_theta_prev", "n_hit", "_energy_before"):
        if hasattr(src.task, name):
            setattr(dst.task, name, copy.deepcopy(getattr(src.task, name)))


def _parted(env, ref) -> bool:
    """Whether a step's state or contact forces differ from the reference's by more than TOL."""
    forces, forces_ref = env.task.meters.forces[-25:], ref.task.meters.forces[-25:]
    return bool(np.abs(env.physics.data.qpos - ref.physics.data.qpos).max() > TOL or
                np.abs(forces - forces_ref).max() > TOL * (1.0 + np.abs(forces_ref).max()))


def _pressing_actions(env, steps, rng):
    a = 0.5 * rng.uniform(-1, 1, (steps, env.action_spec().shape[0]))
    a[:, 2] = -0.5  # down: the door's handle region, the wiping table
    return a


@pytest.mark.parametrize("task,options", [("door", {}), ("wiping", {"observation": "lowdim"}),
                                          ("path_following", {})])
@pytest.mark.parametrize("space", ["vices", "joint_impedance", "ee_high"])
def test_a_compiled_control_step_scores_as_the_reference(task, options, space):
    ref = make(task, "panda", space, seed=0, action_space_options={"backend": "numpy"},
               **options)
    fast = make(task, "panda", space, seed=0, **options)
    # the reference loop with the compiled law: how far two reference paths part on their own
    pair = make(task, "panda", space, seed=0, **options)
    pair.uses_compiled_period = False
    assert fast.uses_compiled_period and not ref.uses_compiled_period
    for env in (ref, fast, pair):
        env.reset()
    rng = np.random.default_rng(5)
    in_contact = wiped = compared = skipped = pair_parted = 0
    scripted = task == "wiping" and space == "vices"
    for a in _pressing_actions(ref, 40, rng):
        _sync(fast, ref)
        _sync(pair, ref)
        if scripted:  # to the stain, pressing 2 cm into the table: it wipes
            a = scripted_policy(ref, press_depth=0.02, stiffness_z=300.0)
        t_ref, t_fast = ref.step(a), fast.step(a)
        pair.step(a)
        r, f = ref.task, fast.task
        in_contact += r.step_meters.contact_substeps > 0
        pair_parted += _parted(pair, ref)
        if _parted(fast, ref):
            skipped += 1  # the contact solution parted from the reference within this step
            if t_ref.last() or t_fast.last():
                break
            continue
        compared += 1
        assert np.abs(fast.physics.data.qpos - ref.physics.data.qpos).max() < TOL
        assert t_fast.reward == pytest.approx(t_ref.reward, rel=TOL, abs=TOL)
        assert t_fast.step_type == t_ref.step_type
        assert f.last_reward_terms.keys() == r.last_reward_terms.keys()
        for key, value in r.last_reward_terms.items():
            assert f.last_reward_terms[key] == pytest.approx(value, rel=TOL, abs=TOL), key
        for name in ("force_max", "force_excess", "force_over", "contact_substeps"):
            assert getattr(f.step_meters, name) == pytest.approx(
                getattr(r.step_meters, name), rel=TOL, abs=TOL), name
        np.testing.assert_allclose(f.step_meters.ee_pos, r.step_meters.ee_pos, atol=TOL)
        np.testing.assert_allclose(f.meters.forces[-25:], r.meters.forces[-25:], rtol=TOL,
                                   atol=TOL)
        for name in ("energy", "energy_above_gravity", "force_sum", "force_max",
                     "contact_samples", "force_samples", "joint_limit_hits", "collisions",
                     "success", "steps"):
            assert getattr(f.meters, name) == pytest.approx(getattr(r.meters, name), rel=TOL,
                                                            abs=TOL), name
        for key, obs in t_ref.observation.items():
            np.testing.assert_allclose(t_fast.observation[key], obs, atol=TOL, err_msg=key)
        if task == "wiping":
            assert np.array_equal(f.wiped, r.wiped)
            wiped = max(wiped, int(r.wiped.sum()))
        if t_ref.last():
            break
    # as rare as between the two reference paths, and rare
    assert skipped <= max(2, 2 * pair_parted) and skipped <= compared // 5, (skipped,
                                                                             pair_parted, compared)
    if task == "door" or (task == "wiping" and space != "joint_impedance"):
        assert in_contact >= (3 if space == "vices" else 1)  # the comparison saw contact forces
    if task == "wiping" and space == "vices":
        assert wiped > 0  # and wiping


def test_a_whole_contact_free_episode_is_the_reference_episode():
    """Path following never touches anything: the whole episode agrees, meters included."""
    ref = make("path_following", "sawyer", "vices", seed=2,
               action_space_options={"backend": "numpy"})
    fast = make("path_following", "sawyer", "vices", seed=2)
    ref.reset()
    fast.reset()
    rng = np.random.default_rng(0)
    for a in 0.4 * rng.uniform(-1, 1, (60, ref.action_spec().shape[0])):
        t_ref, t_fast = ref.step(a), fast.step(a)
        assert t_fast.reward == pytest.approx(t_ref.reward, rel=1e-9, abs=1e-12)
        for key, obs in t_ref.observation.items():
            np.testing.assert_allclose(t_fast.observation[key], obs, atol=1e-9, err_msg=key)
    for key, value in ref.task.episode_summary().items():
        assert fast.task.episode_summary()[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_a_substep_hook_runs_on_the_reference_loop():
    env = make("door", "panda", "vices", seed=0)
    assert env.uses_compiled_period
    calls = []
    env.add_extra_hook("after_substep", lambda physics, random_state: calls.append(1))
    assert not env.uses_compiled_period
    env.reset()
    env.step(np.zeros(env.action_spec().shape))
    assert len(calls) == 25
    env.uses_compiled_period = True  # still not: the hook needs every substep
    assert not env.uses_compiled_period


def test_an_after_step_hook_that_moves_the_arm_is_observed():
    """A hook writing the state through physics.bind after the task's after_step: the tool
    observables see the moved arm (a bound read forwards a dirty physics first), as the
    reward's bound reads do."""
    def nudge(physics, random_state):
        joints = physics.bind(env.task.arm.joints)
        joints.qpos = joints.qpos + 0.1

    env = make("door", "panda", "vices", seed=0)
    env.add_extra_hook("after_step", nudge)
    assert env.uses_compiled_period  # an after_step hook does not act between substeps
    env.reset()
    ts = env.step(np.zeros(env.action_spec().shape))
    site = env.physics.bind(env.task.arm.ee_site)  # reads after a forward of the moved state
    np.testing.assert_array_equal(ts.observation["ee_pos"], site.xpos - env.task.ee_home)


def test_the_step_s_final_forward_reports_a_warning_as_physics_forward_does():
    """after_step's forward: where MuJoCo flags a warning (a NaN control), the same
    PhysicsError and the same warning counters as dm_control's physics.forward(), and under
    suppress_physics_errors no error at all."""
    from dm_control.rl import control

    outcomes = []
    for through_task in (False, True):
        env = make("door", "panda", "vices", seed=0)
        env.reset()
        env.physics.data.ctrl[0] = np.nan
        forward = (lambda: env.task._forward(env.physics)) if through_task else env.physics.forward
        with pytest.raises(control.PhysicsError) as error:
            forward()
        outcomes.append((str(error.value), env.physics.data.warning.number.copy()))
        with env.physics.suppress_physics_errors():
            forward()  # logged, not raised
    assert outcomes[0][0] == outcomes[1][0] and "mjWARN_BADCTRL" in outcomes[0][0]
    np.testing.assert_array_equal(outcomes[0][1], outcomes[1][1])


def test_the_reference_loop_can_be_chosen_per_environment():
    env = make("door", "panda", "ee_medium", seed=0)
    env.uses_compiled_period = False
    assert not env.uses_compiled_period
    env.reset()
    env.step(np.zeros(env.action_spec().shape))
    env.uses_compiled_period = True
    assert env.uses_compiled_period
    assert make("door", "panda_real", "vices", seed=0).uses_compiled_period is False


@pytest.mark.parametrize("task,options", [("door", {}), ("wiping", {"observation": "lowdim"})])
def test_a_diverging_step_is_metered_as_on_the_reference_loop(task, options):
    """MuJoCo resets an exploded state mid-step; both paths then drop the last substep's meters
    and end the episode with the flag."""
    envs = [make(task, "panda", "vices", seed=0, action_space_options={"backend": b}, **options)
            for b in ("numpy", "compiled")]
    summaries = []
    for env in envs:
        env.reset()
        env.step(np.zeros(env.action_spec().shape))
        env.physics.data.qvel[:] = 1e12
        ts = env.step(np.zeros(env.action_spec().shape))
        assert ts.last() and env.task.meters.diverged
        summaries.append(env.task.meters.summary())
        assert env.task.meters.force_samples == 25 + 24
        summaries[-1]["observation"] = ts.observation  # of the state MuJoCo reset to
    for key, obs in summaries[0].pop("observation").items():
        np.testing.assert_allclose(summaries[1]["observation"][key], obs, atol=1e-12, err_msg=key)
    summaries[1].pop("observation")
    for key, value in summaries[0].items():
        assert summaries[1][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_an_observable_read_within_the_step_runs_the_reference_loop():
    """A buffer of 5 substeps (or a delay) needs the intermediate states: the reference loop."""
    envs = [make("path_following", "panda", "vices", seed=0, action_space_options={"backend": b})
            for b in ("numpy", "compiled")]
    for env in envs:
        env.task.observables["ee_pos"].configure(buffer_size=5)  # applies from the next reset
    rows = []
    for env in envs:
        env.reset()
        assert not env.uses_compiled_period
        rows.append(env.step(0.5 * np.ones(env.action_spec().shape)).observation["ee_pos"])
    assert rows[1].shape == (5, 3) and len(np.unique(rows[1][:, 1])) == 5  # five substeps
    np.testing.assert_allclose(rows[1], rows[0], atol=1e-9)


def test_per_substep_code_the_kernel_does_not_know_runs_the_reference_loop():
    from vicesbook.control.action_spaces import Vices
    from vicesbook.tasks.meters import ContactForceMeter

    class Scaled(Vices):
        def torque(self, k, state):
            return 0.5 * super().torque(k, state)

    env = make("door", "panda", "vices", seed=0)
    env.task.controller.space.__class__ = Scaled
    env.task._period_built = False
    assert not env.uses_compiled_period

    class Doubled(ContactForceMeter):
        def measure(self):
            total, normal = super().measure()
            return 2 * total, 2 * normal

    env = make("door", "panda", "vices", seed=0)
    env.task._force_meter.__class__ = Doubled
    env.task._period_built = False
    assert not env.uses_compiled_period
    calls = []
    env = make("door", "panda", "vices", seed=0)
    env.add_extra_hook("before_substep", lambda physics, action, random_state: calls.append(1))
    env.reset()
    env.step(np.zeros(env.action_spec().shape))
    assert not env.uses_compiled_period and len(calls) == 25


def test_a_compiled_period_cannot_be_copied():
    env = make("door", "panda", "vices", seed=0)
    with pytest.raises(TypeError, match="cannot be copied"):
        copy.deepcopy(env.task.compiled_period)


@pytest.mark.parametrize("space", ["joint_position", "ee_medium"])
def test_scalar_gains_in_set_goal_work_on_both_backends(space):
    spaces = [free_space_controller("panda", space, backend=b).space for b in ("numpy", "compiled")]
    state = free_space_controller("panda", space).read_state()
    for s in spaces:
        s.reset(state)
        if space == "joint_position":
            s.set_goal(state.q + 0.1, 40.0, 0.9)
        else:
            s.set_goal(state.ee_pos_world + 0.02, state.ee_quat_world, 80.0, 0.8)
    for name in ("_kp", "_kd"):
        np.testing.assert_allclose(getattr(spaces[1], name), getattr(spaces[0], name), rtol=1e-13)


def test_a_free_space_controller_steps_with_the_compiled_period_by_default():
    fast = free_space_controller("panda", "vices")
    ref = free_space_controller("panda", "vices")
    ref.use_compiled_period = False
    a = np.random.default_rng(2).uniform(-1, 1, fast.space.dim)
    assert fast.step(a) and ref.step(a)
    assert fast._last_period is not None and ref._last_period is None  # the paths taken
    np.testing.assert_allclose(fast.last_torque, ref.last_torque, atol=1e-9)
    np.testing.assert_allclose(fast.last_state.ee_pos_world, ref.last_state.ee_pos_world,
                               atol=1e-12)
    assert np.abs(fast._data.qpos - ref._data.qpos).max() < 1e-12


def test_a_fresh_process_loads_the_control_period_from_numbas_cache():
    """The kernel calls libmujoco by symbol (no address baked into its code), so numba caches it
    on disk: a second process loads it instead of compiling it (its first step then costs the
    cache load, not seconds of compilation). The first process compiles it if no test has."""
    import subprocess
    import sys
    code = ("import numpy as np\nfrom vicesbook.control import kernels\n"
            "from vicesbook.tasks import make\n"
            "env = make('door', 'panda', 'vices', seed=0)\nenv.reset()\n"
            "env.step(np.zeros(env.action_spec().shape))\n"
            "assert env.uses_compiled_period\n"
            "s = kernels.control_period.stats\n"
            "print(sum(s.cache_hits.values()), sum(s.cache_misses.values()))\n")
    counts = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=600)
        assert out.returncode == 0, out.stderr
        counts.append([int(x) for x in out.stdout.split()[-2:]])
    hits, misses = counts[1]
    assert hits == 1 and misses == 0, counts

"""Task settings presets (vicesbook.tasks.settings): paper_text is tranche 1's task, bit for
bit; every lineage field does what the authors' task code does, on scripted episodes."""

import numpy as np
import pytest

from vicesbook.control.interpolation import rotate_quat
from vicesbook.control.operational import orientation_error
from vicesbook.robots import ARMS
from vicesbook.tasks import door, make, path_following, wiping
from vicesbook.tasks.settings import (PRESETS, DoorSettings, PathSettings, WipingSettings,
                                      resolve_settings)


def _run(env, policy, limit=10_000):
    ts = env.reset()
    steps, rewards, terms = 0, [], []
    while not ts.last() and steps < limit:
        ts = env.step(policy(env))
        steps += 1
        rewards.append(ts.reward)
        terms.append(dict(env.task.last_reward_terms))
    return ts, steps, rewards, terms


def test_presets_resolve_and_bad_settings_name_the_choices():
    for task, presets in PRESETS.items():
        assert resolve_settings(task, None) is presets["paper_text"]
        assert resolve_settings(task, "lineage") is presets["lineage"]
        # a run's config stores to_dict(): it reads back as the preset itself
        assert resolve_settings(task, presets["lineage"].to_dict()) is presets["lineage"]
    custom = PRESETS["door"]["lineage"].replace(unsafe_success="keep")
    assert custom.name == "custom" and custom.start == "on_handle"
    assert resolve_settings("door", custom.to_dict()) == custom
    with pytest.raises(ValueError, match="choose one of paper_text, lineage"):
        resolve_settings("door", "authors")
    with pytest.raises(ValueError, match="unknown start 'standing'; choose one of home, on_handle"):
        DoorSettings(start="standing")
    with pytest.raises(ValueError, match="unknown PathSettings field"):
        PRESETS["path_following"]["lineage"].replace(horizon=5)
    with pytest.raises(ValueError, match="must be a DoorSettings"):
        resolve_settings("door", WipingSettings())
    with pytest.raises(ValueError, match="unknown task settings"):
        make("door", settings="bogus")
    # the paper_text wiping penalty's options do not combine with lineage's own penalty
    with pytest.raises(ValueError, match="force_penalty / force_weight"):
        make("wiping", observation="lowdim", settings="lineage", force_weight=0.004)


def test_mixed_settings_take_named_fields_from_the_other_preset():
    mix = resolve_settings("path_following", {"base": "paper_text", "take": "lineage",
                                              "fields": ["horizon_steps", "hit_check"]})
    assert mix.name == "paper_text+lineage:horizon_steps,hit_check"
    assert (mix.horizon_steps, mix.hit_check, mix.dense) == (1024, "step_end", "inverse")
    # a run's config stores the fields in full: they read back as the same settings
    assert resolve_settings("path_following", mix.to_dict()) == mix
    with pytest.raises(ValueError, match="unknown take preset 'authors'; choose one of "
                                         "paper_text, lineage"):
        resolve_settings("door", {"base": "paper_text", "take": "authors", "fields": ["start"]})
    with pytest.raises(ValueError, match="unknown field.s. horizon; DoorSettings fields: "
                                         "unsafe_success, joint_limit_margin, start"):
        resolve_settings("door", {"base": "paper_text", "take": "lineage", "fields": ["horizon"]})
    with pytest.raises(ValueError, match="fields is a list of field names, got the string"):
        resolve_settings("door", {"base": "paper_text", "take": "lineage", "fields": "start"})
    with pytest.raises(ValueError, match="no fields given"):
        resolve_settings("door", {"base": "paper_text", "take": "lineage", "fields": []})
    with pytest.raises(ValueError, match="take the keys base, take, fields; got base, field"):
        resolve_settings("door", {"base": "paper_text", "field": ["start"]})


def test_path_following_ignores_the_joint_limit_fields_but_in_the_limit_meter():
    """plan.toml's arm C registers joint_limit_margin and unsafe_success as having no effect on
    path following: the same actions give the same states, rewards and success, and only the
    joint_limit_hits meter (0.1 rad from a limit instead of 0.01) counts more."""
    from vicesbook.campaign.plan import load_plan, plan_path
    spec = load_plan(plan_path()).data["tranche2"]["sensitivity"]
    fields = next(g["fields"] for g in spec["no_effect"] if g["task"] == "path_following")
    runs = []
    for settings in ("paper_text", {"base": "paper_text", "take": "lineage", "fields": fields}):
        env = make("path_following", "panda", "joint_velocity", seed=3, settings=settings)
        action = np.ones(env.action_spec().shape)  # every joint at full speed into its limit
        ts, steps, rewards, _ = _run(env, lambda e: action)
        runs.append((steps, rewards, ts.observation, env.task.meters.success,
                     env.task.meters.joint_limit_hits))
        env.close()
    (s0, r0, o0, ok0, hits0), (s1, r1, o1, ok1, hits1) = runs
    assert s0 == s1 == 200 and r0 == r1 and ok0 == ok1
    assert all(np.array_equal(o0[k], o1[k]) for k in o0)
    assert hits1 > hits0 > 0


@pytest.mark.parametrize("task", ["path_following", "door", "wiping"])
def test_lineage_builds_on_every_arm_with_the_same_interfaces(task):
    opts = {"observation": "lowdim"} if task == "wiping" else {}
    for robot in ARMS:
        specs = {}
        for settings in ("paper_text", "lineage"):
            env = make(task, robot, "ee_medium", seed=0, settings=settings, **opts)
            ts = env.reset()
            ts = env.step(np.zeros(env.action_spec().shape))
            specs[settings] = ({k: v.shape for k, v in env.observation_spec().items()},
                               env.action_spec().shape)
            assert np.isfinite(ts.reward)
            assert env.task.joint_limit_margin == (0.1 if settings == "lineage" else 0.01)
            env.close()
        # one policy can be evaluated under both presets
        assert specs["paper_text"] == specs["lineage"], robot


def _turn_part_way_door(fraction):
    """Move the cage along the handle's arc turning the tool by ``fraction`` of the door angle
    about the vertical (0: hold the start orientation; 1: turn with the leaf)."""
    def policy(env, lead=np.deg2rad(15.0)):
        task = env.task
        state = task.controller.read_state()
        theta = task.door_angle(env.physics)
        target = door.handle_position(task.hinge_pos, min(theta + lead,
                                                          door.THETA_GOAL + np.deg2rad(1.5)))
        goal = rotate_quat(np.array([0.0, 0.0, fraction * theta]), task.ee_home_quat)
        return task.controller.space.encode(
            delta_pos=np.clip(target - state.ee_pos_world, -0.05, 0.05),
            delta_ori=np.clip(orientation_error(goal, state.ee_quat_world), -0.2, 0.2))
    return policy


_half_turn_door = _turn_part_way_door(0.5)


def test_lineage_door_starts_on_handle_and_turning_with_the_door_meets_the_limit():
    env = make("door", "panda", "ee_medium", seed=0, settings="lineage", start_noise=0.0)
    env.reset()
    q = env.physics.bind(env.task.arm.joints).qpos
    # joint 7 0.61 rad from its limit, as the authors' start (2.897 - 2.2877 rad), held while
    # joints 1-6 level the tool
    assert q[6] == pytest.approx(-2.8973 + (2.8973 - 2.28768505), abs=1e-9)
    # the cage still holds the handle: turning the tool by half the door angle opens the door
    ts, steps, _, _ = _run(env, _half_turn_door)
    assert steps == 1024 and env.task.meters.success > 0.95  # held for the 51.2 s
    assert env.task.meters.joint_limit_hits == 0 and env.task.meters.collisions == 0
    # holding the start orientation brings link 7 against the leaf (~47 deg): the episode ends
    ts, steps, rewards, _ = _run(env, _turn_part_way_door(0.0))
    assert steps < 60 and env.task.meters.collisions == 1 and rewards[-1] == -20.0
    # turning the gripper with the leaf (the paper_text reference) runs joint 7 into its limit
    # (~44 deg): the episode ends with the collision penalty instead of every other term,
    # and (unsafe_success = zero) scores nothing
    ts, steps, rewards, terms = _run(env, door.scripted_policy)
    assert steps < 60 and ts.last() and env.task.meters.joint_limit_hits == 1
    assert rewards[-1] == -20.0 and terms[-1]["unsafe"] == -20.0
    assert env.task.meters.success == 0.0
    # the same policy under paper_text (home start, 0.01 rad margin) opens the door
    env.close()
    env = make("door", "panda", "ee_medium", seed=0, start_noise=0.0)
    _run(env, door.scripted_policy)
    assert env.task.meters.success > 0.95 and env.task.meters.joint_limit_hits == 0
    env.close()


def test_every_door_start_cages_the_bar_without_touching_it():
    """At reset, in both presets and over the twenty evaluation starts, the tool points down
    (within the start noise's few degrees), the cage holds the bar without contact, and the
    first step of a zero action meets no contact force. The lineage start turns joint 7 by
    176 deg about an axis 7.3 deg off the vertical; unlevelled, that tilted the tool 14.6 deg
    and pressed the bar against the palm and both fingers (up to 2.7 kN on start 10006)."""
    for settings in ("paper_text", "lineage"):
        tilts = []
        for seed in range(10_000, 10_020):
            env = make("door", "panda", "ee_medium", seed=seed, settings=settings)
            env.reset()
            task, data = env.task, env.physics.data
            tool_z = data.site_xmat[task.controller.reader.site_id].reshape(3, 3)[:, 2]
            tilts.append(np.degrees(np.arccos(-tool_z[2])))
            assert data.ncon == 0, (settings, seed)
            env.step(np.zeros(env.action_spec().shape))
            assert task.step_meters.force_max == 0.0, (settings, seed)
            env.close()
        assert max(tilts) < 6.0, (settings, max(tilts))


# per joint space, a constant action that drives a joint into its limit (index, sign)
LIMIT_ACTIONS = {"joint_torque": (6, -1.0), "joint_velocity": (3, -1.0),
                 "joint_position": (6, -1.0), "joint_impedance": (6, -1.0)}


@pytest.mark.parametrize("space", list(LIMIT_ACTIONS))
def test_every_joint_space_can_reach_a_joint_limit_in_the_lineage_door(space):
    joint, sign = LIMIT_ACTIONS[space]
    results = {}
    for settings in ("lineage", PRESETS["door"]["lineage"].replace(unsafe_success="keep")):
        env = make("door", "panda", space, seed=0, settings=settings)

        def push(env):
            a = np.zeros(env.action_spec().shape)
            a[joint] = sign
            return a

        ts, steps, rewards, terms = _run(env, push)
        assert ts.last() and steps < 200 and env.task.meters.joint_limit_hits == 1, space
        assert rewards[-1] == -20.0  # the authors' penalty replaces the step's other terms
        results[getattr(settings, "unsafe_success", "zero")] = env.task.meters.success
        env.close()
    assert results["zero"] == 0.0  # unsafe_success = zero: the stop scores nothing


def _pull_closed(env):
    """Pull the handle towards the robot, against the door's closed stop (hinge at 0)."""
    state = env.task.controller.read_state()
    return env.task.controller.space.encode(
        delta_pos=np.array([-0.05, 0.0, 0.0]),
        delta_ori=np.clip(orientation_error(env.task.ee_home_quat, state.ee_quat_world),
                          -0.2, 0.2))


@pytest.mark.parametrize("policy", [_half_turn_door, _pull_closed])
def test_lineage_door_reward_terms_follow_the_authors_formulas(policy):
    env = make("door", "panda", "ee_high", seed=1, settings="lineage")
    task = env.task
    ts = env.reset()
    seen_force = False
    steps = 0
    handle_terms = []
    while not ts.last():
        ts = env.step(policy(env))
        steps += 1
        terms = task.last_reward_terms
        theta, theta_dot = task.door_angle(env.physics), float(task._hinge.qvel[0])
        err = abs(theta - 1.04)  # the authors' hinge_goal
        if terms["unsafe"]:  # an arm contact or a joint limit: -20 instead of every term
            assert terms["unsafe"] == -20.0 and ts.reward == -20.0 and ts.last()
            break
        force, torque = task.wrist_wrench()  # the same state the reward read
        expect = (0.01 * force if force > 40.0 else 0.0) + (0.1 * torque if torque > 4.0 else 0.0)
        assert terms["force"] == pytest.approx(-expect, rel=1e-12, abs=1e-12)
        seen_force |= expect > 0
        if err < 0.05 and abs(theta_dot) < 0.1:
            assert terms["goal"] == 500.0 and terms["shaped"] == 0.0
        else:
            assert terms["goal"] == 0.0
            assert terms["shaped"] == pytest.approx(30.0 * (1.04 - err))
            assert terms["velocity"] == pytest.approx(-10.0 * theta_dot)
        # the handle term: +1 with the tool centre at the handle (5 cm in x-y, 2 cm in z)
        tcp = task.controller.read_state().ee_pos_world
        handle = door.handle_position(task.hinge_pos, theta)
        d = np.linalg.norm(tcp[:2] - handle[:2])
        near = d < 0.05 and abs(tcp[2] - handle[2]) < 0.02
        assert terms["handle"] == pytest.approx(1.0 if near else 0.5 * (1 - np.tanh(3 * d)))
        handle_terms.append(terms["handle"])
        assert ts.reward == pytest.approx(sum(terms.values()))
    if policy is _half_turn_door:
        assert steps == 1024  # the authors' horizon
        assert min(handle_terms) == 1.0  # the cage stays at the handle all the way
        assert task.meters.success > 0.9
    else:  # pulling against the stop: the wrist reads more than the 40 N threshold
        assert seen_force and task.meters.success < 0.05
    env.close()


def test_lineage_path_following_pays_the_authors_terms():
    env = make("path_following", "panda", "ee_medium", seed=0, settings="lineage")
    ts, steps, rewards, terms = _run(env, path_following.scripted_policy)
    assert steps == 1024  # the authors' horizon
    hits = [k for k, t in enumerate(terms) if t["hit"]]
    assert len(hits) == 4 and env.task.meters.success == 1.0
    for k in hits:  # a hit earns 100 instead of the dense term
        assert terms[k]["hit"] == 100.0 and terms[k]["dense"] == 0.0
    done = hits[-1]
    assert terms[done]["complete"] == 25.0 * (1024 - (done + 1))
    via = env.task.via_points
    # before completion: 30 (1 - tanh(5 d)) towards the next via-point; after: towards the last
    assert terms[done - 1]["dense"] > 0 and terms[done + 5]["dense"] > 25.0
    d_end = np.linalg.norm(env.task._ee(env.physics) - via[-1])
    assert terms[-1]["dense"] == pytest.approx(30.0 * (1.0 - np.tanh(5.0 * d_end)))
    env.close()
    # paper_text on the same policy: 200 steps, 10 per hit, nothing after completion
    env = make("path_following", "panda", "ee_medium", seed=0)
    ts, steps, rewards, terms = _run(env, path_following.scripted_policy)
    assert steps == 200 and sorted({t["hit"] for t in terms}) == [0.0, 10.0]
    done = max(k for k, t in enumerate(terms) if t["hit"])
    assert all(t["dense"] == 0.0 for t in terms[done + 1:])
    env.close()


def test_lineage_wiping_wipes_by_proximity_and_pays_for_pressing():
    light = lambda env: wiping.scripted_policy(env, press_depth=0.002, stiffness_z=30.0)  # noqa
    results = {}
    for settings in ("paper_text", "lineage"):
        env = make("wiping", "panda", "vices", seed=0, observation="lowdim", settings=settings)
        ts, steps, rewards, terms = _run(env, light)
        results[settings] = (env.task.meters.success, env.task.meters.force_mean_contact, terms)
        env.close()
    # a light touch (below the 10 N force window) wipes nothing under paper_text ...
    assert results["paper_text"][0] == 0.0 and results["paper_text"][1] < 10.0
    # ... and the whole stain under the proximity rule (no force threshold), 20 per element
    # and the 50 completion bonus
    wiped, _, terms = results["lineage"]
    assert wiped == 1.0
    assert sum(t["wipe"] for t in terms) == 20.0 * wiping.N_ELEMENTS
    assert terms[-1]["complete"] == 50.0
    # the pressing reward (1-100 N) and the over-100 N penalty, on a harder press, against the
    # pad's net force at each step's end
    env = make("wiping", "panda", "vices", seed=1, observation="lowdim", settings="lineage")
    task = env.task
    ts = env.reset()
    kinds = set()
    while not ts.last():
        ts = env.step(wiping.scripted_policy(env, press_depth=0.03, stiffness_z=300.0))
        t, f = task.last_reward_terms, task.pad_force_now()
        if t["unsafe"]:
            break
        if f > 100.0:
            assert t["force"] == pytest.approx(-0.01 * f) and t["pressing"] == 0.0
            kinds.add("over")
        elif f > 1.0:
            assert t["pressing"] == pytest.approx(0.5 + 0.01 * f) and t["force"] == 0.0
            kinds.add("pressing")
        else:
            assert t["pressing"] == 0.0 and t["force"] == 0.0
    assert kinds == {"over", "pressing"}
    env.close()


def test_lineage_wiping_collision_replaces_the_reward_and_zeroes_success():
    # drive the arm down through the table: an arm link touches it, the episode ends with
    # -20 in place of every other term, and (unsafe_success = zero) scores nothing
    def dive(env):
        space = env.task.controller.space
        values = {"delta_pos": np.array([0.0, 0.0, -0.05]),
                  "delta_ori": np.array([0.0, 0.2, 0.0])}
        if space.name == "vices":
            values.update(stiffness=300.0, damping_ratio=1.0)
        return space.encode(**values)

    env = make("wiping", "panda", "vices", seed=0, observation="lowdim", settings="lineage")
    ts, steps, rewards, terms = _run(env, dive)
    assert ts.last() and steps < 300
    assert env.task.unsafe_stop_now()
    assert rewards[-1] == -20.0 and terms[-1]["unsafe"] == -20.0
    assert env.task.meters.success == 0.0
    env.close()


def test_settings_are_recorded_in_the_run_config(tmp_path):
    import json

    from vicesbook.experiments.train import train
    train("door", "panda", "vices", seed=0, steps=200, out=tmp_path, workers=0,
          task_options={"settings": "lineage"}, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2})
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["env_spec"]["options"]["settings"] == "lineage"
    assert cfg["task_settings"] == PRESETS["door"]["lineage"].to_dict()
    assert PathSettings().name == "custom"
    # a preset edited after the run was trained (here: the record says so) is refused on
    # resume and on evaluation, naming the field; an explicit settings override still evaluates
    from vicesbook.experiments.evaluate import evaluate
    cfg["task_settings"]["arm_contact_penalty"] = 25.0
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    edited = "task settings .lineage. changed since it was trained: arm_contact_penalty was 25.0"
    with pytest.raises(ValueError, match="cannot resume .*" + edited):
        train("door", "panda", "vices", seed=0, steps=400, out=tmp_path, workers=0, resume=True,
              task_options={"settings": "lineage"}, show_progress=False, extend=True,
              ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2})
    with pytest.raises(ValueError, match="cannot evaluate .*" + edited):
        evaluate(tmp_path / "checkpoint.pt", episodes=1)
    from vicesbook.experiments.train import branch
    with pytest.raises(ValueError, match="cannot branch from .*" + edited):  # a phase 2
        branch(tmp_path / "checkpoint.pt", tmp_path / "phase2", {"energy_penalty": 0.1}, 400)
    assert not (tmp_path / "phase2" / "checkpoint.pt").exists()
    table = evaluate(tmp_path / "checkpoint.pt", episodes=1,
                     task_options={"settings": cfg["task_settings"]})
    assert len(table) == 1


@pytest.mark.parametrize("task,paper_text_steps", [("door", 200), ("wiping", 300),
                                                    ("path_following", 200)])
def test_each_preset_sets_its_horizon(task, paper_text_steps):
    """paper_text keeps the project's horizons (10 s, 15 s, 10 s); lineage takes the authors'
    run arguments' ``horizon`` (1024 steps, 51.2 s) on every task; an explicit time_limit
    still wins."""
    options = {"observation": "lowdim"} if task == "wiping" else {}
    for settings, steps in (("paper_text", paper_text_steps), ("lineage", 1024)):
        env = make(task, "panda", "vices", seed=0, settings=settings, **options)
        assert env.task.time_limit == pytest.approx(steps * 0.05)
        env.close()
    env = make(task, "panda", "vices", seed=0, settings="lineage", time_limit=2.0, **options)
    ts, n = env.reset(), 0
    while not ts.last():
        ts, n = env.step(np.zeros(env.action_spec().shape)), n + 1
    assert n == 40
    env.close()
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="time_limit must be a finite episode length > 0 s"):
            make(task, "panda", "vices", seed=0, time_limit=bad, **options)


def test_a_settings_field_added_after_a_run_was_recorded_counts_as_its_default(tmp_path):
    """A config recorded before a field existed (here the door's horizon_steps) reads as the
    field's default: the behaviour the code had then."""
    import json

    from vicesbook.experiments.train import check_settings_unchanged
    for preset in ("paper_text", "lineage"):
        old = PRESETS["door"][preset].to_dict()
        del old["horizon_steps"]
        (tmp_path / "config.json").write_text(json.dumps({"task_settings": old}))
        if preset == "paper_text":  # 200 steps then and now
            check_settings_unchanged(tmp_path, "door", {"settings": preset}, "resume")
        else:
            with pytest.raises(ValueError, match="horizon_steps was 200, now 1024"):
                check_settings_unchanged(tmp_path, "door", {"settings": preset}, "resume")


def test_an_arm_contact_ends_the_lineage_door_but_not_the_paper_text_one():
    """Random joint-impedance actions (fixed seeds) bring an arm link against the door: under
    lineage the episode ends there with -20 and scores 0; under paper_text it costs 1 a step
    and goes on."""
    ends = {}
    for settings in ("lineage", "paper_text"):
        env = make("door", "panda", "joint_impedance", seed=0, settings=settings)
        rng = np.random.default_rng(0)
        ts, steps, rewards, terms = _run(
            env, lambda env: np.clip(rng.normal(0.0, 1.0, env.action_spec().shape), -1, 1))
        ends[settings] = (steps, env.task.meters.collisions, rewards[-1], terms[-1],
                          env.task.meters.success)
        env.close()
    steps, collisions, last, terms, success = ends["lineage"]
    assert steps < 200 and collisions == 1 and last == -20.0 and terms["unsafe"] == -20.0
    assert success == 0.0
    # the same actions' episode runs to the time limit, through its arm contacts
    assert ends["paper_text"][0] == 200 and ends["paper_text"][1] > 0

"""The sim-to-real proxy panda_real and the paper's 10-trial wiping protocol."""

import numpy as np
import pytest
from dm_control import mjcf

from vicesbook.robots import free_space_model
from vicesbook.control.real_proxy import RealProxyController
from vicesbook.robots.specs import PANDA, PANDA_REAL
from vicesbook.tasks import make
from vicesbook.tasks.wiping import scripted_policy
from vicesbook.tasks.wiping_camera import STAIN_PIXEL, segment_stain


def test_panda_real_model_perturbations():
    arm, root = free_space_model("panda_real")
    physics = mjcf.Physics.from_mjcf_model(root)
    nominal_arm, nominal_root = free_space_model("panda")
    nominal = mjcf.Physics.from_mjcf_model(nominal_root)
    # datasheet torque limits as the motors' ctrlrange (87 N m on joints 1-4, 12 on 5-7)
    np.testing.assert_array_equal(physics.bind(arm.actuators).ctrlrange[:, 1],
                                  [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_array_equal(nominal.bind(nominal_arm.actuators).ctrlrange[:, 1],
                                  [80, 80, 80, 80, 80, 12, 12])
    # damping and friction 4 x the Panda's
    np.testing.assert_allclose(physics.bind(arm.joints).damping, 4 * np.array(PANDA.damping))
    np.testing.assert_allclose(physics.bind(arm.joints).frictionloss,
                               4 * np.array(PANDA.frictionloss))
    # every link's mass and inertias within +-15 % of the model's, and all different
    links = [b for b in arm.mjcf_model.find_all("body") if b.name in arm.inertia_factors]
    assert len(links) == 9  # link0-7 and the hand
    for body in links:
        real = physics.bind(body)
        ref = nominal.bind(nominal_arm.mjcf_model.find("body", body.name))
        mass_ratio = float(real.mass[0] if np.ndim(real.mass) else real.mass) / float(
            ref.mass[0] if np.ndim(ref.mass) else ref.mass)
        inertia_ratio = np.asarray(real.inertia) / np.asarray(ref.inertia)
        assert 0.85 <= mass_ratio <= 1.15 and mass_ratio != 1.0
        assert np.all((inertia_ratio >= 0.85) & (inertia_ratio <= 1.15))
        assert np.all(inertia_ratio != 1.0)
    # fixed per instance (seed 2019): a second build is the same robot
    arm2, _ = free_space_model("panda_real")
    for name, (f_mass, f_inertia) in arm.inertia_factors.items():
        assert arm2.inertia_factors[name][0] == f_mass
        np.testing.assert_array_equal(arm2.inertia_factors[name][1], f_inertia)
    assert PANDA_REAL.real_proxy.mass_seed == 2019


def test_latency_delays_the_torque_by_two_substeps_and_noise_is_off_when_zeroed():
    arm, root = free_space_model("panda_real")
    physics = mjcf.Physics.from_mjcf_model(root)
    arm.set_home(physics)
    ctrl = RealProxyController(physics, arm, "joint_torque")
    ctrl.torque_noise_std = np.zeros(7)
    ctrl.encoder_noise_std = ctrl.velocity_noise_std = 0.0
    ctrl.reset()
    assert ctrl.latency_substeps == 2  # 4 ms at 2 ms physics steps
    commanded, applied = [], []
    action = np.zeros(ctrl.space.dim)
    action[0] = 0.5  # a torque step on joint 1
    plan = lambda state: ctrl.space.plan(action, state)  # noqa: E731
    for k in range(8):
        ctrl.substep(k, plan)
        commanded.append(ctrl.last_commanded_torque.copy())
        applied.append(physics.data.ctrl.copy())
    commanded, applied = np.array(commanded), np.array(applied)
    for k in range(2, 8):
        np.testing.assert_array_equal(applied[k], np.clip(commanded[k - 2], -ctrl.motor_limits,
                                                          ctrl.motor_limits))
    assert not np.allclose(applied[0], commanded[0])  # the step is not applied at once
    # with the torque noise on, the applied torque departs from the delayed command
    ctrl.torque_noise_std = np.asarray(PANDA_REAL.real_proxy.torque_noise_std)
    ctrl.substep(0, plan)
    noise = physics.data.ctrl - np.clip(commanded[-2], -ctrl.motor_limits, ctrl.motor_limits)
    assert 0 < np.abs(noise).max() < 1.0


def test_panda_is_untouched_by_the_proxy():
    env = make("wiping", robot="panda", observation="lowdim", seed=0)
    assert type(env.task.controller).__name__ == "ArmController"
    assert "safety_stops" not in env.task.meters.summary()
    env.close()


def test_safety_stop_fires_above_40_newtons():
    # the scripted pressing reference peaks at ~47 N on panda_real (75 N on the Panda)
    env = make("wiping", robot="panda_real", observation="lowdim", seed=0)
    ts = env.reset()
    while not ts.last():
        ts = env.step(scripted_policy(env, press_depth=0.03, stiffness_z=400.0))
    m = env.task.meters
    forces = m.forces
    first = int(np.flatnonzero(forces > 40.0)[0])
    assert m.safety_stops == 1 and ts.discount == 0.0
    assert forces[:first].max() <= 40.0
    assert m.steps == first // 25 + 1  # the episode ended at the end of that control step
    assert env.task.controller.stopped
    # a gentle press never reaches 40 N: no stop
    env2 = make("wiping", robot="panda_real", observation="lowdim", seed=0, time_limit=2.0)
    ts = env2.reset()
    while not ts.last():
        ts = env2.step(scripted_policy(env2, press_depth=0.004, stiffness_z=100.0))
    assert env2.task.meters.safety_stops == 0 and env2.task.meters.force_max <= 40.0
    env.close()
    env2.close()


def test_a_windowed_stop_reads_the_moving_average_of_the_force(tiny_policy):
    """With a 50 ms window (25 samples of 2 ms) one 500 N sample averages to 20 N: no stop;
    41 N held for 25 samples averages to 41 N: a stop at the 25th. The default window (one
    sample) stops on the first sample above 40 N, as every run so far did; the scripted press
    of the test above, whose samples cross 40 N briefly, does not stop under the window."""
    env = make("wiping", robot="panda_real", observation="lowdim", seed=0)
    built = env.task.controller
    env.task.set_safety_stop_window(0.05)  # before the first reset, as protocol() sets it
    env.reset()
    assert env.task.controller is not built  # composer compiled the physics again: a new one,
    assert env.task.controller.safety_stop_window == 0.05  # which keeps the window
    env.task.set_safety_stop_window(0.002)
    ctrl = env.task.controller
    assert ctrl.has_safety_stop
    assert ctrl.safety_stop_window == PANDA_REAL.real_proxy.safety_stop_window == 0.002
    ctrl.safety_stop_window = 0.05
    for f in [0.0] * 10 + [500.0] + [0.0] * 30:
        assert not ctrl.safety_check(f)
    assert not ctrl.stopped
    for k in range(24):
        assert not ctrl.safety_check(41.0)
    assert ctrl.safety_check(41.0) and ctrl.stopped
    # the same press as above, through the whole step path
    ctrl.safety_stop_window = 0.05
    ts = env.reset()
    while not ts.last():
        ts = env.step(scripted_policy(env, press_depth=0.03, stiffness_z=400.0))
    forces = env.task.meters.forces
    window_mean = np.convolve(forces, np.ones(25) / 25)[:len(forces)]
    stopped = env.task.meters.safety_stops == 1
    assert stopped == bool((window_mean > 40.0).any())
    if stopped:  # the episode ended in the control step of the first mean above 40 N
        first = int(np.flatnonzero(window_mean > 40.0)[0])
        assert env.task.meters.steps == first // 25 + 1
    env.close()
    from vicesbook.experiments.sim_to_real import protocol
    with pytest.raises(ValueError, match="needs the sim-to-real proxy"):
        protocol(tiny_policy, trials=1, robot="panda", stop_window=0.05, time_limit=0.1)


def test_image_pipeline_composite():
    env = make("wiping", robot="panda_real", image_pipeline="real_proxy", seed=3,
               start_noise=0.0, start_offset=(0.0, 0.0), table_drop=0.07, table_friction=0.5)
    ts = env.reset()
    task = env.task
    parts = task.last_pipeline
    real, mask, clean, composite = (parts[k] for k in ("real", "mask", "clean", "composite"))
    np.testing.assert_array_equal(ts.observation["image"], composite)
    assert composite.dtype == np.uint8 and composite.shape == (48, 48, 3)
    # outside the segmented stain the composite is the clean render, inside it the stain colour
    np.testing.assert_array_equal(composite[~mask], clean[~mask])
    assert np.all(composite[mask] == STAIN_PIXEL)
    np.testing.assert_array_equal(mask, segment_stain(real))
    # the clean render has no stain; the simulator's own image shows it where the mask does
    sim = task.render_agent_image(env.physics)
    truth = np.abs(sim.astype(int) - clean.astype(int)).sum(-1) > 30
    assert segment_stain(clean).sum() == 0 and truth.sum() > 20
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert 0.3 < iou < 0.95  # the moved camera misregisters the stain by a pixel or so
    assert not np.array_equal(real, sim)  # other lighting, colours, camera and noise
    env.close()


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    from vicesbook.experiments.train import train
    out = tmp_path_factory.mktemp("s2r") / "run"
    train("wiping", steps=32, out=out, workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 16, "minibatches": 1, "epochs": 1})
    return out / "checkpoint.pt"


def test_protocol_runs_ten_trials(tiny_policy):
    from vicesbook.experiments.sim_to_real import protocol
    result = protocol(tiny_policy, trials=10, seed=0, time_limit=0.5)
    table = result.trials
    assert len(table) == 10 and list(table["seed"]) == list(range(10))
    assert {"wiped_fraction", "success", "safety_stop", "steps", "force_max",
            "force_mean_contact", "safety_stops"} <= set(table.columns)
    assert table["success"].dtype == bool
    assert result.successes == int((table["wiped_fraction"] > 0.75).sum())
    assert result.safety_stops == int(table["safety_stop"].sum())
    assert len(result.traces) == len(result.forces) == 10
    for i, trace in enumerate(result.traces):
        assert {"time", "height", "force_x", "force_y", "force_z"} <= set(trace.columns)
        assert len(trace) == table["steps"].iloc[i] and len(result.forces[i]) == 25 * len(trace)
    # the same start every trial: the first step's pad height is the same (one table)
    heights = [tr["height"].iloc[0] for tr in result.traces]
    assert np.ptp(heights) < 2e-3
    assert result.settings["robot"] == "panda_real"
    assert "/10 trials" in result.summary()


def test_claim_11s_study_runs_both_registered_stop_rules_on_the_best_run(tiny_policy, tmp_path):
    """``campaign sim-to-real``: the plan's stop rules on the finished wiping vices run that
    wiped the most in its Panda evaluation, written with the plan digest; the findings line
    reads the primary rule against the plan's threshold."""
    import shutil

    import pandas as pd

    from vicesbook.campaign.plan import load_plan, plan_path
    from vicesbook.campaign.sim_to_real import best_wiping_run, stop_rule_lines, stop_rule_study

    plan = load_plan(plan_path(), root=tmp_path)
    spec = plan.data["tranche2"]["sim_to_real"]
    assert [r["name"] for r in spec["stop_rules"]] == ["sample", "filtered"]
    plan.data["tranche2"]["sim_to_real"] = {**spec, "trials": 2}
    for seed, wiped in ((0, 0.2), (1, 0.9)):  # seed 1 evaluated best: it is the one chosen
        run = plan.runs_dir / "phase1" / "wiping" / "vices" / f"s{seed}"
        run.mkdir(parents=True)
        shutil.copy(tiny_policy, run / "checkpoint.pt")
        (run / "done.json").write_text("{}")
        pd.DataFrame({"success": [wiped] * 3}).to_csv(run / "eval_panda.csv", index=False)
    assert best_wiping_run(plan, "paper_text").name == "s1"
    assert best_wiping_run(plan, "lineage") is None
    table = stop_rule_study(plan, "paper_text", time_limit=0.3)
    assert list(table.groupby("stop_rule", sort=False).size().items()) == [("sample", 2),
                                                                           ("filtered", 2)]
    assert set(table["window_s"]) == {0.002, 0.05} and table["post_hoc"].all()
    written = pd.read_csv(tmp_path / "sim_to_real" / "paper_text.csv")
    assert len(written) == 4 and set(written["plan_digest"]) == {plan.digest}
    lines = stop_rule_lines(plan)
    primary = [ln for ln in lines if "stop rule filtered (50 ms)" in ln]
    assert len(primary) == 1 and "/2 trials" in primary[0] and "post hoc" in primary[0]
    assert lines[-1] == ("- lineage: not run yet: no finished and evaluated wiping vices run "
                         "(lineage_phase1/wiping/vices) to run it on")
    with pytest.raises(ValueError, match="no finished and evaluated wiping vices run"):
        stop_rule_study(plan, "lineage")

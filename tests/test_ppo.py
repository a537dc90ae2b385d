"""PPO: GAE and loss against hand-worked values; learning, determinism, resume, bad input."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from vicesbook.experiments import train as train_module
from vicesbook.experiments.evaluate import evaluate, load_policy
from vicesbook.experiments.rundir import load_checkpoint
from vicesbook.experiments.train import train
from vicesbook.rl.ppo import Policy, PPOConfig, compute_gae, ppo_loss

TOY = {"num_envs": 2, "rollout_steps": 100, "epochs": 4, "minibatches": 4, "lr": 1e-3,
       "norm_reward": False}
WALL_CLOCK = ["charts/fps", "charts/rollout_fps"]


def test_gae_by_hand_truncated_episode():
    r, v = np.array([[1.0], [2.0], [3.0]]), np.array([[0.5], [1.0], [1.5]])
    nv = np.array([[1.0], [1.5], [2.0]])  # V(s_{t+1}); at t = 2 V of the final (truncated) obs
    term, end = np.zeros((3, 1)), np.array([[0.0], [0.0], [1.0]])
    adv, ret = compute_gae(r, v, nv, term, end, gamma=0.9, lam=0.5)
    # delta_2 = 3 + 0.9 * 2.0 - 1.5 = 3.3;  A_2 = 3.3 (bootstrapped: truncation)
    # delta_1 = 2 + 0.9 * 1.5 - 1.0 = 2.35; A_1 = 2.35 + 0.45 * 3.3 = 3.835
    # delta_0 = 1 + 0.9 * 1.0 - 0.5 = 1.4;  A_0 = 1.4 + 0.45 * 3.835 = 3.12575
    np.testing.assert_allclose(adv[:, 0], [3.12575, 3.835, 3.3])
    np.testing.assert_allclose(ret, adv + v)


def test_gae_by_hand_terminated_episode():
    r, v = np.array([[1.0], [2.0], [3.0]]), np.array([[0.5], [1.0], [1.5]])
    nv = np.array([[1.0], [1.5], [2.0]])
    term = end = np.array([[0.0], [0.0], [1.0]])
    adv, _ = compute_gae(r, v, nv, term, end, gamma=0.9, lam=0.5)
    # delta_2 = 3 - 1.5 = 1.5 (no bootstrap); A_1 = 2.35 + 0.45 * 1.5; A_0 = 1.4 + 0.45 A_1
    np.testing.assert_allclose(adv[:, 0], [1.4 + 0.45 * 3.025, 3.025, 1.5])


def test_gae_stops_at_an_episode_boundary():
    r, v = np.array([[1.0], [2.0]]), np.array([[0.5], [1.0]])
    nv = np.array([[0.7], [1.5]])  # 0.7: V of episode 1's final obs, not of episode 2's first
    adv, _ = compute_gae(r, v, nv, np.zeros((2, 1)), np.array([[1.0], [0.0]]), 0.9, 0.5)
    np.testing.assert_allclose(adv[:, 0], [1 + 0.9 * 0.7 - 0.5, 2 + 0.9 * 1.5 - 1.0])


def test_ppo_loss_by_hand():
    new_lp, old_lp = torch.log(torch.tensor([1.5, 0.5])), torch.zeros(2)
    adv = torch.tensor([1.0, -1.0])
    new_v, old_v, returns = torch.tensor([1.0, 2.0]), torch.tensor([3.0, 0.0]), torch.zeros(2)
    ent = torch.ones(2)
    # policy: min(1.5 * 1, 1.2 * 1) = 1.2 ; min(0.5 * -1, 0.8 * -1) = -0.8 -> -(1.2 - 0.8) / 2
    loss, s = ppo_loss(new_lp, old_lp, adv, new_v, old_v, returns, ent, 0.2, None, 0.01, 0.5)
    assert s["losses/policy"] == pytest.approx(-0.2)
    assert s["losses/value"] == pytest.approx(0.5 * (1 + 4) / 2)
    assert loss.item() == pytest.approx(-0.2 + 0.5 * 1.25 - 0.01)
    # value clip 0.5: sample 0's clipped value 3 - 0.5 = 2.5 errs more (6.25 > 1): max is kept
    _, s = ppo_loss(new_lp, old_lp, adv, new_v, old_v, returns, ent, 0.2, 0.5, 0.01, 0.5)
    assert s["losses/value"] == pytest.approx(0.5 * (6.25 + 4) / 2)
    assert s["losses/clip_fraction"] == pytest.approx(1.0)  # both ratios outside [0.8, 1.2]


def _toy(tmp_path, name, steps=20_000, **kw):
    return train("toy", seed=0, steps=steps, out=tmp_path / name, workers=0, ppo_options=TOY,
                 show_progress=False, **kw)


def test_short_training_improves_and_repeats_bit_identically(tmp_path):
    a = _toy(tmp_path, "a")
    first, last = a["episode/return"].iloc[:3].mean(), a["episode/return"].iloc[-3:].mean()
    assert last > first + 5.0  # e.g. -25 -> -6: the point mass is brought to rest at 0
    b = _toy(tmp_path, "b")
    pd.testing.assert_frame_equal(a.drop(columns=WALL_CLOCK), b.drop(columns=WALL_CLOCK))


def test_worker_processes_do_not_change_the_result(tmp_path):
    a = train("toy", steps=2000, out=tmp_path / "w0", workers=0, ppo_options=TOY,
              show_progress=False)
    b = train("toy", steps=2000, out=tmp_path / "w2", workers=2, ppo_options=TOY,
              show_progress=False)
    pd.testing.assert_frame_equal(a.drop(columns=WALL_CLOCK), b.drop(columns=WALL_CLOCK))


def test_the_learner_stepping_a_group_itself_does_not_change_the_result(tmp_path):
    from vicesbook.rl.workers import EnvSpec, VecEnv, default_layout
    assert default_layout(4, cores=2) == (1, True)  # one worker + the learner: 2 processes
    assert default_layout(4, cores=16) == (3, True) and default_layout(4, cores=1) == (0, False)
    a = train("toy", steps=2000, out=tmp_path / "w0", workers=0, ppo_options=TOY,
              show_progress=False)
    b = train("toy", steps=2000, out=tmp_path / "auto", workers=None, ppo_options=TOY,
              show_progress=False)  # this machine's default layout
    pd.testing.assert_frame_equal(a.drop(columns=WALL_CLOCK), b.drop(columns=WALL_CLOCK))
    with pytest.raises(ValueError, match="learner_steps needs 1 <= workers < num_envs"):
        VecEnv(EnvSpec("toy"), 2, workers=2, learner_steps=True)
    # uneven groups (5 environments over 2 workers and the learner: 2, 2, 1), step by step
    envs = [VecEnv(EnvSpec("toy"), 5, workers=0),
            VecEnv(EnvSpec("toy"), 5, workers=2, learner_steps=True)]
    outs = [e.reset(list(range(5)))[0] for e in envs]
    np.testing.assert_array_equal(*outs)
    rng = np.random.default_rng(0)
    for _ in range(120):  # past the toy's episode ends (auto-reset)
        action = rng.uniform(-1, 1, (5, envs[0].act_dim))
        a, b = (e.step(action) for e in envs)
        for x, y in zip(a[:7], b[:7]):  # observations, images, rewards, ends, final obs
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert a[7] == b[7]  # the finished episodes' summaries
    for e in envs:
        e.close()
    # environments that render keep the learner's process free of GL state by default
    from vicesbook.rl.workers import spec_renders
    assert spec_renders(EnvSpec("wiping")) and not spec_renders(EnvSpec("wiping", options={
        "observation": "lowdim"})) and not spec_renders(EnvSpec("door"))
    assert default_layout(4, cores=2, renders=True) == (2, False)


def test_tables_and_checkpoints_with_the_old_force_mean_column_read_under_todays_name(tmp_path):
    """``episode/force_mean`` (the mean over every substep) is logged as
    ``episode/force_mean_all`` now: an old table, and the rows of an old checkpoint that a resume
    continues, read with the new name and the same numbers, in the same column order."""
    from vicesbook.experiments.rundir import read_metrics, upgrade_checkpoint
    from vicesbook.rl.ppo import EPISODE_KEYS

    assert "force_mean_all" in EPISODE_KEYS and "force_mean" not in EPISODE_KEYS
    old = pd.DataFrame({"env_steps": [1, 2], "episode/force_mean": [0.5, 1.5],
                        "episode/force_mean_contact": [5.0, 6.0]})
    old.to_csv(tmp_path / "old.csv", index=False)
    table = read_metrics(tmp_path / "old.csv")
    assert list(table.columns) == ["env_steps", "episode/force_mean_all",
                                   "episode/force_mean_contact"]
    assert list(table["episode/force_mean_all"]) == [0.5, 1.5]
    mixed = pd.DataFrame({"episode/force_mean": [0.5, np.nan],
                          "episode/force_mean_all": [np.nan, 1.5]})
    mixed.to_csv(tmp_path / "mixed.csv", index=False)
    assert list(read_metrics(tmp_path / "mixed.csv").columns) == ["episode/force_mean_all"]
    assert list(read_metrics(tmp_path / "mixed.csv")["episode/force_mean_all"]) == [0.5, 1.5]
    ckpt = {"env_spec": {"task": "door", "options": {}},
            "rows": [{"env_steps": 1, "episode/force_mean": 0.5, "episode/force_max": 9.0}]}
    assert list(upgrade_checkpoint(ckpt)["rows"][0].items()) == [
        ("env_steps", 1), ("episode/force_mean_all", 0.5), ("episode/force_max", 9.0)]


def test_an_old_wiping_checkpoint_keeps_the_force_penalty_it_was_trained_with():
    from vicesbook.experiments.rundir import upgrade_checkpoint
    old = {"env_spec": {"task": "wiping", "options": {"observation": "image"}}}
    assert upgrade_checkpoint(old)["env_spec"]["options"] == {"observation": "image",
                                                              "force_penalty": "excess"}
    new = {"env_spec": {"task": "wiping", "options": {"force_penalty": "lineage"}}}
    assert upgrade_checkpoint(new)["env_spec"]["options"] == {"force_penalty": "lineage"}
    door = {"env_spec": {"task": "door", "options": {}}}
    assert upgrade_checkpoint(door)["env_spec"]["options"] == {}
    # written by today's code (format 2), or naming task settings (which came after the
    # option): the options are what they say, today's defaults filling in the rest
    today = {"format": 2, "env_spec": {"task": "wiping", "options": {"observation": "image"}}}
    assert upgrade_checkpoint(today)["env_spec"]["options"] == {"observation": "image"}
    preset = {"env_spec": {"task": "wiping", "options": {"settings": "lineage"}}}
    assert upgrade_checkpoint(preset)["env_spec"]["options"] == {"settings": "lineage"}
    ckpt = ("data/campaign/superseded/phase1/wiping/vices/s0_force_excess/checkpoint.pt")
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / ckpt
    assert load_policy(path).env_spec["options"]["force_penalty"] == "excess"


@pytest.mark.parametrize("options", [{"settings": "lineage", "observation": "image"},
                                     {"observation": "image"}], ids=["lineage", "paper_text"])
def test_a_wiping_run_without_a_force_penalty_option_resumes_and_loads_as_trained(tmp_path,
                                                                                   options):
    """A wiping run that leaves ``force_penalty`` to its settings (lineage: the option is not
    allowed) or to today's default (paper_text: ``lineage``) is resumed, and evaluated, with the
    options it was trained with: LEGACY_TASK_DEFAULTS' ``excess`` is for checkpoints written
    before the option existed (the lineage wiping proof failed on resume when it was applied to
    its own checkpoint)."""
    from vicesbook.experiments.rundir import CHECKPOINT_FORMAT

    ppo = {"num_envs": 1, "rollout_steps": 8, "epochs": 1, "minibatches": 1}
    kw = dict(task_options=options, ppo_options=ppo, workers=0, show_progress=False, seed=0,
              steps=16)
    part = train("wiping", out=tmp_path / "w", stop_after_iterations=1, **kw)
    assert len(part) == 1 and not (tmp_path / "w" / "done.json").exists()
    ckpt = load_checkpoint(tmp_path / "w" / "checkpoint.pt")
    assert ckpt["format"] == CHECKPOINT_FORMAT
    assert ckpt["env_spec"]["options"] == {**options, "profile": "paper"}
    resumed = train("wiping", out=tmp_path / "w", resume=True, **kw)
    assert len(resumed) == 2 and (tmp_path / "w" / "done.json").exists()
    policy = load_policy(tmp_path / "w" / "checkpoint.pt")
    assert policy.env_spec["options"] == {**options, "profile": "paper"}
    assert "force_penalty" not in policy.env_spec["options"]


def test_resume_reproduces_the_uninterrupted_table(tmp_path):
    full = _toy(tmp_path, "full", steps=3000)
    part = _toy(tmp_path, "part", steps=3000, stop_after_iterations=6)
    assert len(part) == 6 and not (tmp_path / "part" / "done.json").exists()
    resumed = _toy(tmp_path, "part", steps=3000, resume=True)
    assert (tmp_path / "part" / "done.json").exists()
    pd.testing.assert_frame_equal(full.drop(columns=WALL_CLOCK), resumed.drop(columns=WALL_CLOCK))
    on_disk = pd.read_csv(tmp_path / "part" / "metrics.csv")
    assert len(on_disk) == len(full)


def test_a_run_resumed_on_newer_code_keeps_each_iterations_code_version(tmp_path,
                                                                         monkeypatch):
    from vicesbook.campaign.tables import _row_versions

    monkeypatch.setattr(train_module, "code_version", lambda: "aaaa")
    _toy(tmp_path, "v", steps=3000, stop_after_iterations=6)
    monkeypatch.setattr(train_module, "code_version", lambda: "bbbb")
    _toy(tmp_path, "v", steps=3000, resume=True)
    table = pd.read_csv(tmp_path / "v" / "metrics.csv")
    assert table["code_version"].tolist() == ["aaaa"] * 6 + ["bbbb"] * 9
    assert json.loads((tmp_path / "v" / "config.json").read_text())["code_version"] == "bbbb"
    assert _row_versions(table) == "aaaa:6 bbbb:9"
    # rows written before rows carried a version
    assert _row_versions(table.drop(columns="code_version")) == "unrecorded:15"
    table.loc[:9, "code_version"] = None
    assert _row_versions(table) == "unrecorded:10 bbbb:5"


def test_a_checkpoint_killed_mid_write_is_never_loaded(tmp_path, monkeypatch):
    _toy(tmp_path, "k", steps=3000, stop_after_iterations=2)
    good = load_checkpoint(tmp_path / "k" / "checkpoint.pt")

    def dying_save(obj, f):  # writes half a checkpoint, then the process "dies"
        f.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        _toy(tmp_path, "k", steps=3000, resume=True)
    monkeypatch.undo()
    after = load_checkpoint(tmp_path / "k" / "checkpoint.pt")  # still the last good one
    assert after["learner"]["iteration_done"] == good["learner"]["iteration_done"] == 2
    resumed = _toy(tmp_path, "k", steps=3000, resume=True)
    assert len(resumed) == 15
    (tmp_path / "k" / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a readable vicesbook checkpoint"):
        load_checkpoint(tmp_path / "k" / "checkpoint.pt")


def test_bad_input_names_the_valid_choices(tmp_path):
    with pytest.raises(ValueError, match="unknown task 'dor'"):
        train("dor", out=tmp_path / "x", show_progress=False)
    with pytest.raises(ValueError, match="unknown action space 'vice'; choose one of"):
        train("door", action_space="vice", out=tmp_path / "x", show_progress=False)
    with pytest.raises(ValueError, match="unknown robot 'ur5'; choose one of panda, sawyer"):
        train("door", robot="ur5", out=tmp_path / "x", show_progress=False)
    with pytest.raises(ValueError, match="steps must be a positive"):
        train("toy", steps=-5, out=tmp_path / "x", show_progress=False)
    with pytest.raises(ValueError, match="unknown PPO option"):
        train("toy", steps=100, out=tmp_path / "x", ppo_options={"lrr": 1.0}, show_progress=False)


def test_checkpoint_from_another_action_space_is_refused(tmp_path):
    out = tmp_path / "pf"
    train("path_following", action_space="ee_medium", steps=400, out=out, workers=0,
          ppo_options={"num_envs": 1, "rollout_steps": 200, "minibatches": 2, "epochs": 1},
          show_progress=False)
    with pytest.raises(ValueError, match="action_space='ee_medium'.*action_space='vices'"):
        train("path_following", action_space="vices", steps=400, out=out, resume=True,
              workers=0, ppo_options={"num_envs": 1, "rollout_steps": 200}, show_progress=False)
    with pytest.raises(ValueError, match="trained in action space 'ee_medium'.*'vices'"):
        evaluate(out / "checkpoint.pt", action_space="vices", episodes=1)
    # zero-shot on the other robot: runs, and reports the paper's metrics
    table = evaluate(out / "checkpoint.pt", robot="sawyer", episodes=1)
    assert table["robot"].iloc[0] == "sawyer" and table["trained_on"].iloc[0] == "panda"
    assert {"success", "energy", "force_mean_all", "force_mean_contact",
            "joint_limit_hits"} <= set(table.columns)
    assert np.isfinite(table["energy"].iloc[0]) and table["energy"].iloc[0] > 0
    assert load_policy(out / "checkpoint.pt").env_spec["action_space"] == "ee_medium"


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="num_envs must be >= 1"):
        PPOConfig(num_envs=0)


def test_command_line_reports_bad_input_and_trains(tmp_path):
    import subprocess
    import sys

    bad = subprocess.run([sys.executable, "-m", "vicesbook", "train", "--task", "door",
                          "--action-space", "vice", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert "invalid choice: 'vice'" in bad.stderr and "joint_torque" in bad.stderr
    ok = subprocess.run([sys.executable, "-m", "vicesbook", "train", "--task", "toy", "--steps",
                         "400", "--workers", "0", "--out", str(tmp_path / "t"), "--ppo",
                         '{"num_envs": 2, "rollout_steps": 100, "minibatches": 2}'],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "trained 400 steps" in ok.stdout
    again = subprocess.run([sys.executable, "-m", "vicesbook", "train", "--task", "toy",
                            "--steps", "400", "--out", str(tmp_path / "t")],
                           capture_output=True, text=True)
    assert again.returncode == 2 and "--resume" in again.stderr
    config_before = (tmp_path / "t" / "config.json").read_text()
    longer = subprocess.run([sys.executable, "-m", "vicesbook", "train", "--task", "toy",
                             "--steps", "800", "--workers", "0", "--resume", "--out",
                             str(tmp_path / "t"), "--ppo",
                             '{"num_envs": 2, "rollout_steps": 100, "minibatches": 2}'],
                            capture_output=True, text=True)
    assert longer.returncode == 2 and "--extend" in longer.stderr and "400" in longer.stderr
    assert (tmp_path / "t" / "config.json").read_text() == config_before  # untouched
    for args, message in ((["--workers", "-1"], "must be >= 0"), (["--seed", "-1"], "must be >= 0"),
                          (["--task-options", '{"bogus": 1}'],
                           "unknown option(s) bogus for task 'door'; valid options: time_limit")):
        out = tmp_path / "never"
        bad = subprocess.run([sys.executable, "-m", "vicesbook", "train", "--task", "door",
                              "--out", str(out), *args], capture_output=True, text=True)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
        assert not out.exists()  # nothing written before the input was validated


# -- unbiased episode statistics ---------------------------------------------------------------
EARLY_PPO = {"rollout_steps": 600, "epochs": 1, "minibatches": 1, "hidden": (4,),
             "norm_reward": False}


def _early_end_learner(num_envs, pattern, iterations):
    from vicesbook.rl.ppo import PPO
    from vicesbook.rl.workers import EnvSpec, VecEnv

    cfg = PPOConfig.from_dict({**EARLY_PPO, "num_envs": num_envs,
                               "total_steps": 600 * num_envs * iterations})
    env = VecEnv(EnvSpec("toy_early_end", options={"pattern": pattern}), num_envs, workers=0)
    return PPO(cfg, env, env.episode_steps), env


def test_episode_statistics_are_unbiased_by_construction():
    # 10 environments, early endings on a fixed cycle: exactly 30 % of the episodes at every
    # episode index end at step 60 with success 0, so the true success is exactly 0.700
    learner, env = _early_end_learner(10, "cyclic", 2)
    assert env.episode_steps == 300
    for _ in range(2):
        row = learner.iteration()
        assert row["charts/episodes"] == 20  # 600 // 300 = 2 per environment
        assert row["charts/episodes_finished"] > 20  # short episodes let more finish
        assert row["episode/success"] == pytest.approx(0.700, abs=1e-12)


def test_episode_statistics_match_the_true_success_where_logging_all_is_biased():
    from vicesbook.rl.ppo import unbiased_episodes

    # the case, random: 300-step episodes, 30 % end at step 60 with success 0
    learner, _ = _early_end_learner(100, "random", 8)
    logged, everything = [], []
    for _ in range(8):
        data, per_env = learner.collect()
        everything += [e["success"] for eps in per_env for e in eps]
        logged += [e["success"] for e in unbiased_episodes(per_env, 600, 300)]
        learner.iteration_done += 1
    logged, everything = np.array(logged), np.array(everything)
    se = np.sqrt(0.21 / logged.size)  # 1600 episodes: 0.0115
    assert logged.size == 1600
    assert abs(logged.mean() - 0.700) < 3 * se
    # what was logged before: every finished episode over-counts the short ones (~0.665)
    assert everything.mean() < 0.685
    assert abs(everything.mean() - 0.665) < 3 * np.sqrt(0.22 / everything.size)


def test_iteration_row_carries_the_new_meters_when_present_and_nan_when_absent():
    from vicesbook.rl.ppo import episode_statistics

    row = episode_statistics([{"return": 1.0, "force_mean_contact": 20.0, "force_p95": 30.0,
                               "contact_fraction": 0.5, "energy_above_gravity": 3.0,
                               "diverged": True}, {"return": 3.0, "diverged": False}])
    assert row["episode/return"] == 2.0 and row["episode/force_mean_contact"] == 20.0
    assert row["episode/diverged"] == 0.5 and row["episode/contact_fraction"] == 0.5
    assert np.isnan(row["episode/success"])


def test_profile_goes_into_the_task_options_and_the_config(tmp_path):
    import json

    train("toy", steps=200, out=tmp_path / "p", workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 100, "minibatches": 2, "epochs": 1})
    cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert cfg["env_spec"]["options"]["profile"] == "paper"  # the default, recorded explicitly
    train("toy", steps=200, out=tmp_path / "v", workers=0, show_progress=False,
          profile="vicesbook",
          ppo_options={"num_envs": 1, "rollout_steps": 100, "minibatches": 2, "epochs": 1})
    cfg = json.loads((tmp_path / "v" / "config.json").read_text())
    assert cfg["env_spec"]["options"]["profile"] == "vicesbook"
    with pytest.raises(ValueError, match="unknown profile 'papr'"):
        train("toy", steps=200, out=tmp_path / "x", profile="papr", show_progress=False)
    with pytest.raises(ValueError, match="contradicts"):
        train("toy", steps=200, out=tmp_path / "x", profile="paper",
              task_options={"profile": "vicesbook"}, show_progress=False)


def test_a_deadline_stops_between_iterations_with_a_whole_checkpoint(tmp_path):
    import time

    opts = {"num_envs": 1, "rollout_steps": 100, "minibatches": 2, "epochs": 1}
    start = time.time()
    part = train("toy", steps=100_000, out=tmp_path / "d", workers=0, show_progress=False,
                 ppo_options=opts, deadline=start + 3.0)
    assert time.time() < start + 3.0  # returned before the deadline
    assert 0 < len(part) < 1000 and not (tmp_path / "d" / "done.json").exists()
    assert load_checkpoint(tmp_path / "d" / "checkpoint.pt")["learner"]["iteration_done"] \
        == len(part)
    # an iteration that cannot fit is not started at all
    none = train("toy", steps=100_000, out=tmp_path / "d", workers=0, show_progress=False,
                 ppo_options=opts, resume=True, deadline=time.time() + 1e-3)
    assert len(none) == len(part)


def test_branch_continues_a_checkpoint_with_new_task_options(tmp_path):
    from vicesbook.experiments.train import branch

    opts = {"num_envs": 1, "rollout_steps": 100, "minibatches": 2, "epochs": 1}
    train("toy", steps=400, out=tmp_path / "a", workers=0, show_progress=False, ppo_options=opts)
    branch(tmp_path / "a" / "checkpoint.pt", tmp_path / "b", {"energy_penalty": 0.5}, steps=700)
    more = train("toy", steps=700, out=tmp_path / "b", workers=0, show_progress=False,
                 ppo_options=opts, resume=True, task_options={"energy_penalty": 0.5})
    assert list(more["iteration"]) == [5, 6, 7] and list(more["env_steps"]) == [500, 600, 700]
    ckpt = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert ckpt["env_spec"]["options"] == {"profile": "paper", "energy_penalty": 0.5}
    assert ckpt["branched_from"]["iteration"] == 4
    with pytest.raises(FileExistsError):
        branch(tmp_path / "a" / "checkpoint.pt", tmp_path / "b", {"energy_penalty": 0.5})


def test_gae_ignores_a_non_finite_value_after_a_termination():
    from vicesbook.rl.ppo import compute_gae
    rewards, values = np.array([[1.0], [2.0]]), np.array([[0.5], [0.5]])
    next_values = np.array([[0.5], [np.nan]])  # V' after the terminal step is never used
    term = end = np.array([[0.0], [1.0]])
    adv, ret = compute_gae(rewards, values, next_values, term, end, 0.9, 0.8)
    np.testing.assert_allclose(adv[1], [2.0 - 0.5])
    np.testing.assert_allclose(adv[0], [1.0 + 0.9 * 0.5 - 0.5 + 0.9 * 0.8 * 1.5])


def test_an_uneven_batch_is_split_into_exactly_the_minibatches():
    """Batch 1601 in 16 minibatches: before, a 17th minibatch of 1 sample made everything NaN."""
    from vicesbook.rl.ppo import PPO
    from vicesbook.rl.workers import EnvSpec, VecEnv

    env = VecEnv(EnvSpec("toy"), 1, workers=0)
    cfg = PPOConfig.from_dict({"num_envs": 1, "rollout_steps": 1601, "minibatches": 16,
                               "epochs": 1, "total_steps": 1601})
    learner = PPO(cfg, env, env.episode_steps)
    row = learner.iteration()
    assert all(bool(torch.isfinite(p).all()) for p in learner.agent.parameters())
    losses = [v for k, v in row.items() if k.startswith("losses/")]
    assert losses and np.all(np.isfinite(losses))
    with pytest.raises(ValueError, match="cannot be split into 16 minibatches"):
        PPO(PPOConfig.from_dict({"num_envs": 1, "rollout_steps": 20, "minibatches": 16}), env,
            env.episode_steps)
    env.close()


def test_evaluate_warns_when_every_episode_starts_alike_and_records_portable_paths(tmp_path):
    import warnings

    ppo = {"num_envs": 1, "rollout_steps": 200, "epochs": 1, "minibatches": 2}
    for noise, expect_warning in ((0.0, True), (0.02, False)):
        out = tmp_path / f"noise{noise}"
        train("path_following", "panda", "ee_medium", 0, 200, out, workers=0, ppo_options=ppo,
              task_options={"start_noise": noise}, show_progress=False)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            table = evaluate(out / "checkpoint.pt", episodes=2)
        said = [str(w.message) for w in caught if "same state" in str(w.message)]
        assert bool(said) == expect_warning, said
    assert table["checkpoint"].iloc[0] == str(out / "checkpoint.pt")  # outside the repo: as given
    from vicesbook.experiments.provenance import _ROOT, portable_path
    assert portable_path(_ROOT / "data" / "x.pt") == "data/x.pt"
    # the campaign's layout: code from a fixed worktree, results in another checkout's data/
    other = tmp_path / "main"
    (other / ".git").mkdir(parents=True)
    (other / "vicesbook").mkdir()
    (other / "vicesbook" / "__init__.py").write_text("")
    run = other / "data" / "campaign" / "runs" / "r" / "checkpoint.pt"
    assert portable_path(run) == "data/campaign/runs/r/checkpoint.pt"
    (other / "vicesbook" / "__init__.py").unlink()  # a .git alone is some other repository
    assert portable_path(run) == str(run)


def test_a_checkpoint_of_another_format_gets_a_clear_error(tmp_path):
    out = tmp_path / "t"
    train("toy", steps=200, out=out, workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2})
    ckpt = load_checkpoint(out / "checkpoint.pt")
    del ckpt["obs_dim"]
    with pytest.raises(ValueError, match="checkpoint format differs.*KeyError.*obs_dim"):
        Policy.from_checkpoint(ckpt)


def test_stiffness_rise_on_a_constructed_trace():
    from vicesbook.experiments.evaluate import stiffness_rise
    from vicesbook.tasks.path_following import VIA_OFFSETS

    # via-points: (0, .15, .1) -> (0, .15, -.1) is along z (axis 2), then y (1), then z (2)
    steps = np.arange(60)
    n_hit = np.searchsorted([10, 25, 40, 55], steps, side="right")  # hits at steps 10, 25, 40, 55
    k = np.full((60, 3), 100.0)
    k[11:21, 2] = 200.0   # after hit 1 (step 10): z up by 100
    k[26:36, 1] = 50.0    # after hit 2 (step 25): y down by 50
    k[41:51, 2] = 130.0   # after hit 3 (step 40): z up by 30; the 4th hit has no next point
    trace = pd.DataFrame({"episode": 0, "step": steps, "n_hit": n_hit,
                          **{f"stiffness_{i}": k[:, i] for i in range(3)}})
    assert stiffness_rise(trace, VIA_OFFSETS) == pytest.approx((100 - 50 + 30) / 3)
    assert np.isnan(stiffness_rise(trace.assign(n_hit=0), VIA_OFFSETS))


def test_evaluate_trace_decodes_the_actions_of_a_vices_policy(tmp_path):
    out = tmp_path / "v"
    train("path_following", "panda", "vices", 0, 200, out, workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 200, "epochs": 1, "minibatches": 2})
    table, trace = evaluate(out / "checkpoint.pt", episodes=1, trace=True)
    assert len(trace) == int(table["steps"].iloc[0]) == 200
    k = trace[[f"stiffness_{i}" for i in range(6)]].to_numpy()
    assert np.all((k >= 10.0 - 1e-9) & (k <= 300.0 + 1e-9))  # decoded into VICES's range
    assert {"delta_pos_0", "damping_ratio_5", "ee_pos_2", "n_hit", "reward",
            "force_max"} <= set(trace)
    np.testing.assert_allclose(trace["reward"].sum(), table["return"].iloc[0])
    # each step's peak contact force; the episode's peak is the largest of them
    assert trace["force_max"].max() == pytest.approx(table["force_max"].iloc[0])


@pytest.mark.parametrize("init", [True, False])
def test_the_first_rollout_is_centred_on_its_reset_observations(init):
    from vicesbook.rl.ppo import PPO
    from vicesbook.rl.workers import EnvSpec, VecEnv
    env = VecEnv(EnvSpec("toy"), 4, workers=0)
    learner = PPO(PPOConfig(num_envs=4, rollout_steps=50, minibatches=4, total_steps=400,
                            norm_obs_init=init), env, env.episode_steps)
    seeds = [int(np.random.SeedSequence([0, 0, i]).generate_state(1)[0]) for i in range(4)]
    raw, _ = env.reset(seeds)  # what collect() sees first: the seeds of iteration 0
    data, _ = learner.collect()
    first = data["obs"][0]  # the normalised observations the first step acted on
    expected = (raw - raw.mean(0)) if init else raw  # unit-variance prior either way
    np.testing.assert_allclose(first, expected / np.sqrt(1 + 1e-8), atol=1e-12)
    if init:
        assert np.abs(first.mean(0)).max() < 1e-12 and np.abs(raw.mean(0)).max() > 1e-3
    env.close()


def test_the_bfloat16_encoder_agrees_with_float32_to_its_precision():
    from vicesbook.rl.ppo import Agent
    torch.manual_seed(0)
    a = Agent(13, 7, (64, 64), -0.5, (48, 48, 3), "float32")
    b = Agent(13, 7, (64, 64), -0.5, (48, 48, 3), "bfloat16")
    b.load_state_dict(a.state_dict())
    gen = torch.Generator().manual_seed(1)
    img = torch.randint(0, 256, (8, 48, 48, 3), dtype=torch.uint8, generator=gen)
    fa, fb = a.encoder(img), b.encoder(img)
    assert fb.dtype == torch.float32 and b.encoder.conv[0].weight.dtype == torch.float32
    # bfloat16 keeps 8 bits of mantissa: agreement to ~1 % of the features' scale, not exact
    scale = fa.abs().max()
    assert 0 < (fa - fb).abs().max() < 0.02 * scale
    with pytest.raises(ValueError, match="cnn_precision 'half'.*float32, bfloat16"):
        PPOConfig(cnn_precision="half")


_GRADIENT_STEPS = """
import hashlib, sys, torch
from torch import nn
from vicesbook.rl.ppo import Agent, keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "keep" else None
torch.set_num_threads(1)
torch.manual_seed(0)
agent = Agent(13, 7, (64, 64), -0.5, (48, 48, 3))
opt = torch.optim.Adam(agent.parameters(), lr=3e-4, eps=1e-5)
gen = torch.Generator().manual_seed(0)
for _ in range(3):
    img = torch.randint(0, 256, (375, 48, 48, 3), dtype=torch.uint8, generator=gen)
    mean, _, value = agent(torch.randn(375, 13, generator=gen), img)
    opt.zero_grad()
    (mean.pow(2).mean() + value.pow(2).mean()).backward()
    nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
    opt.step()
digest = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in agent.parameters()))
print(applied, digest.hexdigest())
"""


def test_keeping_freed_memory_leaves_the_gradient_steps_bit_for_bit_the_same():
    """glibc's malloc thresholds change where tensors live, not what is computed: three CNN
    gradient steps on 375 images (activations of 10-23 MB), each setting in a fresh process."""
    import platform
    import subprocess
    import sys
    out = {}
    for mode in ("default", "keep"):
        run = subprocess.run([sys.executable, "-c", _GRADIENT_STEPS, mode], check=True,
                             capture_output=True, text=True)
        out[mode] = run.stdout.split()
    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert out["keep"][0] == str(glibc) and out["default"][0] == "None"
    assert out["keep"][1] == out["default"][1]  # a digest of every parameter's bytes

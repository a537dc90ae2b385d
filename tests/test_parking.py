"""The registered parking diagnostic of lineage path following (vicesbook.campaign.parking): the
hit trade's arithmetic against the task's own reward, the diagnostic's episodes against the
campaign's evaluation of the same starts, and the rule on constructed rows."""

import math

import numpy as np
import pandas as pd
import pytest

from vicesbook.campaign import parking
from vicesbook.campaign.execute import execute_item
from vicesbook.campaign.plan import load_plan, plan_path
from vicesbook.tasks import make
from vicesbook.tasks.path_following import HIT_RADIUS, dense_reward
from vicesbook.tasks.settings import PRESETS

from test_campaign import _plan


def test_the_hit_trade_follows_from_each_preset_s_dense_term():
    lineage = parking.hit_trade("lineage", 0.055)
    # 30 (1 - tanh 0.275) = 21.952 at the parking distance; 30 (1 - tanh 1.0) = 7.152 once the
    # target is the second via-point, 0.2 m on: 14.80 a step, which 100 repays in 6.757 steps
    assert lineage["gap_m"] == pytest.approx(0.2)
    assert lineage["dense_before"] == pytest.approx(30 * (1 - math.tanh(0.275)))
    assert lineage["dense_after"] == pytest.approx(30 * (1 - math.tanh(1.0)))
    # the step that scores pays the bonus in place of its dense term: 30 (1 - tanh 0.25) =
    # 22.652 at the sphere's edge, so 77.348 net, repaid in 5.226 steps
    assert lineage["net_bonus"] == pytest.approx(100 - 30 * (1 - math.tanh(0.25)))
    assert lineage["repaid_in_steps"] == pytest.approx(77.34756 / (21.95186 - 7.15218), rel=1e-5)
    text = parking.hit_trade("paper_text", 0.055)
    # 0.1 / (1 + 1.1) = 0.047619 and 0.1 / (1 + 4) = 0.02: 10 repays 0.027619 a step in 362
    assert text["dense_before"] == pytest.approx(0.1 / 2.1)
    assert text["net_bonus"] == 10.0  # paper_text keeps the dense term on a hit's step
    assert text["repaid_in_steps"] == pytest.approx(10 / (0.1 / 2.1 - 0.02))
    # the function the trade reads is the task's own dense term, step by step
    env = make("path_following", "panda", "ee_medium", seed=0, settings="lineage")
    env.reset()
    for _ in range(3):
        env.step(np.zeros(env.action_spec().shape))
        d = env.task.distance_to_next(env.physics)
        assert env.task.last_reward_terms["dense"] == dense_reward(
            PRESETS["path_following"]["lineage"], d)


@pytest.mark.parametrize("preset", ["lineage", "paper_text"])
def test_the_step_that_scores_pays_what_the_trade_assumes(preset):
    """The scripted reference reaches the first via-point: under lineage that step's reward is
    the bonus alone (no dense term), under paper_text the bonus plus the dense term toward the
    second via-point, as hit_trade's net bonus assumes."""
    from vicesbook.tasks.path_following import scripted_policy
    env = make("path_following", "panda", "ee_medium", seed=0, settings=preset)
    env.reset()
    settings = PRESETS["path_following"][preset]
    for _ in range(40):
        env.step(scripted_policy(env))
        if env.task.n_hit:
            break
    terms = env.task.last_reward_terms
    assert env.task.n_hit == 1 and terms["hit"] == settings.hit_bonus
    if preset == "lineage":
        assert terms["dense"] == 0.0
    else:
        d = env.task.distance_to_next(env.physics)  # to the second via-point now
        assert terms["dense"] == pytest.approx(dense_reward(settings, d)) and d > 0.1


def test_the_diagnostic_replays_the_evaluation_s_episodes_and_the_rule_reads_them(tmp_path):
    plan = _plan(tmp_path, """
[phase1]
tasks = ["path_following"]
action_spaces = ["ee_medium"]
steps = 200
profile = "paper"
[transfer]
robots = ["panda"]
episodes = 2
phases = ["phase1"]
[tranche2.diagnostics.path_parking]
claims = [1, 3]
phase = "phase1"
task = "path_following"
robot = "panda"
exclude_spaces = ["joint_torque"]
formed_on_seeds = [0]
judged_seeds = [1]
episodes = 2
seed = 10000
last_steps = 50
band_m = [0.05, 0.07]
at_least = 0.8
min_runs = 1
prediction = "a test"
""", seeds="[0, 1]")
    for s in (0, 1):
        assert execute_item(plan, f"phase1/path_following/ee_medium/s{s}") == "done"
    assert execute_item(plan, "eval:phase1/path_following/ee_medium/s0:panda") == "done"
    # seed 1 trained but not evaluated: not read yet
    assert parking.run_parking(plan, show_progress=False) == 1
    assert parking.run_parking(plan, show_progress=False) == 0  # resumable: written once
    run = plan.runs_dir / "phase1" / "path_following" / "ee_medium" / "s0"
    episodes = pd.read_csv(parking.parking_path(run))
    evaluation = pd.read_csv(run / "eval_panda.csv")
    # the same starts, the same deterministic policy: the evaluation's episodes exactly
    assert list(episodes["seed"]) == list(evaluation["seed"])
    assert list(episodes["return"]) == pytest.approx(list(evaluation["return"]), abs=1e-9)
    assert list(episodes["n_hit"] / 4) == list(evaluation["success"])
    assert (episodes["d_min_m"] <= episodes["d_park_m"]).all()
    # paper_text checks the swept path: a step that passed no via-point never came within 5 cm
    # at a step's end either
    assert (episodes.loc[episodes["n_hit"] == 0, "d_min_m"] >= HIT_RADIUS).all()
    assert episodes["code_version"].notna().all() and (episodes["last_steps"] == 50).all()

    # campaign run evaluates seed 1 and diagnoses it, before it writes the tables
    from vicesbook.__main__ import main
    assert main(["campaign", "run", "--hours", "0.05", "--plan", str(plan.root / "plan.toml"),
                 "--allow-dirty"]) == 0
    assert parking.parking_path(run.parent / "s1").exists()
    assert parking.run_parking(plan, show_progress=False) == 0
    table = parking.parking_table(plan)
    assert list(table["role"]) == ["formed on", "judged"]
    assert not table.loc[0, "counted"]  # the seed it was formed on never counts
    judged = table.loc[1]
    assert judged["counted"] == bool(judged["failing"])
    lines = parking.report_lines(plan, table)
    assert any(line.startswith("| ee_medium |") for line in lines)
    assert any("Outcome on the judged seeds" in line for line in lines)

    # a tool that reads one task's policies names the task it got and the one it reads
    from vicesbook.experiments import sim_to_real
    with pytest.raises(ValueError, match="cannot run the sim-to-real protocol on .*s0.checkpoint"
                       ".pt: it was trained on 'path_following', and this reads 'wiping'"):
        sim_to_real.protocol(run / "checkpoint.pt", trials=1)


def test_only_judged_failing_diagnosed_runs_of_included_spaces_count_and_the_band_is_half_open():
    spec = {"band_m": [0.05, 0.07], "exclude_spaces": ["joint_torque"]}
    rows = pd.DataFrame([
        # run, space, seed, role, eval success, episodes, n_hit, d_min, d_park, return/step
        ("a", "ee_low", 2, "judged", 0.0, 3, 0, 0.055, 0.05, 21.0),       # the low edge: in
        ("b", "ee_low", 3, "judged", 0.0, 3, 0, 0.06, 0.07, 21.0),        # the high edge: out
        ("c", "joint_torque", 2, "judged", 0.0, 3, 0, 0.06, 0.06, 8.0),   # excluded
        ("d", "vices", 2, "judged", 1.0, 3, 4, 0.0, 0.0, 45.0),           # passed 4/4
        ("e", "ee_high", 0, "formed on", 0.0, 3, 0, 0.06, 0.06, 21.0),    # formed on
        ("f", "ee_high", 4, "judged", 0.25, 0, math.nan, math.nan, math.nan, math.nan),
    ], columns=list(parking.COLUMNS[:10]))
    out = parking.classify(spec, rows).set_index("run")
    assert list(out["in_band"]) == [True, False, True, False, True, False]
    assert list(out["counted"]) == [True, True, False, False, False, False]
    assert parking.parking_outcome({**spec, "at_least": 0.5, "min_runs": 2}, out,
                                   complete=False)[0] == "holds"  # 1 of 2
    empty = parking.classify(spec, rows.iloc[:0])
    assert parking.parking_outcome({**spec, "at_least": 0.8, "min_runs": 5}, empty,
                                   complete=True)[0] == "too few failing runs"


def _rows(*cells):
    return pd.DataFrame([{"counted": c, "in_band": b} for c, b in cells],
                        columns=["counted", "in_band"])


def test_the_parking_rule_counts_only_judged_failing_runs():
    spec = {"band_m": [0.05, 0.07], "at_least": 0.8, "min_runs": 5}
    # 4 of 5 counted runs in the band: 80 %, holds; the uncounted ones do not enter
    table = _rows(*[(True, True)] * 4, (True, False), (False, False), (False, False))
    outcome, text = parking.parking_outcome(spec, table, complete=True)
    assert outcome == "holds" and text.startswith("4 of 5 judged failing runs")
    assert parking.parking_outcome(spec, _rows(*[(True, True)] * 3, *[(True, False)] * 2),
                                   True)[0] == "does not hold"
    outcome, text = parking.parking_outcome(spec, _rows(*[(True, True)] * 4), complete=False)
    assert outcome == "too few failing runs" and text.endswith("not all in")


def test_the_registration_names_seeds_it_was_not_formed_on():
    spec = parking.parking_spec(load_plan(plan_path()))
    assert not set(spec["formed_on_seeds"]) & set(spec["judged_seeds"])
    assert spec["phase"] == "lineage_phase1" and spec["task"] == "path_following"
    assert spec["band_m"][0] == pytest.approx(HIT_RADIUS)

"""The campaign: round-robin order, budgeted runs that stop cleanly and resume exactly, failures
recorded without stopping the others, phase 2 from phase-1 checkpoints, tables, verdicts."""

import json
import math
import time

import numpy as np
import pandas as pd
import pytest

from vicesbook.campaign.execute import execute_item
from vicesbook.campaign.findings import _Data, _task_level, ablation, evaluate_condition, findings
from vicesbook.campaign.plan import load_plan, plan_path, training_items, work_items
from vicesbook.campaign.regenerate import regenerate_tables
from vicesbook.campaign.report import (_report_cell, _report_number, findings_report,
                                       later_sections)
from vicesbook.campaign.rules import gate, gate_spec
from vicesbook.campaign.scheduler import run_campaign
from vicesbook.campaign.status import (format_status, status_summary, status_table,
                                       wall_clock_hours)
from vicesbook.experiments.stats import bootstrap_ci, bootstrap_diff_ci
from vicesbook.experiments.rundir import load_checkpoint
from vicesbook.experiments.train import train

WALL_CLOCK = ["charts/fps", "charts/rollout_fps"]
PPO = 'num_envs = 1\nrollout_steps = 100\nepochs = 1\nminibatches = 2\nnorm_reward = false\n'


def _plan(tmp_path, body: str, seeds="[0, 1]"):
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "plan.toml"
    path.write_text(f"""
name = "test"
runs_dir = "runs"
[defaults]
robot = "panda"
seeds = {seeds}
workers = 0
[ppo]
{PPO}
[estimates]
samples_per_second = {{ toy = 3000, toy_early_end = 3000 }}
startup_seconds = 2
[findings]
min_seeds = 1
bootstrap_samples = 1000
{body}
""")
    return load_plan(path)


def test_round_robin_order_seed_by_seed_with_evaluations_after_each_run():
    plan = load_plan(plan_path())
    items = work_items(plan)
    every = [it for it in items if it.kind != "eval"]
    trains = [it for it in every if it.seed in plan.seeds  # tranche 1: seeds 0-2
              and not it.phase.startswith(("lineage", "sens_"))]
    assert every[:len(trains)] == trains  # tranche 1 first, as it ran
    assert len([t for t in trains if t.phase == "phase1"]) == 72
    assert len([t for t in trains if t.phase == "ablation"]) == 6
    assert len([t for t in trains if t.phase == "phase2"]) == 24
    seeds = [t.seed for t in trains]
    assert seeds == sorted(seeds)  # all of seed 0, then seed 1, then seed 2
    first = [t for t in trains if t.seed == 0]
    assert [t.phase for t in first] == ["phase1"] * 24 + ["ablation"] * 2 + ["phase2"] * 8
    assert {(t.task, t.action_space) for t in first[:24]} == {
        (task, space) for task in plan.data["phase1"]["tasks"]
        for space in plan.data["phase1"]["action_spaces"]}
    k = items.index(first[0])
    assert [(it.kind, it.robot) for it in items[k:k + 3]] == [("train", "panda"),
                                                              ("eval", "panda"),
                                                              ("eval", "sawyer")]
    wiping = next(t for t in first if t.task == "wiping")
    assert wiping.task_options == {"observation": "image", "force_penalty": "lineage",
                                   "force_weight": 0.004}
    assert wiping.profile == "paper"
    abl = next(t for t in first if t.phase == "ablation")
    assert abl.profile == "vicesbook" and abl.action_space == "vices"
    p2 = next(t for t in first if t.phase == "phase2")
    assert p2.kind == "continue" and p2.steps == 1_500_000
    assert p2.task_options["energy_penalty"] == plan.data["phase2"]["energy_penalty"]
    # tranche 2's first arm: paper_text seeds 3-4 of door and path following, round-robin over
    # its seeds, with phase 2 continuing the same seed's phase-1 run
    later = every[len(trains):len(trains) + 48]
    assert [t.seed for t in later] == [3] * 24 + [4] * 24
    assert {(t.phase, t.task) for t in later} == {("phase1", "path_following"),
                                                   ("phase1", "door"),
                                                   ("phase2", "path_following")}
    assert all(t.task_options == {} for t in later if t.phase == "phase1")
    assert len({t.id for t in every}) == len(every)
    # then the lineage arms: door and path following (5 seeds, phase 2), the wiping proof,
    # the other lineage wiping cells, and paper_text wiping seeds 3-4
    lineage = [t for t in every if t.phase.startswith("lineage")]
    state = [t for t in lineage if t.task != "wiping"]
    assert len(state) == 5 * (16 + 8) and {t.seed for t in state} == set(range(5))
    assert all(t.task_options["settings"] == "lineage" for t in lineage)
    wipe = [t for t in lineage if t.task == "wiping"]
    assert wipe[0].id == "lineage_phase1/wiping/vices/s0" and len(wipe) == 40
    assert wipe[0].task_options == {"settings": "lineage", "observation": "image"}
    p2 = next(t for t in state if t.phase == "lineage_phase2")
    assert p2.kind == "continue" and p2.task_options["energy_penalty"] == 7.5
    assert gate_spec(plan, wipe[1])["run"] == "lineage_phase1/wiping/vices/s0"
    assert gate_spec(plan, wipe[0])["run"] == "phase1/wiping/vices/s0"  # tranche 1's
    assert [t.id for t in every[-16:]] == [f"phase1/wiping/{sp}/s{seed}" for seed in (3, 4)
                                           for sp in plan.data["phase1"]["action_spaces"]]


def test_no_data_gives_insufficient_data_for_every_claim(tmp_path):
    plan = load_plan(plan_path(), root=tmp_path)
    claims, values = findings(plan)
    assert list(claims["claim"]) == list(range(1, 11))
    assert set(claims["verdict"]) == {"insufficient data"}
    status = status_table(plan)
    assert set(status["state"]) == {"pending", "blocked", "skipped"}
    skipped = status[status["state"] == "skipped"]  # only joint-space policies on the UR5e
    assert set(skipped["robot"]) == {"ur5e"} and skipped["note"].str.contains("6-joint").all()
    # per phase and task, in plan order (the wiping proof goes first): 8 spaces x 3 seeds, each
    # evaluated on 7 arms but the 4 joint spaces' 3 seeds on the 6-joint UR5e
    summary = status_summary(status).set_index(["phase", "task"])
    assert list(summary.index) == [("phase1", "wiping"), ("phase1", "path_following"),
                                   ("phase1", "door"), ("ablation", "door"),
                                   ("ablation", "wiping"), ("phase2", "path_following"),
                                   ("lineage_phase1", "path_following"),
                                   ("lineage_phase1", "door"),
                                   ("lineage_phase2", "path_following"),
                                   *[(f"sens_door_{g}", "door") for g in (
                                       "start", "reward", "force", "arm_contact",
                                       "limit_margin", "horizon")],
                                   *[(f"sens_path_{g}", "path_following") for g in (
                                       "reward", "horizon", "hit_check")],
                                   ("lineage_phase1", "wiping")]
    # arm C waits for the two presets' verdicts
    sens = status[status["phase"].str.startswith("sens_") & (status["kind"] == "train")]
    assert set(sens["state"]) == {"blocked"} and len(sens) == 9 * 8 * 3
    assert sens["note"].str.contains("waits until 'paper_text, all seeds 0-4' and 'lineage, "
                                     "seeds 0-4' are settled").all()
    # door: tranche 1's 3 seeds and tranche 2's seeds 3-4 (paper_text)
    assert summary.loc[("phase1", "door")].to_dict() == {
        "runs": "0/40", "evaluations": "0/260", "skipped_runs": 0, "skipped_evaluations": 20,
        "in_progress": 0, "failed": 0, "env_steps_M": "0.00/40.00", "hours_at_1_run": "{:.1f}".format(
            status[(status["phase"] == "phase1") & (status["task"] == "door")]["eta_h"].sum())}
    assert summary.loc[("phase2", "path_following"), "runs"] == "0/40"
    assert summary.loc[("phase2", "path_following"), "env_steps_M"] == "0.00/20.00"
    assert summary.loc[("ablation", "wiping"), "evaluations"] == "0/6"


def test_bootstrap_ci_on_constructed_numbers():
    mean, lo, hi, n = bootstrap_ci([0.9, 1.0, 0.95])
    assert (mean, n) == (pytest.approx(0.95), 3)
    # with 3 seeds the 95 % percentile interval spans exactly the smallest to the largest seed
    assert (lo, hi) == (0.9, 1.0)
    assert bootstrap_ci([0.4]) == (0.4, 0.4, 0.4, 1)
    assert np.isnan(bootstrap_ci([])[0]) and bootstrap_ci([float("nan")])[3] == 0
    many = np.random.default_rng(1).normal(10.0, 1.0, 400)
    _, lo, hi, _ = bootstrap_ci(many)
    assert lo < 10.0 < hi and hi - lo == pytest.approx(2 * 1.96 / 20, rel=0.15)


def test_bootstrap_diff_ci_on_constructed_numbers():
    assert bootstrap_diff_ci([2.0], [5.0]) == (3.0, 3.0, 3.0)  # one value a side: a point
    assert bootstrap_diff_ci([2.0, math.nan], [5.0]) == (3.0, 3.0, 3.0)  # NaN dropped
    # the bootstrap means of [0, 1] are 0, 0.5, 1 and of [10, 11] 10, 10.5, 11 (p = 1/4, 1/2,
    # 1/4): the extreme differences 9 and 11 each have p = 1/16 > 2.5 %, so they are the CI
    assert bootstrap_diff_ci([0.0, 1.0], [10.0, 11.0]) == (10.0, 9.0, 11.0)
    # against a constant baseline the interval is the other side's own, shifted
    other = [0.2, 0.5, 0.9, 0.4]
    mean, low, high, _ = bootstrap_ci(other)
    assert bootstrap_diff_ci([1.0, 1.0, 1.0], other) == pytest.approx(
        (mean - 1.0, low - 1.0, high - 1.0), abs=1e-12)
    # swapping the sides negates the difference
    a, b = [0.1, 0.3, 0.2], [0.6, 0.9, 0.7]
    assert bootstrap_diff_ci(b, a)[0] == -bootstrap_diff_ci(a, b)[0]
    # nothing to compare: an empty side, or a run that never reached the level
    for base, other in (([], [1.0]), ([1.0], []), ([1.0, math.inf], [1.0])):
        assert all(math.isnan(x) for x in bootstrap_diff_ci(base, other))


def test_verdict_rules_on_constructed_per_seed_values():
    def summ(values):
        m, lo, hi, n = bootstrap_ci(values)
        return {"mean": m, "ci_low": lo, "ci_high": hi, "n": n}

    s = {"vices": summ([0.97, 1.0, 0.99]), "ee_low": summ([0.2, 0.1, 0.5]),
         "ee_medium": summ([0.99, 0.9, 1.0]), "short": summ([1.0, 1.0])}
    above = {"kind": "above", "statistic": "eval_success", "bound": "ci_low", "value": 0.95}
    assert evaluate_condition({**above, "spaces": ["vices"]}, s, 3)[0] is True
    ok, why = evaluate_condition({**above, "spaces": ["vices", "ee_medium"]}, s, 3)
    assert ok is False and "ee_medium" in why  # one seed at 0.9
    assert evaluate_condition({**above, "spaces": ["short"]}, s, 3)[0] is None  # n = 2 < 3
    assert evaluate_condition({**above, "spaces": ["missing"]}, s, 3)[0] is None
    below = {"kind": "below", "statistic": "eval_success", "bound": "ci_high", "value": 0.95}
    assert evaluate_condition({**below, "spaces": ["ee_low"]}, s, 3)[0] is True
    best = {"kind": "best", "statistic": "eval_success", "direction": "max", "space": "vices",
            "among": ["vices", "ee_low", "ee_medium"]}
    assert evaluate_condition(best, s, 3)[0] is True
    assert evaluate_condition({**best, "space": "ee_medium"}, s, 3)[0] is False
    assert evaluate_condition({**best, "direction": "min", "space": "ee_low"}, s, 3)[0] is True
    assert evaluate_condition({**best, "among": ["vices", "short"]}, s, 3)[0] is None
    # excluded spaces (phase 2: never learned) leave the comparison
    assert evaluate_condition({**best, "space": "ee_medium"}, s, 3, {"vices"})[0] is True
    assert evaluate_condition(best, s, 3, {"vices"}) == (
        False, "vices was skipped in this phase (never learned)")
    # ... and a condition that names one fails, unless it says that it holds then
    ok, why = evaluate_condition({**above, "spaces": ["vices", "ee_low"]}, s, 3, {"ee_low"})
    assert ok is False and why.startswith("ee_low: skipped in this phase (never learned)")
    assert evaluate_condition({**above, "spaces": ["vices", "ee_low"], "if_skipped": "holds"},
                              s, 3, {"ee_low"}) == (True, "")
    with pytest.raises(ValueError, match="if_skipped = 'maybe'; choose one of fails, holds"):
        evaluate_condition({**above, "spaces": ["vices"], "if_skipped": "maybe"}, s, 3)
    # a summary may need fewer seeds (phase 2: seeds that never learned have no value)
    assert evaluate_condition({**above, "spaces": ["short"]},
                              {"short": {**s["short"], "required": 2}}, 3)[0] is True
    # insufficient data goes first, even where another space already fails
    ok, why = evaluate_condition({**above, "spaces": ["ee_medium", "short"]}, s, 3)
    assert ok is None and why == "short: n=2 < 3"
    # the reasons name every space short of seeds, or every space that fails, in rule order
    s["single"] = summ([0.5])
    assert evaluate_condition({**above, "spaces": ["single", "vices", "short"]}, s, 3) == (
        None, "single: n=1 < 3; short: n=2 < 3")
    assert evaluate_condition({**best, "among": ["missing", "vices", "short"]}, s, 3) == (
        None, "missing: n=0 < 3; short: n=2 < 3")
    ok, why = evaluate_condition({**above, "spaces": ["ee_low", "vices", "ee_medium"]}, s, 3)
    assert ok is False and why == (f"ee_low: eval_success ci_low {s['ee_low']['ci_low']:.4g} "
                                   f"< 0.95; ee_medium: eval_success ci_low "
                                   f"{s['ee_medium']['ci_low']:.4g} < 0.95")


TOY_BODY = """
[phase1]
tasks = ["toy"]
action_spaces = ["vices"]
steps = {steps}
profile = "paper"
[transfer]
robots = ["panda"]
episodes = 2
phases = ["phase1"]
"""


def test_budgeted_run_stops_cleanly_and_a_second_run_finishes_it_exactly(tmp_path, capsys):
    steps = 60_000  # 600 iterations of 100 steps: more than the first budget allows
    plan = _plan(tmp_path / "a", TOY_BODY.format(steps=steps), seeds="[0]")
    start = time.time()
    # 20 s: on a loaded machine the item's process alone takes ~6 s to import what it needs
    run_campaign(hours=20 / 3600, plan=plan, verbose=False)
    # the budget, plus starting the item (slower on a loaded machine); that it stopped early
    # is the metrics' length below
    assert time.time() - start < 20 + 30
    assert not (plan.root / "tables.json").exists()  # it runs items only: no tables
    run_dir = plan.runs_dir / "phase1" / "toy" / "vices" / "s0"
    assert not (run_dir / "done.json").exists() and (run_dir / "checkpoint.pt").exists()
    assert not list(run_dir.glob("*.tmp"))  # nothing half-written
    part = pd.read_csv(run_dir / "metrics.csv")
    assert 0 < len(part) < 600
    assert load_checkpoint(run_dir / "checkpoint.pt")["learner"]["iteration_done"] == len(part)
    assert status_table(plan).set_index("item").loc["phase1/toy/vices/s0", "state"] == "partial"
    capsys.readouterr()
    run_campaign(hours=0.1, plan=plan)  # verbose: what starts and ends, and a bar of env steps
    assert (run_dir / "done.json").exists() and (run_dir / "eval_panda.csv").exists()
    out, err = capsys.readouterr()
    assert out.splitlines() == ["start phase1/toy/vices/s0", "done     phase1/toy/vices/s0",
                                "start eval:phase1/toy/vices/s0:panda",
                                "done     eval:phase1/toy/vices/s0:panda"]
    bar = err.replace("\r", "\n")
    assert "campaign env steps:" in bar  # from where the first run stopped, to the end
    assert f" {100 * len(part)}/{steps} " in bar and f" {steps}/{steps} " in bar
    regenerate_tables(plan)
    resumed = pd.read_csv(run_dir / "metrics.csv")
    full = train("toy", steps=steps, out=tmp_path / "full", workers=0, show_progress=False,
                 ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1,
                              "minibatches": 2, "norm_reward": False})
    full = pd.read_csv(tmp_path / "full" / "metrics.csv")
    pd.testing.assert_frame_equal(resumed.drop(columns=WALL_CLOCK),
                                  full.drop(columns=WALL_CLOCK))
    curves = pd.read_csv(plan.root / "curves.csv")
    assert len(curves) == 600 and {"code_version", "run"} <= set(curves.columns)
    # the plan digest is the tables' provenance (tables.json), not a column of every row
    assert "plan_digest" not in curves.columns
    assert json.loads((plan.root / "tables.json").read_text())["plan_digest"] == plan.digest


PHASE2_CLAIM = """
[[claims]]
id = 2
task = "toy_early_end"
phase = "phase2"
statement = "toy: phase 2 keeps success"
statistic = "success_change"
unit = "fraction"
rule = "reproduced if ci_low >= 0"
[[claims.conditions]]
kind = "above"
statistic = "success_change"
bound = "ci_low"
value = 0.0
spaces = ["vices"]
"""


def test_a_failing_run_is_recorded_others_complete_phase2_and_tables(tmp_path, monkeypatch):
    plan = _plan(tmp_path, """
[phase1]
tasks = ["toy_early_end", "toy"]
action_spaces = ["vices"]
steps = 400
profile = "paper"
task_options = { toy_early_end = { p_early = 0.0, horizon = 20 }, toy = { bogus = 1 } }
[phase2]
from = "phase1"
tasks = ["toy_early_end"]
action_spaces = ["vices"]
steps = 200
energy_penalty = 0.25
eligible_min_full_episodes = 0.5
[transfer]
robots = ["panda", "sawyer"]
episodes = 2
seed = 10000
phases = ["phase1", "phase2"]
[[claims]]
id = 1
task = "toy_early_end"
phase = "phase1"
statement = "toy: vices succeeds"
statistic = "eval_success"
unit = "fraction"
rule = "reproduced if ci_low >= 0.9"
[[claims.conditions]]
kind = "above"
statistic = "eval_success"
bound = "ci_low"
value = 0.9
spaces = ["vices"]
""" + PHASE2_CLAIM, seeds="[0]")
    status = run_campaign(hours=0.2, plan=plan, verbose=False).set_index("item")
    regenerate_tables(plan)
    assert status.loc["phase1/toy/vices/s0", "state"] == "failed"
    assert "bogus" in status.loc["phase1/toy/vices/s0", "note"]
    failed = json.loads((plan.runs_dir / "phase1/toy/vices/s0/failed.json").read_text())
    assert "bogus" in failed["error"]
    for item in ("phase1/toy_early_end/vices/s0", "phase2/toy_early_end/vices/s0",
                 "eval:phase1/toy_early_end/vices/s0:panda",
                 "eval:phase2/toy_early_end/vices/s0:sawyer"):
        assert status.loc[item, "state"] == "done", item
    assert status.loc["eval:phase1/toy/vices/s0:panda", "state"] == "blocked"
    p2 = load_checkpoint(plan.runs_dir / "phase2/toy_early_end/vices/s0/checkpoint.pt")
    assert p2["env_spec"]["options"]["energy_penalty"] == 0.25
    assert p2["branched_from"]["iteration"] == 4  # 400 steps at a batch of 100
    assert p2["learner"]["iteration_done"] == 6
    runs = pd.read_csv(plan.root / "runs.csv").set_index("run")
    assert runs.loc["phase2/toy_early_end/vices/s0", "env_steps"] == 200
    assert runs.loc["phase1/toy/vices/s0", "state"] == "failed"
    evals = pd.read_csv(plan.root / "evaluations.csv")
    assert len(evals) == 8 and {"phase", "robot", "checkpoint", "code_version"} <= set(evals)
    claims = pd.read_csv(plan.root / "findings.csv").set_index("claim")
    assert claims.loc[1, "verdict"] == "reproduced"  # every episode succeeds (p_early = 0)
    assert claims.loc[2, "verdict"] == "reproduced"
    assert "vices: 1 [1, 1] n=1" in claims.loc[1, "values"]
    report = (plan.root / "findings.md").read_text()
    # every claim has its seeds: the table has no "so far" column
    assert "| 1 | toy_early_end | reproduced | toy: vices succeeds |" in report
    assert "So far" not in report  # every claim has its seeds: nothing provisional
    assert "## Claim 1: reproduced\n\nPaper: toy: vices succeeds\n" in report
    assert "| eval_success, phase1, panda | 1 n=1 |" in report  # one seed: no interval
    # regenerating again from the run directories gives the same tables
    before = {n: pd.read_csv(plan.root / f"{n}.csv") for n in ("runs", "findings")}
    regenerate_tables(plan)
    for name, table in before.items():
        pd.testing.assert_frame_equal(table, pd.read_csv(plan.root / f"{name}.csv"))
    assert (plan.root / "findings.md").read_text() == report
    # ... byte for byte at another code version: only tables.json and findings.md's first
    # lines say which code wrote them (a column of it rewrote every row at every commit)
    tables = ["runs", "curves", "evaluations", "findings", "findings_values", "ablation"]
    csvs = {n: (plan.root / f"{n}.csv").read_bytes() for n in tables}
    monkeypatch.setattr("vicesbook.campaign.tables.code_version", lambda: "0123456789ab")
    regenerate_tables(plan)
    assert {n: (plan.root / f"{n}.csv").read_bytes() for n in tables} == csvs
    assert not any(b"tables_code_version" in text for text in csvs.values())
    provenance = json.loads((plan.root / "tables.json").read_text())
    assert provenance["tables_code_version"] == "0123456789ab"
    assert provenance["plan_digest"] == plan.digest
    assert provenance["rows"] == {f"{n}.csv": len(pd.read_csv(plan.root / f"{n}.csv"))
                                  for n in tables}
    assert provenance["rows"]["evaluations.csv"] == 8
    assert "tables made by code version 0123456789ab" in (plan.root / "findings.md").read_text()
    # the same data under a plan that wants 3 seeds (a bar claim 1 cannot clear): both claims
    # lack seeds, and the rule on the one seed in hand says where each leans
    strict = tmp_path / "strict.toml"
    strict.write_text((tmp_path / "plan.toml").read_text().replace(
        "min_seeds = 1", "min_seeds = 3").replace("value = 0.9", "value = 1.01"))
    claims, _ = findings(load_plan(strict, root=tmp_path))
    claims = claims.set_index("claim")
    assert list(claims["verdict"]) == ["insufficient data"] * 2
    assert list(claims["provisional"]) == ["not reproduced", "reproduced"]
    assert claims.loc[1, "reasons"] == "vices: n=1 < 3"
    assert claims.loc[1, "provisional_reasons"] == "vices: eval_success ci_low 1 < 1.01"
    assert claims.loc[2, "provisional_reasons"] == ""
    report = findings_report(load_plan(strict, root=tmp_path), claims.reset_index(),
                             findings(load_plan(strict, root=tmp_path))[1])
    assert "| 1 | toy_early_end | insufficient data | not reproduced | toy: vices" in report
    claim_1 = report.split("## Claim 2")[0].split("## Claim 1")[1]
    assert ("So far (the seeds in hand, one per space is enough): not reproduced.\n"
            in claim_1)
    assert ("Why: vices: n=1 < 3\n\nWhy, so far: vices: eval_success ci_low 1 < 1.01"
            in claim_1)
    assert "Why, so far" not in report.split("## Claim 2")[1]  # leans reproduced: no reasons
    # a findings table from code older than the provisional verdict claims none
    old = findings_report(load_plan(strict, root=tmp_path),
                          claims.reset_index().drop(columns=["provisional",
                                                             "provisional_reasons"]),
                          findings(load_plan(strict, root=tmp_path))[1])
    assert "| 1 | toy_early_end | insufficient data | - | toy: vices" in old
    assert "So far" not in old and "Why, so far" not in old
    # a second run has nothing left to do but the failed item, which it leaves alone
    again = run_campaign(hours=0.05, plan=plan, verbose=False)
    assert (again["state"] == status.reset_index()["state"]).all()


PHASE2_BODY = """
[phase1]
tasks = ["toy_early_end"]
action_spaces = ["vices"]
steps = 200
profile = "paper"
task_options = {{ toy_early_end = {{ p_early = 0.0, horizon = 20 }} }}
[phase2]
from = "phase1"
tasks = ["toy_early_end"]
action_spaces = ["vices"]
steps = 100
energy_penalty = 0.25
eligible_min_full_episodes = {need}
[transfer]
robots = ["panda"]
episodes = 2
phases = ["phase1", "phase2"]
{claim}[[claims]]
id = 3
task = "toy_early_end"
phase = "phase2"
statement = "toy: vices does not lose success in phase 2"
statistic = "success_change"
unit = "fraction"
rule = "reproduced if ci_low >= 0 (or never learned)"
[[claims.conditions]]
kind = "above"
statistic = "success_change"
bound = "ci_low"
value = 0.0
spaces = ["vices"]
if_skipped = "holds"
"""


def test_phase2_verdicts_count_only_the_seeds_that_learned(tmp_path):

    # seed 0 under a plan whose eligibility no run can meet: its phase 2 is skipped
    first = _plan(tmp_path, PHASE2_BODY.format(need=1.01, claim=PHASE2_CLAIM),
                  seeds="[0]")
    run_campaign(hours=0.1, plan=first, verbose=False)
    assert status_table(first).set_index("item").loc[
        "phase2/toy_early_end/vices/s0", "state"] == "skipped"
    claims = findings(first)[0].set_index("claim")
    # a claim on a space that never learned is not reproduced; one that allows it holds
    assert claims.loc[2, "verdict"] == "not reproduced"
    assert "vices: skipped in this phase (never learned)" in claims.loc[2, "reasons"]
    assert claims.loc[3, "verdict"] == "reproduced"
    assert claims.loc[2, "excluded"] == "vices"
    report = findings_report(first, *findings(first))
    assert ("## Claim 2: not reproduced\n\nPaper: toy: phase 2 keeps success\n\n"
            "Rule: reproduced if ci_low >= 0.\n") in report
    assert "| success_change, phase2, panda | n=0 (seed 0 never learned) |" in report
    assert "Why: vices: skipped in this phase (never learned)" in report
    assert "Why" not in report.split("## Claim 3")[1]  # reproduced: no reasons
    # the same report from the tables as written (CSV: "" reads NaN, a lone seed an integer)
    regenerate_tables(first)
    assert findings_report(first, pd.read_csv(first.root / "findings.csv"),
                           pd.read_csv(first.root / "findings_values.csv")) == report
    # recorded (skipped.json), the skip outlives a change of the eligibility rule
    assert execute_item(first, "phase2/toy_early_end/vices/s0") == "skipped"
    # the plan gains seed 1, and a rule every run meets (every episode succeeds)
    plan = _plan(tmp_path, PHASE2_BODY.format(need=0.5, claim=PHASE2_CLAIM).replace(
        "min_seeds = 1", "min_seeds = 2"), seeds="[0, 1]")
    assert findings(plan)[0].set_index("claim").loc[2, "verdict"] == "insufficient data"
    run_campaign(hours=0.1, plan=plan, verbose=False)
    states = status_table(plan).set_index("item")["state"]
    assert states["phase2/toy_early_end/vices/s0"] == "skipped"
    assert states["eval:phase2/toy_early_end/vices/s1:panda"] == "done"
    claims, values = findings(plan)
    claims = claims.set_index("claim")
    # min_seeds 2 less the one seed that never learned: seed 1 alone gives the verdict
    assert claims.loc[2, "verdict"] == "reproduced"  # success 1 before and after: change 0
    assert claims.loc[2, "values"] == "vices: 0 [0, 0] n=1 (seed 0 never learned)"
    assert claims.loc[2, "excluded"] == ""
    row = values[values["claim"] == 2].iloc[0]
    assert (row["required"], row["skipped_seeds"], row["seeds"]) == (1, "0", "1")


def test_campaign_findings_prints_the_report(tmp_path, capsys):
    from vicesbook.__main__ import main

    plan = load_plan(plan_path(), root=tmp_path)
    assert main(["campaign", "findings", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    claims, values = findings(plan)
    assert out == findings_report(plan, claims, values, ablation(plan),
                                  later_sections(plan, _Data(plan), claims)[0])
    tranche1, tranche2 = out.split("## Tranche 2: the revised rules")
    assert tranche1.count("| insufficient data | insufficient data |") == 10  # and so far too
    # tranche 2: every claim on every column, with no data yet
    assert tranche2.count("| insufficient data |") >= 10
    out = tranche1
    assert out.count("## Claim ") == 10
    # every claim names the spaces its rule reads, each with no seeds yet
    claim_7 = out.split("## Claim 7")[1].split("## Claim 8")[0]
    assert "| steps_to_level (episode/success 0.5), phase1, panda | n=0 |" in claim_7
    # a claim on one space shows that space only, until others have values
    claim_10 = out.split("## Claim 10")[1]
    assert "| statistic | vices |\n|---|---|\n| stiffness_rise, phase1, panda | n=0 |" in claim_10
    assert _report_number(0.98765) == "0.988" and _report_number(-0.0652) == "-0.0652"
    assert _report_number(9.19e-11) == "0" and _report_number(-0.000175) == "-0.000175"
    assert _report_number(354_000, steps=True) == "354k"
    assert _report_number(300, steps=True) == "300"  # below 1000: not "0k"
    # a seed that never reached the level makes the mean inf: "never", no interval of infs
    assert _report_cell(math.inf, 2e5, math.nan, 3, steps=True) == "never n=3"
    assert _report_cell(2e5, 1e5, 3e5, 3, steps=True) == "200k [100k, 300k] n=3"
    assert _report_cell(0.5, 0.5, 0.5, 1) == "0.5 n=1"
    assert _report_number(float("inf"), steps=True) == "never"
    assert _report_number(1234.5) == "1234" and _report_number(999.6) == "1000"


def test_first_runs_go_first_and_a_gate_holds_the_task_until_its_proof_learned(tmp_path):
    plan = load_plan(plan_path(), root=tmp_path)
    trains = [it for it in work_items(plan) if it.kind != "eval"]
    assert trains[0].id == "phase1/wiping/vices/s0"  # the wiping proof first
    others = [it for it in trains if it.task == "wiping" and it.id != trains[0].id]
    assert {status_table(plan).set_index("item").loc[it.id, "state"] for it in others} == {"blocked"}
    proof = trains[0].run_dir(plan)
    proof.mkdir(parents=True)
    (proof / "done.json").write_text("{}")
    # the plan's conditions: wiped >= 0.7 over the last 10 iterations, and a contact force
    # below 40 N in the deterministic Panda evaluation (the training curve's force is ignored)
    assert gate(plan, others[0]) == (False, "waits for the Panda evaluation of the proof run "
                                     "phase1/wiping/vices/s0")
    for level, force, expected in ((0.5, 30.0, "blocked"), (0.8, 41.5, "blocked"),
                                   (0.8, 30.0, "pending")):
        pd.DataFrame({"episode/success": [0.1] * 5 + [level] * 10,
                      "episode/force_mean_contact": [90.0] * 15}).to_csv(proof / "metrics.csv")
        pd.DataFrame({"success": [1.0] * 20, "force_mean_contact": [force - 5, force + 5] * 10}
                     ).to_csv(proof / "eval_panda.csv")
        table = status_table(plan).set_index("item")
        assert table.loc[others[0].id, "state"] == expected
    pd.DataFrame({"episode/success": [0.8] * 10}).to_csv(proof / "metrics.csv")
    pd.DataFrame({"force_mean_contact": [61.5] * 20}).to_csv(proof / "eval_panda.csv")
    assert gate(plan, others[0]) == (False, "the proof run phase1/wiping/vices/s0 reached "
                                     "force_mean_contact 61.500 >= 40 (20 evaluation "
                                     "episodes): find out why before spending the other runs")
    # a missing column, or fewer than `window` values, keeps the gate closed
    pd.DataFrame({"episode/success": [0.9] * 10}).to_csv(proof / "eval_panda.csv")
    assert gate(plan, others[0])[1].startswith(
        "the proof run phase1/wiping/vices/s0 reached no column force_mean_contact (evaluation)")
    pd.DataFrame({"force_mean_contact": [20.0] * 20}).to_csv(proof / "eval_panda.csv")
    pd.DataFrame({"episode/success": [0.9] * 3}).to_csv(proof / "metrics.csv")
    assert "episode/success has 3 values in the last 10 iterations" in gate(plan, others[0])[1]
    pd.DataFrame({"episode/success": [0.9] * 10}).to_csv(proof / "metrics.csv")
    assert gate(plan, others[0]) == (True, "")
    states = status_table(plan).set_index("item")["state"]
    assert states["phase1/door/vices/s0"] == "pending"  # other tasks are never gated
    # training-curve conditions (the default source) work as before
    spec = {"run": trains[0].id, "window": 10, "conditions": [
        {"column": "episode/force_mean_contact", "below": 40.0}]}
    plan.data["order"]["gates"]["wiping"] = spec
    pd.DataFrame({"episode/force_mean_contact": [61.5] * 10}).to_csv(proof / "metrics.csv")
    assert gate(plan, others[0]) == (False, "the proof run phase1/wiping/vices/s0 reached "
                                     "episode/force_mean_contact 61.500 >= 40 (last 10 "
                                     "iterations): find out why before spending the other runs")
    spec["conditions"][0]["source"] = "the curve"
    with pytest.raises(ValueError, match="unknown source 'the curve'; choose one of training, "
                                         "evaluation"):
        gate(plan, others[0])


def test_the_wiping_proofs_are_reported_as_their_gates_read_them(tmp_path):
    from vicesbook.campaign.proofs import PAPER_FORCE, proof_table, report_lines

    plan = load_plan(plan_path(), root=tmp_path)
    table = proof_table(plan)
    # tranche 1's proof (order.gates.wiping) and arm D's, each once, before any run exists
    assert list(table["run"]) == ["phase1/wiping/vices/s0", "lineage_phase1/wiping/vices/s0"]
    assert list(table["preset"]) == ["paper_text", "lineage"]
    assert list(table["gate_state"]) == ["waits", "waits"] and PAPER_FORCE == 28.0
    items = {it.id: it for it in training_items(plan)}
    t1, d = (items[r].run_dir(plan) for r in table["run"])
    t1.mkdir(parents=True)
    d.mkdir(parents=True)
    (t1 / "done.json").write_text("{}")
    steps = np.arange(1, 16) * 6000
    pd.DataFrame({"env_steps": steps, "episode/success": [0.1] * 5 + [0.8] * 10,
                  "episode/force_mean_contact": [90.0] * 5 + [45.0] * 10}
                 ).to_csv(t1 / "metrics.csv", index=False)
    pd.DataFrame({"success": [0.9, 1.0] * 10, "force_mean_contact": [25.0, 35.0] * 10,
                  "force_max": [50.0] * 19 + [807.0], "collisions": [0] * 20}
                 ).to_csv(t1 / "eval_panda.csv", index=False)
    # arm D, part way: a checkpoint and four iterations; the training numbers are so far
    (d / "checkpoint.pt").write_bytes(b"")
    pd.DataFrame({"env_steps": steps[:4], "episode/success": [0.2, 0.3, 0.4, 0.5],
                  "episode/force_mean_contact": [10.0, 20.0, 30.0, 40.0]}
                 ).to_csv(d / "metrics.csv", index=False)
    table = proof_table(plan).set_index("preset")
    first, lineage = table.loc["paper_text"], table.loc["lineage"]
    assert (first["state"], first["env_steps"], first["gate_state"]) == ("done", 90_000, "open")
    assert first["train_success"] == pytest.approx(0.8)
    assert first["train_force_mean_contact"] == pytest.approx(45.0)
    assert first["eval_success"] == pytest.approx(0.95)
    assert first["eval_force_mean_contact"] == pytest.approx(30.0)
    assert first["eval_force_max"] == 807.0 and first["eval_episodes"] == 20
    assert (lineage["state"], lineage["env_steps"], lineage["iterations"]) == ("partial", 24_000, 4)
    assert lineage["train_success"] == pytest.approx(0.35)
    assert lineage["gate_why"] == "waits for the proof run lineage_phase1/wiping/vices/s0"
    assert report_lines(proof_table(plan))[-4] == (
        "| lineage | lineage_phase1/wiping/vices/s0 | partial | 0.02M of 1.00M | 0.350, 25.0 N "
        "| - | waits for this run |")
    lines = report_lines(proof_table(plan))
    assert ("| paper_text | phase1/wiping/vices/s0 | done | 0.09M of 1.00M | 0.800, 45.0 N | "
            "0.950, 30.0 N, 807 N (20) | open |") in lines
    assert ("- phase1/wiping/vices/s0 (order.gates.wiping): episode/success 0.800 (needs >= 0.7, "
            "last 10 iterations): holds; force_mean_contact 30.000 (needs < 40, 20 evaluation "
            "episodes): holds.") in lines
    # arm D finished below the gate's 0.7: held, with the reason the held cells' state gives
    (d / "done.json").write_text("{}")
    pd.DataFrame({"env_steps": np.arange(1, 11) * 6000, "episode/success": [0.65] * 10}
                 ).to_csv(d / "metrics.csv", index=False)
    lineage = proof_table(plan).set_index("preset").loc["lineage"]
    assert lineage["gate_state"] == "held"
    assert lineage["gate_why"] == "episode/success 0.650 < 0.7 (last 10 iterations)"
    held = items["lineage_phase1/wiping/ee_low/s0"]
    assert gate(plan, held) == (False, "the proof run lineage_phase1/wiping/vices/s0 reached "
                                "episode/success 0.650 < 0.7 (last 10 iterations): find out "
                                "why before spending the other runs")


def test_vices_path_following_evaluation_writes_the_trace_and_claim_10s_statistic(tmp_path):

    plan = _plan(tmp_path, """
[phase1]
tasks = ["path_following"]
action_spaces = ["vices"]
steps = 200
profile = "paper"
[transfer]
robots = ["panda"]
episodes = 2
phases = ["phase1"]
""".replace("num_envs = 1\nrollout_steps = 100", "num_envs = 1\nrollout_steps = 200"),
                 seeds="[0]")
    plan.data["ppo"]["rollout_steps"] = 200
    assert execute_item(plan, "phase1/path_following/vices/s0") == "done"
    assert execute_item(plan, "eval:phase1/path_following/vices/s0:panda") == "done"
    run_dir = plan.runs_dir / "phase1" / "path_following" / "vices" / "s0"
    trace = pd.read_csv(run_dir / "trace_panda.csv")
    assert set(trace["episode"]) == {0, 1} and "stiffness_2" in trace
    rise = json.loads((run_dir / "stiffness_rise.json").read_text())
    assert rise["unit"] == "1/s^2" and rise["episodes"] == 2  # value: None if no hit had a next


def test_kill_9_of_the_campaign_stops_its_items_and_the_next_run_resumes_exactly(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    from vicesbook.experiments.rundir import run_is_locked

    steps = 30_000
    plan = _plan(tmp_path / "a", TOY_BODY.format(steps=steps), seeds="[0]")
    run_dir = plan.runs_dir / "phase1" / "toy" / "vices" / "s0"
    proc = subprocess.Popen([sys.executable, "-m", "vicesbook", "campaign", "run", "--hours",
                             "0.1", "--plan", str(plan.path), "--root", str(plan.root),
                             "--allow-dirty"],  # (not this test's subject; see the next one)
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60  # a few iterations in, one of them checkpointed
    while time.time() < deadline and not (run_dir / "checkpoint.pt").exists():
        time.sleep(0.2)
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for _ in range(50):  # the item process dies with its parent and releases the run's lock
        if not run_is_locked(run_dir):
            break
        time.sleep(0.1)
    assert not run_is_locked(run_dir)
    assert not (run_dir / "done.json").exists() and (run_dir / "checkpoint.pt").exists()
    run_campaign(hours=0.1, plan=plan, verbose=False)
    resumed = pd.read_csv(run_dir / "metrics.csv")
    train("toy", steps=steps, out=tmp_path / "full", workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2,
                       "norm_reward": False})
    full = pd.read_csv(tmp_path / "full" / "metrics.csv")
    pd.testing.assert_frame_equal(resumed.drop(columns=WALL_CLOCK), full.drop(columns=WALL_CLOCK))


def test_campaign_run_refuses_uncommitted_code_unless_allowed(tmp_path, monkeypatch, capsys):
    from vicesbook.__main__ import main
    from vicesbook.campaign import cli

    plan = _plan(tmp_path, TOY_BODY.format(steps=200), seeds="[0]")
    argv = ["campaign", "run", "--hours", "0.01", "--plan", str(plan.path)]
    monkeypatch.setattr(cli, "code_version", lambda: "0123456789ab+dirty")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "uncommitted code changes (code version 0123456789ab+dirty)" in err
    assert "--allow-dirty" in err and not plan.runs_dir.exists()  # nothing started
    assert cli.require_committed_code(allow_dirty=True) == "0123456789ab+dirty"
    monkeypatch.setattr(cli, "code_version", lambda: "0123456789ab")
    assert cli.require_committed_code() == "0123456789ab"
    # committed code: the items run, then the tables (run_campaign itself writes none)
    assert main(argv) == 0
    out = capsys.readouterr().out  # what started and ended, then the status, as before
    assert "done     eval:phase1/toy/vices/s0:panda\n2 items: 2 done, 0 running" in out
    assert (plan.root / "tables.json").exists() and (plan.root / "findings.md").exists()


def test_joint_space_policies_skip_arms_with_another_number_of_joints(tmp_path):
    plan = load_plan(plan_path(), root=tmp_path)
    table = status_table(plan).set_index("item")
    ur5e = table.loc["eval:phase1/path_following/joint_torque/s0:ur5e"]  # 6 joints, Panda 7
    assert ur5e["state"] == "skipped" and "6-joint ur5e" in ur5e["note"]
    for item in ("eval:phase1/path_following/joint_torque/s0:iiwa",  # 7 joints
                 "eval:phase1/path_following/vices/s0:ur5e"):  # end-effector space
        assert table.loc[item, "state"] == "blocked"  # waits for its run
    assert execute_item(plan, "eval:phase1/path_following/joint_torque/s0:ur5e") == "skipped"


def test_a_policy_that_observes_the_joints_skips_arms_with_another_number_of_joints(tmp_path):
    plan = _plan(tmp_path, """
[phase1]
tasks = ["door"]
action_spaces = ["vices"]
steps = 200
profile = "paper"
task_options = { door = { joint_observations = true } }
[transfer]
robots = ["panda", "ur5e", "iiwa"]
episodes = 2
phases = ["phase1"]
""", seeds="[0]")
    table = status_table(plan).set_index("item")
    ur5e = table.loc["eval:phase1/door/vices/s0:ur5e"]
    assert ur5e["state"] == "skipped" and "observes the 7 joints" in ur5e["note"]
    assert table.loc["eval:phase1/door/vices/s0:iiwa", "state"] == "blocked"  # 7 joints: runs


def test_a_tasks_rate_is_read_from_its_latest_runs(tmp_path):
    """The ETA's samples/s: the median over the task's last RECENT_RUNS runs in the plan's order
    (the order they ran in), not over every run: the code got faster while they ran."""
    from vicesbook.campaign.status import RECENT_RUNS, measured_rates
    body = TOY_BODY.format(steps=1000).replace('action_spaces = ["vices"]',
                                               'action_spaces = ["vices", "ee_low", "ee_medium"]')
    plan = _plan(tmp_path, body, seeds="[0, 1]")
    items = training_items(plan)
    assert len(items) == 6 and RECENT_RUNS == 3
    assert measured_rates(plan)["toy"] == 3000.0  # the plan's estimate: nothing measured
    for k, item in enumerate(items[:5]):  # the first two slow, the next three fast
        item.run_dir(plan).mkdir(parents=True)
        fps = [100.0, 200.0][k] if k < 2 else 1000.0 + 100 * k
        pd.DataFrame({"iteration": [1, 2], "charts/fps": [fps, fps]}).to_csv(
            item.run_dir(plan) / "metrics.csv", index=False)
    assert measured_rates(plan)["toy"] == 1300.0  # median of 1200, 1300, 1400


def test_a_reader_that_stops_early_ends_the_command_quietly():
    """``campaign plan | head -1``: the command stops with status 1 and no traceback (a 4 KiB
    pipe, so that the 666-item plan's ~70 KB listing must overrun it after the reader left)."""
    import fcntl
    import os
    import subprocess
    import sys

    read, write = os.pipe()
    fcntl.fcntl(write, fcntl.F_SETPIPE_SZ, 4096)
    proc = subprocess.Popen([sys.executable, "-m", "vicesbook", "campaign", "plan"],
                            stdout=write, stderr=subprocess.PIPE)
    os.close(write)
    with os.fdopen(read, "rb") as out:
        first = out.readline()
    _, err = proc.communicate(timeout=120)
    assert first.split()[:2] == [b"0", b"train"]  # the listing's first item
    assert proc.returncode == 1 and b"Traceback" not in err, err.decode()


ABLATION_BODY = """
[phase1]
tasks = ["toy"]
action_spaces = ["vices"]
steps = 500
profile = "paper"
[ablation]
tasks = ["toy"]
action_spaces = ["vices"]
steps = 500
profile = "vicesbook"
[transfer]
robots = ["panda", "sawyer"]
episodes = 3
phases = ["phase1", "ablation"]
[[claims]]
id = 1
task = "toy"
phase = "phase1"
statement = "toy: the return reaches the level"
statistic = "steps_to_level"
unit = "env steps"
rule = "reproduced if vices reaches it"
[[claims.conditions]]
kind = "below"
statistic = "steps_to_level"
column = "episode/return"
level = -1e9
window = 3
value = 1e9
spaces = ["vices"]
"""


def test_the_ablation_compares_the_two_profiles_seed_for_seed(tmp_path):
    plan = _plan(tmp_path, ABLATION_BODY)  # seeds 0 and 1
    for item in work_items(plan):
        assert execute_item(plan, item.id) == "done", item.id
    # the real plan's levels: door claim 4's 0.9, wiping claim 7's 0.5 (past claim 8's "any"
    # condition, whose statistics sit in "of"); path following has none in phase 1
    real = load_plan(plan_path())
    assert _task_level(real, "door", "phase1")["level"] == 0.9
    assert _task_level(real, "wiping", "phase1") == {
        "column": "episode/success", "level": 0.5, "window": 5}
    assert _task_level(real, "path_following", "phase1") is None
    # one ablation run's Panda returns raised by 1: which side is which shows in the numbers
    shifted = plan.runs_dir / "ablation/toy/vices/s0/eval_panda.csv"
    episodes = pd.read_csv(shifted)
    episodes.assign(**{"return": episodes["return"] + 1.0}).to_csv(shifted, index=False)
    regenerate_tables(plan)
    full = ablation(plan)
    assert list(full["statistic"]) == ["eval_success", "eval_return",
                                       "eval_force_mean_contact", "eval_energy",
                                       "eval_joint_limit_hits", "eval_success",
                                       "transfer_drop", "steps_to_level"]
    ret = full[full["statistic"] == "eval_return"].iloc[0]
    assert ret["ablation_mean"] == pytest.approx(ret["base_mean"] + 0.5, abs=1e-12)
    assert ret["diff_mean"] == pytest.approx(0.5, abs=1e-12)
    assert ret["diff_ci_low"] < 0.5 < ret["diff_ci_high"]
    base_returns = json.loads(ret["base_per_seed"])
    assert json.loads(ret["ablation_per_seed"]) == pytest.approx(
        {"0": base_returns["0"] + 1.0, "1": base_returns["1"]})
    table = full[full["statistic"] != "eval_return"]
    assert (table["base_profile"] == "paper").all()
    assert (table["ablation_profile"] == "vicesbook").all()
    # a toy task has no controller, so both profiles train the same runs seed for seed: but
    # for the raised returns the two sides are equal, and every difference is exactly 0 where
    # both sides have values
    for _, r in table.iterrows():
        for key in ("mean", "ci_low", "ci_high", "n", "per_seed"):
            assert r[f"base_{key}"] == r[f"ablation_{key}"] or (
                math.isnan(r[f"base_{key}"]) and math.isnan(r[f"ablation_{key}"])), (r, key)
        if r["base_n"]:
            assert r["diff_mean"] == 0.0 and r["diff_ci_low"] <= 0.0 <= r["diff_ci_high"]
        else:
            assert math.isnan(r["diff_mean"])
    assert ret["base_n"] == 2 and ret["base_ci_low"] < ret["base_ci_high"]  # seeds differ
    steps = table[table["statistic"] == "steps_to_level"].iloc[0]
    # any return clears -1e9: the 3-iteration rolling mean first exists at 300 steps
    assert (steps["column"], steps["level"], steps["window"]) == ("episode/return", -1e9, 3)
    assert steps["base_mean"] == 300.0 and steps["diff_ci_high"] == 0.0
    # the tables and the report, written and read back
    written = pd.read_csv(plan.root / "ablation.csv")
    numeric = [c for c in full if c.endswith(("_mean", "_ci_low", "_ci_high", "_n"))]
    pd.testing.assert_frame_equal(written[numeric], full[numeric], check_dtype=False)
    report = (plan.root / "findings.md").read_text()
    assert report == findings_report(plan, *findings(plan), full)
    section = report.split("## Ablation: the controller profile")[1]
    assert "| statistic | paper | vicesbook | difference |" in section
    assert ("| steps_to_level (episode/return -1000000000), panda | 300 [300, 300] n=2 | "
            "300 [300, 300] n=2 | 0 [0, 0] |") in section
    assert "| eval_force_mean_contact, panda | n=0 | n=0 | - |" in section


def test_the_wall_clock_eta_waits_for_the_longest_run_and_its_evaluations():
    def row(item, kind, state, hours, after=""):
        return {"item": item, "kind": kind, "state": state, "eta_h": hours, "after": after}
    table = pd.DataFrame([
        row("d", "train", "done", 0.0), row("f", "train", "failed", 0.0),
        row("a", "train", "partial", 1.6), row("b", "train", "pending", 0.15),
        row("c", "train", "pending", 0.15),
        row("eval:a:panda", "eval", "blocked", 0.03, "a"),
        row("eval:a:sawyer", "eval", "blocked", 0.03, "a"),
        row("eval:d:panda", "eval", "pending", 0.01, "d"),
        row("eval:f:panda", "eval", "blocked", 0.5, "f")])  # its run failed: never starts
    # two slots: eval:d and a start at 0; b at 0.01, c at 0.16; a ends at 1.6 and its two
    # evaluations run side by side until 1.63, while the work is (1.6 + 0.3 + 0.07 + 0.5) / 2
    assert wall_clock_hours(table, parallel=2) == pytest.approx(1.63)
    assert wall_clock_hours(table, parallel=1) == pytest.approx(1.6 + 0.3 + 0.07)
    done = table.assign(state="done")
    assert wall_clock_hours(done, parallel=2) == 0.0
    # trainings first (order.evaluations_first = false): eval:d waits until b and c are
    # running, so with one slot it goes after c, and the total is the same work
    assert wall_clock_hours(table, 1, evaluations_first=False) == pytest.approx(1.97)
    # what runs now keeps its slot: b running with 1.0 h left, three pending 0.3 h evaluations
    now = pd.DataFrame([row("d", "train", "done", 0.0), row("b", "train", "running", 1.0),
                        *(row(f"eval:d:{r}", "eval", "pending", 0.3, "d") for r in "xyz")])
    assert wall_clock_hours(now, parallel=2) == pytest.approx(1.0)
    # a run held by a gate waits for the proof; one whose proof is done but failed the gate
    # (blocked although its prerequisite is done) never starts
    gated = pd.DataFrame([row("proof", "train", "partial", 0.5),
                          row("g", "train", "blocked", 0.2, "proof")])
    assert wall_clock_hours(gated, parallel=2) == pytest.approx(0.7)
    failed_gate = pd.DataFrame([row("proof", "train", "done", 0.0),
                                row("g", "train", "blocked", 0.2, "proof")])
    assert wall_clock_hours(failed_gate, parallel=2) == 0.0
    text = format_status(table.assign(phase="phase1", task="toy", env_steps=0,
                                      env_steps_planned=0), parallel=2)
    assert "ETA: 1.6 h of wall clock at 2 run(s) at a time, 2.5 h of remaining work" in text


def test_a_later_arm_adds_seeds_that_the_registered_verdicts_never_read(tmp_path):
    arm = """[tranche2]
[[tranche2.arms]]
name = "more seeds"
phases = ["phase1", "phase2"]
tasks = ["toy_early_end"]
seeds = [1]
"""
    plan = _plan(tmp_path, PHASE2_BODY.format(need=0.5, claim=PHASE2_CLAIM) + arm, seeds="[0]")
    ids = [it.id for it in work_items(plan) if it.kind != "eval"]
    assert ids == ["phase1/toy_early_end/vices/s0", "phase2/toy_early_end/vices/s0",
                   "phase1/toy_early_end/vices/s1", "phase2/toy_early_end/vices/s1"]
    run_campaign(hours=0.1, plan=plan, verbose=False)
    states = status_table(plan).set_index("item")["state"]
    assert set(states) == {"done"}  # the arm's phase 2 continued its own seed's phase 1
    cfg = json.loads((plan.runs_dir / "phase2/toy_early_end/vices/s1/config.json").read_text())
    assert cfg["env_spec"]["options"]["energy_penalty"] == 0.25
    # tranche 1's rule reads seed 0 only, however many seeds later arms add
    values = findings(plan)[1]
    assert set(values["seeds"].astype(str)) == {"0"}
    assert _Data(plan, seeds=[0, 1]).eval_runs(
        "phase2", "toy_early_end", "vices", "panda").keys() == {0, 1}
    with pytest.raises(ValueError, match="unknown phase.*phase9"):
        training_items(_plan(tmp_path / "bad", PHASE2_BODY.format(
            need=0.5, claim=PHASE2_CLAIM) + arm.replace('"phase2"]', '"phase9"]'), seeds="[0]"))


def test_tables_read_older_runs_columns_under_today_s_names(tmp_path):
    """metrics.csv and eval_<robot>.csv written before ``force_mean`` became ``force_mean_all``
    (the same number) read under today's name; a table with both keeps one column."""
    from vicesbook.experiments.rundir import read_evaluation, read_metrics
    old = tmp_path / "metrics.csv"
    old.write_text("iteration,episode/force_mean,episode/success\n0,1.5,0.0\n1,2.5,1.0\n")
    table = read_metrics(old)
    assert list(table.columns) == ["iteration", "episode/force_mean_all", "episode/success"]
    assert table["episode/force_mean_all"].tolist() == [1.5, 2.5]
    both = tmp_path / "eval_panda.csv"
    both.write_text("episode,force_mean_all,force_mean,success\n0,3.0,3.0,1.0\n1,,4.0,0.0\n")
    ev = read_evaluation(both)
    assert list(ev.columns) == ["episode", "force_mean_all", "success"]
    assert ev["force_mean_all"].tolist() == [3.0, 4.0]


def test_an_item_log_names_no_machine_folder(tmp_path):
    """An item's log (committed under data/campaign/logs) records its command with ``python``
    for the interpreter and the plan and root relative to their checkouts: the campaign runs its
    code from a fixed worktree and writes into the main checkout's data/."""
    import sys
    import time

    from vicesbook.campaign.execute import _run_subprocess
    from vicesbook.experiments.provenance import _ROOT
    plan = _ROOT / "data" / "campaign" / "plan.toml"
    cmd = [sys.executable, "-c", "print('ran')", str(plan), "--root", str(tmp_path / "r")]
    code, _ = _run_subprocess(cmd, str(tmp_path / "a.log"), time.time() + 60)
    header = (tmp_path / "a.log").read_text().splitlines()[1]
    assert code == 0
    assert header.endswith(f"python -c print('ran') data/campaign/plan.toml --root {tmp_path}/r")
    assert sys.executable not in header and str(_ROOT) not in header



def test_committed_results_name_no_machine_folder():
    """Every checkpoint a committed result names (evaluation tables, run configs' branched_from)
    is relative to the checkout, so data/ reads the same on any machine (2026-12-24: the
    campaign's worktree layout had left absolute paths)."""
    import csv
    import json
    import os

    from vicesbook.experiments.provenance import _ROOT
    data = _ROOT / "data"

    def names(obj):
        if isinstance(obj, dict):
            for key, value in obj.items():
                if key == "checkpoint" and isinstance(value, str):
                    yield value
                yield from names(value)
        elif isinstance(obj, list):
            for value in obj:
                yield from names(value)

    absolute = []
    for path in data.rglob("*.csv"):
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if "checkpoint" in (reader.fieldnames or []):
                absolute += [f"{path}: {row['checkpoint']}" for row in reader
                             if os.path.isabs(row["checkpoint"])]
    for path in data.rglob("*.json"):
        absolute += [f"{path}: {name}" for name in names(json.loads(path.read_text()))
                     if os.path.isabs(name)]
    assert not absolute, absolute[:5]

"""Arm C of tranche 2 (vicesbook.campaign.sensitivity): the registered groups cover every field
in which the presets differ; its runs wait until both compared columns are settled, then run
only the action spaces of a claim that turns, and are skipped, with the reason, elsewhere."""

import json

import pandas as pd
import pytest

from vicesbook.campaign.plan import load_plan, plan_path, training_items
from vicesbook.campaign.scheduler import run_campaign
from vicesbook.campaign.sensitivity import (claim_left, claim_spaces, examined, missing_runs,
                                            reading, report_lines, sensitivity_findings, summary_lines,
                                            summary_table, turn_state, turned_by)
from vicesbook.campaign.state import item_state
from vicesbook.campaign.status import status_table
from vicesbook.tasks.settings import PRESETS, resolve_settings


def test_arm_c_covers_every_field_in_which_the_presets_differ():
    plan = load_plan(plan_path())
    spec = plan.data["tranche2"]["sensitivity"]
    arms = [a for a in plan.data["tranche2"]["arms"] if "turns" in a.get("gate", {})]
    assert {a["tasks"][0] for a in arms} == {"door", "path_following"}
    names = [a["name"] for a in plan.data["tranche2"]["arms"]]
    # issue 34's order: A (lineage_state) and B before C, C before D (the wiping proof)
    assert names.index("lineage_state") < names.index("sensitivity_door") < \
        names.index("lineage_wiping_proof")
    for arm in arms:
        task = arm["tasks"][0]
        base, other = PRESETS[task]["paper_text"], PRESETS[task]["lineage"]
        differ = {k for k, v in base.to_dict().items() if k != "name" and v != other.to_dict()[k]}
        tested = []
        for phase in arm["phases"]:
            mix = plan.data[phase]["task_options"][task]["settings"]
            tested += mix["fields"]
            # each phase is paper_text with exactly its group taken from lineage
            got = resolve_settings(task, mix).to_dict()
            assert {k for k in got if k != "name" and got[k] != base.to_dict()[k]} == \
                set(mix["fields"]) & differ
        for key in ("evaluation_only", "no_effect"):
            tested += [f for g in spec.get(key, []) if g["task"] == task for f in g["fields"]]
        assert set(tested) == differ, task  # every differing field
        # a field in two groups: only the door's unsafe-step penalty, which the lineage reward
        # pays as well as the arm-contact rule
        twice = {f for f in tested if tested.count(f) > 1}
        assert twice == ({"arm_contact_penalty"} if task == "door" else set()), task
        # the runs: the arm's phases x 8 spaces x seeds 0-2, Panda and Sawyer evaluations
        items = [it for it in training_items(plan) if it.phase in arm["phases"]]
        assert len(items) == len(arm["phases"]) * 8 * 3 and {it.seed for it in items} == {0, 1, 2}
        assert set(arm["phases"]) <= set(plan.data["transfer"]["phases"])
    # claim 2 (phase 2) is left out, with its reason in the plan
    assert 2 not in sum((a["gate"]["turns"] for a in arms), [])


def test_a_sensitivity_phase_builds_the_mixed_task(tmp_path):
    plan = load_plan(plan_path())
    from vicesbook.tasks import make
    item = next(it for it in training_items(plan) if it.id == "sens_door_start/door/vices/s0")
    env = make("door", "panda", "vices", seed=0, **item.task_options)
    st = env.task.settings
    assert (st.name, st.start, st.reward, st.joint_limit_margin) == (
        "paper_text+lineage:start", "on_handle", "paper_text", 0.01)
    lineage = make("door", "panda", "vices", seed=0, settings="lineage")
    env.reset(), lineage.reset()
    # the same start posture as the lineage door (the wrist 0.61 rad from its limit)
    assert env.physics.data.qpos[:7] == pytest.approx(lineage.physics.data.qpos[:7], abs=1e-12)


# three phase tables alike: tranche 1's, the other column's and arm C's add-one phase
PHASE = """tasks = ["toy_early_end"]
action_spaces = ["ee_low", "vices"]
steps = 200
profile = "paper"
task_options = { toy_early_end = { p_early = 0.0, horizon = 20 } }
"""
TOY = """
name = "toy arm C"
runs_dir = "runs"
[defaults]
robot = "panda"
seeds = [0, 1]
workers = 0
[ppo]
num_envs = 1
rollout_steps = 100
epochs = 1
minibatches = 2
norm_reward = false
[estimates]
samples_per_second = { toy_early_end = 3000 }
startup_seconds = 2
{phases}[transfer]
robots = ["panda"]
episodes = 2
phases = ["phase1", "other", "sens_a"]
[tranche2]
[tranche2.statistics]
min_seeds = 2
[[tranche2.columns]]
name = "A"
seeds = [0, 1]
[[tranche2.columns]]
name = "B"
seeds = [0, 1]
phases = { phase1 = "other" }
[[tranche2.claims]]
id = 1
task = "toy_early_end"
phase = "phase1"
rule = "vices succeeds"
[[tranche2.claims.conditions]]
kind = "above"
statistic = "eval_success"
value = 0.5
spaces = ["vices"]
[[tranche2.claims]]
id = 2
task = "toy_early_end"
phase = "phase1"
rule = "ee_low succeeds"
[[tranche2.claims.conditions]]
kind = "above"
statistic = "eval_success"
value = 0.5
spaces = ["ee_low"]
[tranche2.sensitivity]
compare = ["A", "B"]
seeds = [0]
[[tranche2.arms]]
name = "B"
phases = ["other"]
tasks = ["toy_early_end"]
seeds = [0, 1]
[[tranche2.arms]]
name = "C"
phases = ["sens_a"]
tasks = ["toy_early_end"]
seeds = [0]
gate = { turns = [1, 2] }
""".replace("{phases}", "".join(f"[{p}]\n{PHASE}" for p in ("phase1", "other", "sens_a")))


def _settle(plan, phase, space, successes):
    """A finished, evaluated run per seed with constructed evaluation successes."""
    for seed, success in enumerate(successes):
        run = plan.runs_dir / phase / "toy_early_end" / space / f"s{seed}"
        run.mkdir(parents=True, exist_ok=True)
        (run / "done.json").write_text(json.dumps({"env_steps": 200}))
        pd.DataFrame({"phase": phase, "task": "toy_early_end", "action_space": space,
                      "robot": "panda", "train_seed": seed, "episode": [0, 1],
                      "success": success, "return": 1.0, "joint_limit_hits": 0}
                     ).to_csv(run / "eval_panda.csv", index=False)


def test_arm_c_waits_for_both_columns_then_runs_only_what_turns(tmp_path):
    (tmp_path / "plan.toml").write_text(TOY)
    plan = load_plan(tmp_path / "plan.toml")
    sens = {it.action_space: it for it in training_items(plan) if it.phase == "sens_a"}
    state, why = item_state(plan, sens["vices"])
    assert state == "blocked"
    assert "waits until 'A' and 'B' are settled for claims 1, 2 (16 runs or evaluations left" in why
    # claim 1 reads vices: a run and its evaluation per column and seed are to come
    assert claim_left(plan, 1) == 8
    # column A: both spaces succeed; column B: vices fails (claim 1 turns), ee_low succeeds
    _settle(plan, "phase1", "vices", [[0.9, 1.0], [1.0, 0.95]])
    _settle(plan, "phase1", "ee_low", [[1.0, 1.0], [0.9, 1.0]])
    _settle(plan, "other", "ee_low", [[1.0, 0.95], [1.0, 1.0]])
    table = status_table(plan).set_index("item")
    assert table.loc["sens_a/toy_early_end/vices/s0", "state"] == "blocked"
    assert (claim_left(plan, 1), claim_left(plan, 2)) == (4, 0)  # B's vices runs, evaluations
    # it waits for the last of the missing items, in plan order
    assert table.loc["sens_a/toy_early_end/vices/s0", "after"] == \
        "eval:other/toy_early_end/vices/s1:panda"
    _settle(plan, "other", "vices", [[0.1, 0.0], [0.0, 0.2]])
    # the same plan object: a new pass (a status table, the scheduler) reads the files again
    table = status_table(plan).set_index("item")
    assert table.loc["sens_a/toy_early_end/vices/s0", ["state", "after"]].tolist() == \
        ["pending", ""]
    assert turn_state(plan, sens["vices"], [1, 2]) == ("pending", "")
    state, why = item_state(plan, sens["ee_low"])
    assert state == "skipped"
    assert why == ("no claim that reads ee_low turns between 'A' and 'B': claim 1: reproduced "
                   "(holds) / not reproduced (fails); claim 2: reproduced (holds) / reproduced "
                   "(holds)")
    # the campaign trains and evaluates the one run that may start (real PPO on the toy task)
    run_campaign(hours=0.1, plan=plan, verbose=False)
    states = status_table(load_plan(tmp_path / "plan.toml")).set_index("item")["state"]
    assert states["sens_a/toy_early_end/vices/s0"] == "done"
    assert states["eval:sens_a/toy_early_end/vices/s0:panda"] == "done"
    assert states["sens_a/toy_early_end/ee_low/s0"] == "skipped"
    assert states["eval:sens_a/toy_early_end/ee_low/s0:panda"] == "skipped"
    # the findings: the toy never ends early, so the add-one run succeeds like column A; it
    # does not give B's outcome, and one seed is below min_seeds
    table = sensitivity_findings(load_plan(tmp_path / "plan.toml")).set_index(["claim", "group"])
    row = table.loc[(1, "sens_a")]
    assert (row["settled"], row["examined"], row["turns"]) == (True, True, False)
    assert (row["base_verdict"], row["other_verdict"]) == ("reproduced", "not reproduced")
    assert row["verdict"] == "insufficient data" and row["seeds"] == "0"
    assert not table.loc[(2, "sens_a"), "examined"]
    flat = table.reset_index()
    assert turned_by(flat, 1) == "add-one runs not finished" and turned_by(flat, 2) == \
        "not examined (it does not turn)"
    # the closing summary: every column's verdict, arm C's answer, the reading
    registered = pd.DataFrame({"claim": [1, 2], "task": "toy_early_end",
                               "verdict": ["not reproduced", "reproduced"]})
    from vicesbook.campaign.revised import revised_findings
    summary = summary_table(plan, registered, revised_findings(plan)[0], flat)
    assert summary.to_dict("records") == [
        {"claim": 1, "task": "toy_early_end", "tranche 1 (registered)": "not reproduced",
         "A": "reproduced", "B": "not reproduced", "arm C: turned by": "add-one runs not finished",
         "to come": 0, "reading": "reproduced only under paper_text"},
        {"claim": 2, "task": "toy_early_end", "tranche 1 (registered)": "reproduced",
         "A": "reproduced", "B": "reproduced",
         "arm C: turned by": "not examined (it does not turn)", "to come": 0,
         "reading": "reproduced under both presets"}]
    assert "| 1 | toy_early_end | not reproduced | reproduced | not reproduced | add-one runs " \
        "not finished | 0 | reproduced only under paper_text |" in summary_lines(summary)
    # the add-one run's own value (real PPO on a task whose every episode succeeds)
    assert row["values"] == "eval_success (panda): vices 1 n=1 (s0 1)"
    text = "\n".join(report_lines(plan, table.reset_index()))
    assert "### Claim 1 (toy_early_end): examined" in text
    assert "| sens_a |  | 0 | insufficient data | insufficient | no |" in text
    assert "- sens_a: eval_success (panda): vices 1 n=1 (s0 1)" in text
    assert "### Claim 2 (toy_early_end): not examined (it does not turn)" in text


def test_a_plan_that_compares_no_columns_counts_nothing_to_come(tmp_path):
    body = TOY[:TOY.index("[tranche2.sensitivity]")]  # tranche-2 claims, no arm C, no compare
    (tmp_path / "plan.toml").write_text(body)
    plan = load_plan(tmp_path / "plan.toml")
    from vicesbook.campaign.revised import revised_findings
    from vicesbook.campaign.sensitivity import claims_left
    assert claims_left(plan) is None
    registered = pd.DataFrame({"claim": [1, 2], "task": "toy_early_end",
                               "verdict": ["not reproduced", "reproduced"]})
    summary = summary_table(plan, registered, revised_findings(plan)[0], None)
    assert list(summary["to come"]) == ["-", "-"]
    # no compared columns: no reading either, and no count to make one "so far" or "settled"
    assert list(summary["reading"]) == ["open: paper_text -, lineage -"] * 2


def test_a_phase_2_change_waits_for_the_phase_it_continues_too(tmp_path):
    body = TOY.replace("[tranche2.sensitivity]", """[phase2]
from = "phase1"
tasks = ["toy_early_end"]
action_spaces = ["vices"]
steps = 200
profile = "paper"
[[tranche2.claims]]
id = 3
task = "toy_early_end"
phase = "phase2"
rule = "phase 2 keeps vices' success"
[[tranche2.claims.conditions]]
kind = "above"
statistic = "success_change"
value = -0.05
spaces = ["vices"]
[tranche2.sensitivity]""").replace('phases = { phase1 = "other" }',
                                   'phases = { phase1 = "other", phase2 = "phase2" }')
    (tmp_path / "plan.toml").write_text(body)
    plan = load_plan(tmp_path / "plan.toml")
    missing = missing_runs(plan, [c for c in plan.data["tranche2"]["claims"] if c["id"] == 3])
    # phase 2's own runs and evaluations, and the Panda evaluations of the runs it continues
    assert "phase1/toy_early_end/vices/s0/eval_panda.csv" in missing
    assert "phase1/toy_early_end/vices/s0/done.json" not in missing
    assert "phase2/toy_early_end/vices/s1/done.json" in missing


def test_a_turns_gate_names_claims_it_can_judge(tmp_path):
    # a claim of another task, or a gate that names a proof run too
    bad = {"another task": TOY.replace('task = "toy_early_end"\nphase = "phase1"\nrule = "ee_low',
                                       'task = "door"\nphase = "phase1"\nrule = "ee_low'),
           "both": TOY.replace("gate = { turns = [1, 2] }",
                               'gate = { turns = [1, 2], run = "phase1/toy_early_end/vices/s0" }')}
    for name, body in bad.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "plan.toml").write_text(body)
        plan = load_plan(tmp_path / name / "plan.toml")
        item = next(it for it in training_items(plan) if it.phase == "sens_a")
        match = ("claim 2 .door, phase1. cannot gate it" if name == "another task"
                 else "names more than one of run, turns")
        with pytest.raises(ValueError, match=match):
            item_state(plan, item)


def test_the_reading_of_a_claim_under_both_presets():
    assert reading("reproduced", "reproduced") == "reproduced under both presets"
    assert reading("not reproduced", "reproduced", "sens_door_start") == (
        "reproduced only under the authors' settings: the field group that turns it is "
        "sens_door_start")
    assert reading("not reproduced", "reproduced", "none").endswith(
        "no single field group turns it")
    assert reading("not reproduced", "reproduced").endswith(
        "arm C's add-one runs name the field group")
    assert reading("not reproduced", "not reproduced") == "not reproduced under either preset"
    assert reading("inconclusive", "insufficient data") == \
        "open: paper_text inconclusive, lineage insufficient data"
    # insufficient data comes before fails in the registered rule; the line says when a
    # condition fails on the seeds in so far (with every seed in, it cannot read reproduced)
    assert reading("insufficient data", "insufficient data", base_fails=True) == (
        "open: paper_text insufficient data (a condition fails on the seeds in so far), "
        "lineage insufficient data")
    assert reading("inconclusive", "insufficient data", base_fails=True) == \
        "open: paper_text inconclusive, lineage insufficient data"
    # with the runs still to come counted: a reading on the seeds in so far says how many
    assert reading("not reproduced", "not reproduced", left=12) == \
        "not reproduced under either preset (so far)"
    assert reading("inconclusive", "not reproduced", left=3) == \
        "open: paper_text inconclusive, lineage not reproduced"
    assert reading("not reproduced", "not reproduced", left=0) == \
        "not reproduced under either preset"
    # and once none are, what fits no reading is each preset's final verdict
    assert reading("inconclusive", "not reproduced", left=0) == (
        "settled: paper_text's seeds cannot tell (inconclusive); not reproduced under lineage")
    assert reading("insufficient data", "reproduced", base_fails=True, left=0) == (
        "settled: paper_text has too few seeds in a space (insufficient data; a condition "
        "fails); reproduced under lineage")


def test_a_claim_turns_on_its_verdict_or_on_one_condition():
    row = lambda verdict, conditions: {"verdict": verdict, "conditions": conditions}  # noqa
    assert examined(row("reproduced", "holds holds"), row("not reproduced", "holds fails"))
    assert examined(row("reproduced", "holds holds"), row("inconclusive", "holds unresolved"))
    # both not reproduced, but one condition holds in one and fails in the other
    assert examined(row("not reproduced", "fails holds"), row("not reproduced", "fails fails"))
    assert not examined(row("not reproduced", "fails unresolved"),
                        row("not reproduced", "fails holds"))
    assert not examined(row("inconclusive", "unresolved"), row("not reproduced", "fails"))
    assert claim_spaces({"conditions": [{"spaces": ["a", "b"]}, {"space": "c",
                                                                  "among": ["a", "d"]}]}) == \
        ["a", "b", "c", "d"]

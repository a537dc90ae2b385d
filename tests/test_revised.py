"""Tranche 2's statistics and revised rules, and the re-analyses of tranche 1, on constructed
numbers and on the committed tranche-1 runs."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from vicesbook.campaign import reanalysis, revised
from vicesbook.campaign.findings import _Data
from vicesbook.campaign.plan import load_plan, plan_path
from vicesbook.experiments.stats import t_interval, welch_interval


def test_t_interval_and_welch_on_constructed_numbers():
    mean, lo, hi, n = t_interval([0.9, 1.0, 0.95])
    # s = 0.05, t(0.975, 2) = 4.3027: half width 4.3027 * 0.05 / sqrt(3) = 0.12421
    assert (mean, n) == (pytest.approx(0.95), 3)
    assert hi - mean == pytest.approx(4.302653 * 0.05 / math.sqrt(3), rel=1e-6)
    assert mean - lo == pytest.approx(hi - mean)
    # two seeds: t(0.975, 1) = 12.706
    _, lo, hi, _ = t_interval([0.0, 1.0])
    assert hi == pytest.approx(0.5 + 12.7062 * (2 ** -0.5) / math.sqrt(2), rel=1e-5)
    assert t_interval([3.0, 3.0]) == (3.0, 3.0, 3.0, 2)
    m, lo, hi, n = t_interval([0.4])
    assert (m, n) == (0.4, 1) and math.isnan(lo) and math.isnan(hi)
    assert t_interval([math.nan])[3] == 0
    # Welch: equal n and variances give the pooled interval's df = 2 (n - 1)
    d, lo, hi = welch_interval([1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    assert d == 1.0 and hi - d == pytest.approx(2.776445 * math.sqrt(2 / 3), rel=1e-6)
    assert welch_interval([1.0, 1.0], [0.0, 0.0]) == (1.0, 1.0, 1.0)
    assert math.isnan(welch_interval([1.0], [0.0, 1.0])[1])
    # the interval covers the mean at its nominal rate (normal seeds, n = 3)
    rng = np.random.default_rng(0)
    cover = np.mean([lo <= 0 <= hi for lo, hi in
                     (t_interval(rng.normal(0, 1, 3))[1:3] for _ in range(4000))])
    assert cover == pytest.approx(0.95, abs=0.015)


def _sides(**values):
    return {sp: revised._side(dict(enumerate(v)), 0.95) for sp, v in values.items()}


def test_revised_conditions_hold_fail_or_stay_unresolved():
    above = {"kind": "above", "statistic": "x", "value": 0.9, "spaces": ["a"]}
    judge = lambda cond, sides, skipped={}: revised.judge(cond, sides, skipped, 2, 0.95)[0]  # noqa
    assert judge(above, _sides(a=[0.99, 1.0, 0.98])) == "holds"
    assert judge(above, _sides(a=[0.5, 0.6, 0.55])) == "fails"
    assert judge(above, _sides(a=[1.0, 1.0, 0.75])) == "unresolved"  # one bad seed of three
    assert judge(above, _sides(a=[1.0])) == "insufficient"
    below = {**above, "kind": "below", "value": 0.5}
    assert judge(below, _sides(a=[0.1, 0.12])) == "holds"
    assert judge(below, _sides(a=[0.1, 0.2])) == "unresolved"  # t(0.975, 1) = 12.7
    assert judge({**above, "kind": "seed_max_above", "value": 0.5},
                 _sides(a=[0.2, 0.6])) == "holds"
    # a space whose every phase-2 seed never learned: fails, unless the claim allows it
    assert judge(above, _sides(a=[]), {"a": [0, 1]}) == "fails"
    assert judge({**above, "if_skipped": "holds"}, _sides(a=[]), {"a": [0, 1]}) == "holds"
    best = {"kind": "best", "statistic": "x", "direction": "min", "space": "a",
            "among": ["a", "b", "c"]}
    assert judge(best, _sides(a=[1.0, 1.1], b=[2.0, 2.1], c=[3.0, 3.2])) == "holds"
    # means 1-4 % apart with seed noise: neither side beyond noise
    assert judge(best, _sides(a=[1.0, 1.2, 1.1], b=[1.05, 1.15, 1.2], c=[3, 3.1])) == \
        "unresolved"
    assert judge(best, _sides(a=[2.0, 2.1], b=[1.0, 1.05], c=[3, 3.1])) == "fails"
    assert revised._combine(["holds", "unresolved", "fails"]) == "fails"
    assert revised._combine(["holds", "insufficient", "fails"]) == "insufficient"


def test_hit_bounded_stiffness_windows_on_a_constructed_trace():
    via = np.array([[0, 0.15, 0.1], [0, 0.15, -0.1], [0, -0.15, -0.1], [0, -0.15, 0.1]])
    # hits at steps 3, 6, 9, 12; the axis after hit 1 is z (index 2), after hit 2 y, after 3 z
    steps = np.arange(14)
    n_hit = np.searchsorted([3, 6, 9, 12], steps, side="right")
    k = np.full((14, 3), 100.0)
    k[4:7, 2] = 160.0   # z rises by 60 over the segment after hit 1 (steps 4-6)
    k[7:10, 1] = 70.0   # y falls by 30 after hit 2
    trace = pd.DataFrame({"episode": 0, "step": steps, "n_hit": n_hit,
                          **{f"stiffness_{i}": k[:, i] for i in range(3)}})
    # hit 1: z after (4-6) 160 - z before (0-3) 100 = 60; hit 2: y after (7-9) 70 - y before
    # (4-6) 100 = -30; hit 3: z after (10-12) 100 - z before (7-9) 100 = 0
    assert revised.stiffness_rise_hits(trace, via) == pytest.approx((60 - 30 + 0) / 3)
    # an episode that misses a via-point is left out
    assert math.isnan(revised.stiffness_rise_hits(trace[trace["step"] < 11], via))


def test_unsafe_zero_follows_from_the_record_exactly_as_a_rerun_under_the_field(tmp_path):
    """The committed door joint_torque seed-0 policy: every evaluation episode ends at a joint
    limit; re-scored from its record and re-run under unsafe_success=zero, the same zeros."""
    from vicesbook.experiments.evaluate import evaluate
    from vicesbook.tasks.settings import PRESETS
    plan = load_plan(plan_path())
    run = plan.runs_dir / "phase1" / "door" / "joint_torque" / "s0"
    episodes = 5
    settings = PRESETS["door"]["paper_text"].replace(unsafe_success="zero").to_dict()
    rerun = evaluate(run / "checkpoint.pt", robot="panda", episodes=episodes, seed=10_000,
                     task_options={"settings": settings})
    # the same episodes under the run's own settings, by today's code (the registered record
    # was made at an older commit, whose joint-torque door episodes differ in the last digits
    # and, through the chaos of a torque policy, by a few steps)
    head = evaluate(run / "checkpoint.pt", robot="panda", episodes=episodes, seed=10_000)
    stop = reanalysis.unsafe_stop(head, "door")
    assert stop.all()  # all of them ended at a limit, as the review measured
    np.testing.assert_array_equal(rerun["success"].to_numpy(),
                                  head["success"].where(~stop, 0.0).to_numpy())
    # nothing else moves: the field acts on the score only
    for col in ("return", "energy", "steps", "joint_limit_hits"):
        np.testing.assert_array_equal(rerun[col].to_numpy(), head[col].to_numpy())
    table = reanalysis.unsafe_zero_table(plan)
    row = table[(table["task"] == "door") & (table["action_space"] == "joint_torque")
                & (table["seed"] == 0) & (table["robot"] == "panda")].iloc[0]
    assert row["value"] == 0.0 and row["registered_value"] > 0.98
    assert row["episodes_stopped"] == row["episodes"] == 20


def test_revised_findings_and_report_on_the_committed_runs():
    plan = load_plan(plan_path())
    data = _Data(plan)
    claims, values = revised.revised_findings(plan, data)
    assert set(claims["column"]) == {c["name"] for c in plan.data["tranche2"]["columns"]}
    assert set(claims["verdict"]) <= set(revised.VERDICTS.values())
    # the new seeds' column reads seeds 3-4 only; all-seeds reads whatever of 0-4 exists
    new = values[values["column"] == "paper_text, new seeds 3-4"]
    assert all(set(json.loads(p)) <= {"3", "4"} for p in new["per_seed"])
    full = values[(values["column"] == "paper_text, all seeds 0-4") & (values["claim"] == 5)
                  & (values["action_space"] == "joint_torque")].iloc[0]
    assert {"0", "1", "2"} <= set(json.loads(full["per_seed"]))
    # claim 5 on seeds 0-2 and later: joint_torque opens the door (0.986 as registered), so
    # "joint_torque fails" is contradicted beyond seed noise, unless new seeds change it
    lines = revised.report_lines(plan, claims, values)
    text = "\n".join(lines)
    assert "Student-t" in text and "[min, max]" in text
    assert "| claim | tranche 1 (registered, seeds 0-2) |" in text

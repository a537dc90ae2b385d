"""Analysis helpers of notebooks 03-06, on small tables whose answers are worked out by hand."""

import math
import os
import shutil

import numpy as np
import pandas as pd
import pytest

from vicesbook.campaign import analysis, plots
from vicesbook.campaign.plan import load_plan, plan_path
from vicesbook.campaign.regenerate import regenerate_tables


def _curves(values_per_seed, task="door", space="vices", phase="phase1", step=100):
    rows = []
    for seed, values in enumerate(values_per_seed):
        for i, v in enumerate(values):
            rows.append({"phase": phase, "task": task, "action_space": space, "seed": seed,
                         "env_steps": (i + 1) * step, "episode/success": v})
    return pd.DataFrame(rows)


def test_ci_of_identical_seeds_is_a_point():
    ci = analysis.curves_with_ci(_curves([[0.2, 0.4, 0.6]] * 3), "episode/success")
    assert list(ci["n"]) == [3, 3, 3]
    np.testing.assert_allclose(ci["mean"], [0.2, 0.4, 0.6])
    np.testing.assert_allclose(ci["ci_low"], ci["mean"])
    np.testing.assert_allclose(ci["ci_high"], ci["mean"])


def test_ci_of_two_seeds_spans_them_and_n_falls_where_a_run_stops():
    # seeds 0 and 1 at the first step: bootstrap means are 0, 0.5 or 1 (p = 1/4, 1/2, 1/4),
    # so the 2.5 % and 97.5 % quantiles are 0 and 1; seed 1 stops after one iteration
    ci = analysis.curves_with_ci(_curves([[0.0, 0.5], [1.0]]), "episode/success")
    first, second = ci.iloc[0], ci.iloc[1]
    assert (first["mean"], first["ci_low"], first["ci_high"], first["n"]) == (0.5, 0.0, 1.0, 2)
    assert (second["mean"], second["ci_low"], second["ci_high"], second["n"]) == (0.5, 0.5, 0.5, 1)


def test_smoothing_is_a_rolling_mean_per_seed():
    ci = analysis.curves_with_ci(_curves([[0.0, 1.0, 0.0]]), "episode/success", smooth=2)
    np.testing.assert_allclose(ci["mean"], [0.0, 0.5, 0.5])


def test_steps_to_threshold_of_a_known_curve():
    curve = _curves([[0.0, 0.2, 0.6, 0.9, 1.0, 1.0]])
    # rolling means over 2: nan, 0.1, 0.4, 0.75, 0.95, 1.0 -> first >= 0.9 at the 5th: 500 steps
    assert analysis.steps_to_threshold(curve, "episode/success", 0.9, window=2) == 500
    # window 1: the raw curve reaches 0.9 at the 4th iteration
    assert analysis.steps_to_threshold(curve, "episode/success", 0.9, window=1) == 400
    assert analysis.steps_to_threshold(curve, "episode/success", 1.01, window=2) == math.inf


def test_threshold_table_counts_finished_misses_as_never_and_leaves_running_ones_out():
    curves = _curves([[0.95, 0.95, 0.95], [0.0, 0.0, 0.0], [0.1, 0.1, 0.1]], task="door")
    # seed 0 reaches 0.9 at 100 steps (window 1); seed 1 finished without; seed 2 still training
    table = analysis.threshold_table(curves, thresholds={"door": 0.9}, window=1,
                                     finished={"phase1/door/vices/s0", "phase1/door/vices/s1"})
    row = table.iloc[0]
    assert row["reached"] == "1/2"
    assert row["steps_mean"] == math.inf
    np.testing.assert_allclose(row["final_mean"], (0.95 + 0.0 + 0.1) / 3)
    assert row["n_seeds"] == 3


def _evals(cells):
    """cells: {(phase, robot, seed): [success per episode]} -> an evaluations table."""
    rows = []
    for (phase, robot, seed), values in cells.items():
        for e, v in enumerate(values):
            rows.append({"phase": phase, "task": "path_following", "action_space": "vices",
                         "robot": robot, "train_seed": seed, "episode": e, "success": v,
                         "energy": 100.0 * (seed + 1) * (0.8 if phase == "phase2" else 1.0)})
    return pd.DataFrame(rows)


def test_transfer_table_range_over_seeds():
    ev = _evals({("phase1", "panda", 0): [1.0, 1.0], ("phase1", "panda", 1): [0.5, 0.5],
                 ("phase1", "sawyer", 0): [0.0, 1.0], ("phase1", "sawyer", 1): [0.25, 0.25]})
    t = analysis.transfer_table(ev).set_index("robot")
    assert t.loc["panda", ["mean", "low", "high"]].tolist() == [0.75, 0.5, 1.0]
    assert t.loc["sawyer", ["mean", "low", "high"]].tolist() == [0.375, 0.25, 0.5]
    assert t.loc["panda", "n_seeds"] == 2 and t.loc["panda", "episodes"] == 4


def test_transfer_kept_is_the_median_ratio_per_family_and_seed_set():
    def cell(space, task, panda, sawyer):
        return [{"task": task, "action_space": space, "robot": "panda", "mean": panda},
                {"task": task, "action_space": space, "robot": "sawyer", "mean": sawyer}]
    rows = [*cell("vices", "door", 1.0, 0.9), *cell("ee_high", "door", 0.8, 0.4),
            *cell("ee_medium", "door", 0.5, 0.5), *cell("joint_torque", "door", 0.0, 0.1),
            *cell("joint_position", "door", 1.0, 0.25)]
    t1 = pd.DataFrame(rows).assign(seed_set="a")
    t2 = pd.DataFrame(cell("vices", "wiping", 0.5, 0.25)).assign(seed_set="b")
    kept = analysis.transfer_kept(pd.concat([t1, t2]), by=("seed_set",))
    got = {(r.family, r.seed_set): (r.kept, r.cells, r.no_ratio) for r in kept.itertuples()}
    # end-effector in a: ratios 0.9, 0.5, 1.0 -> median 0.9; joint: 0.25 (torque has no ratio)
    assert got == {("end-effector", "a"): (0.9, 3, 0), ("joint", "a"): (0.25, 1, 1),
                   ("end-effector", "b"): (0.5, 1, 0)}
    assert analysis.transfer_kept(pd.DataFrame()).empty
    # a cell on one arm only has no ratio and no row
    assert analysis.transfer_kept(t1[t1.robot == "panda"]).empty


def test_energy_phase_table_relative_change():
    # energy 100 -> 80 (seed 0) and 200 -> 160 (seed 1): -20 % each; seed 2 only in phase 1
    ev = _evals({("phase1", "panda", 0): [1.0], ("phase1", "panda", 1): [1.0],
                 ("phase1", "panda", 2): [1.0], ("phase2", "panda", 0): [1.0],
                 ("phase2", "panda", 1): [0.5]})
    row = analysis.energy_phase_table(ev).iloc[0]
    np.testing.assert_allclose([row["energy_change"], row["change_ci_low"], row["change_ci_high"]],
                               [-0.2, -0.2, -0.2])
    assert (row["n_seeds_before"], row["n_seeds_both"]) == (3, 2)
    np.testing.assert_allclose(row["energy_after"], 120.0)
    np.testing.assert_allclose(row["success_after"], 0.75)
    # both sides over the same seeds (0 and 1), so the bars agree with the change
    np.testing.assert_allclose(row["energy_before"], 150.0)
    np.testing.assert_allclose(row["energy_change_abs"], -30.0)  # -20 and -40 N m s
    half = 12.7062 * np.std([-20.0, -40.0], ddof=1) / np.sqrt(2)
    np.testing.assert_allclose([row["abs_t_low"], row["abs_t_high"]], [-30 - half, -30 + half],
                               rtol=1e-5)


def test_stiffness_rise_on_the_next_via_points_axis():
    from vicesbook.tasks.path_following import VIA_OFFSETS
    n = 40
    trace = pd.DataFrame({"kp_x": np.full(n, 50.0), "kp_y": np.full(n, 80.0),
                          "kp_z": np.full(n, 100.0), "hits": np.zeros(n, int)})
    # via-point 0 hit at step 10: the next (1) lies along z (dz = -0.2 m); kp_z 100 -> 200
    trace.loc[10, "hits"] = 1
    trace.loc[11:, "kp_z"] = 200.0
    assert analysis.stiffness_rise(trace, VIA_OFFSETS, window=5) == pytest.approx(100.0)
    # via-point 1 hit at step 25: the next (2) lies along y (dy = -0.3 m); kp_y 80 -> 20
    trace.loc[25, "hits"] = 1
    trace.loc[26:, "kp_y"] = 20.0
    assert analysis.stiffness_rise(trace, VIA_OFFSETS, window=5) == pytest.approx((100 - 60) / 2)
    # via-points 2 and 3 both passed in step 30: no via-point is left to head for, so the
    # step adds nothing (the statistic looks at the next via-point not yet passed)
    trace.loc[30, "hits"] = 2
    trace.loc[31:, "kp_z"] = 0.0
    value = analysis.stiffness_rise(trace, VIA_OFFSETS, window=5)
    assert value == pytest.approx((100 - 60) / 2)
    assert math.isnan(analysis.stiffness_rise(trace.assign(hits=0), VIA_OFFSETS))


def test_overlay_stiffness_bar_heights():
    frame = np.full((90, 60, 3), 255, np.uint8)
    out = analysis.overlay_stiffness(frame, np.array([300.0, 150.0, 0.0]), kp_max=300.0)
    assert frame.min() == 255  # the input is not changed
    full = 90 // 3
    x_bar = out[90 - 4 - full:90 - 4, 4]
    assert (x_bar == [220, 50, 50]).all()  # full stiffness: the whole bar
    y_col = out[:, 4 + 9]
    assert (y_col == [50, 180, 50]).all(axis=1).sum() == 15  # half the bar
    assert not (out[:, 4 + 18] == [50, 90, 220]).all(axis=1).any()  # zero: no bar


def _campaign_copy(tmp_path, runs):
    """A campaign folder with the real plan and fake run directories {run_id: metrics rows}."""
    shutil.copy(plan_path(), tmp_path / "plan.toml")
    for run_id, values in runs.items():
        phase, task, space, seed = run_id.split("/")
        d = tmp_path / "runs" / phase / task / space / seed
        d.mkdir(parents=True)
        pd.DataFrame({"iteration": range(1, len(values) + 1),
                      "env_steps": [4000 * (i + 1) for i in range(len(values))],
                      "episode/success": values, "episode/return": values,
                      "task": task, "robot": "panda", "action_space": space,
                      "seed": int(seed[1:])}).to_csv(d / "metrics.csv", index=False)
    return tmp_path


def test_load_campaign_tables_rebuilds_when_stale_and_reads_fresh_csvs(tmp_path):
    root = _campaign_copy(tmp_path, {"phase1/door/vices/s0": [0.1, 0.5, 0.9]})
    tables = analysis.load_campaign_tables(root)
    assert tables.source == "runs"  # no CSVs yet: rebuilt in memory, nothing written
    assert not (root / "curves.csv").exists()
    assert list(tables.curves["episode/success"]) == [0.1, 0.5, 0.9]
    assert tables.evaluations.empty
    # the plan's ablation, door and wiping x 8 statistics, with no evaluated run on a side yet
    assert len(tables.ablation) == 16 and (tables.ablation["ablation_n"] == 0).all()
    regenerate_tables(load_plan(root / "plan.toml", root))
    assert analysis.tables_are_fresh(root)
    read = analysis.load_campaign_tables(root)
    assert read.source == "csv"
    pd.testing.assert_frame_equal(read.ablation[["task", "statistic", "robot", "base_n"]],
                                  tables.ablation[["task", "statistic", "robot", "base_n"]])
    # tables written before ablation.csv existed: read as they are, the ablation computed
    (root / "ablation.csv").unlink()
    assert analysis.tables_are_fresh(root)
    old = analysis.load_campaign_tables(root, rebuild=False)
    assert old.source == "csv" and len(old.ablation) == 16
    # findings written by older code, without the provisional verdict, are rebuilt
    findings_csv = root / "findings.csv"
    pd.read_csv(findings_csv).drop(columns="provisional").to_csv(findings_csv, index=False)
    assert analysis.tables_are_fresh(root)
    tables = analysis.load_campaign_tables(root)
    assert tables.source == "runs" and "provisional" in tables.findings
    assert "provisional" not in analysis.load_campaign_tables(root, rebuild=False).findings
    metrics = root / "runs/phase1/door/vices/s0/metrics.csv"
    later = (root / "curves.csv").stat().st_mtime + 10
    os.utime(metrics, (later, later))  # the run moved on after the tables were written
    assert not analysis.tables_are_fresh(root)
    assert analysis.load_campaign_tables(root).source == "runs"


def test_find_run_prefers_a_finished_run(tmp_path):
    root = _campaign_copy(tmp_path, {"phase1/door/vices/s0": [0.1, 0.2],
                                     "phase1/door/vices/s1": [0.1, 0.2, 0.3]})
    plan = load_plan(root / "plan.toml", root)
    assert analysis.find_run(plan, "phase1", "door", "vices") is None  # no checkpoints
    for s in ("s0", "s1"):
        (root / f"runs/phase1/door/vices/{s}/checkpoint.pt").write_bytes(b"")
    path, label = analysis.find_run(plan, "phase1", "door", "vices")
    assert path.name == "s1" and "12,000 env steps" in label and "partial" in label
    (root / "runs/phase1/door/vices/s0/done.json").write_text("{}")
    path, label = analysis.find_run(plan, "phase1", "door", "vices")
    assert path.name == "s0" and "finished" in label
    # both finished: the more env steps (s1: 12,000), while neither is evaluated ...
    (root / "runs/phase1/door/vices/s1/done.json").write_text("{}")
    (root / "runs/phase1/door/vices/s0/eval_panda.csv").write_text("")  # empty: not evaluated
    assert analysis.find_run(plan, "phase1", "door", "vices")[0].name == "s1"
    # ... but the best Panda evaluation before the env steps
    for s, success in (("s0", [1.0, 0.9]), ("s1", [0.5, 0.5])):
        pd.DataFrame({"success": success}).to_csv(
            root / f"runs/phase1/door/vices/{s}/eval_panda.csv", index=False)
    path, label = analysis.find_run(plan, "phase1", "door", "vices")
    assert path.name == "s0" and label.endswith("finished, Panda evaluation success 0.95")
    assert analysis.find_run(plan, "phase1", "door", "vices", seed=1)[0].name == "s1"


def test_policy_trace_decodes_the_vices_gains():
    from vicesbook.tasks import make
    from vicesbook.tasks.path_following import scripted_policy
    env = make("path_following", "panda", "vices", seed=0)
    trace = analysis.policy_trace(lambda obs: scripted_policy(env), env, max_steps=30)
    assert len(trace) == 30
    np.testing.assert_allclose(trace[["kp_x", "kp_y", "kp_z"]], 150.0)  # the scripted gains
    np.testing.assert_allclose(trace["kp_dx_y"], 150.0 * trace["dx_y"])
    assert trace["hits"].sum() == env.task.n_hit >= 1  # it reaches the first via-point


def test_plot_findings_draws_one_panel_per_claim_and_says_when_there_is_no_data():
    import matplotlib
    matplotlib.use("Agg")
    claims = pd.DataFrame({"claim": [1, 2, 3], "statistic": ["eval_success"] * 3,
                           "verdict": ["reproduced", "insufficient data", "not reproduced"]})
    values = pd.DataFrame({"claim": [1, 1, 3], "statistic": ["eval_success"] * 3,
                           "action_space": ["vices", "ee_low", "vices"], "robot": "panda",
                           "mean": [0.98, 0.2, 0.5], "ci_low": [0.96, 0.1, 0.4],
                           "ci_high": [1.0, 0.3, 0.6], "n": [3, 3, 3]})
    fig = plots.plot_findings(claims, values, columns=2)
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert len(shown) == 3
    assert [len(ax.patches) for ax in shown] == [2, 0, 1]
    assert any(t.get_text() == "no data yet" for t in shown[1].texts)
    assert shown[1].get_title() == "claim 2: insufficient data"  # no verdict so far either
    # a claim short of seeds that leans one way says so under its verdict
    leaning = claims.assign(provisional=["reproduced", "not reproduced", "not reproduced"])
    fig = plots.plot_findings(leaning, values, columns=2)
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == [
        "claim 1: reproduced", "claim 2: insufficient data\n(so far: not reproduced)",
        "claim 3: not reproduced"]
    np.testing.assert_allclose([p.get_height() for p in shown[0].patches], [0.98, 0.2])


def test_plot_ablation_draws_both_profiles_at_their_means_and_cis_and_marks_never():
    import matplotlib
    matplotlib.use("Agg")
    sides = {"base_profile": "paper", "ablation_profile": "vicesbook", "task": "door",
             "action_space": "vices", "robot": "panda"}
    table = pd.DataFrame([
        {**sides, "statistic": "eval_success", "base_mean": 0.9, "base_ci_low": 0.8,
         "base_ci_high": 0.95, "base_n": 3, "ablation_mean": 0.7, "ablation_ci_low": 0.6,
         "ablation_ci_high": 0.85, "ablation_n": 3, "diff_mean": -0.2, "diff_ci_low": -0.3,
         "diff_ci_high": -0.05},
        {**sides, "statistic": "steps_to_level", "base_mean": 2e5, "base_ci_low": 1e5,
         "base_ci_high": 3e5, "base_n": 3, "ablation_mean": math.inf,
         "ablation_ci_low": math.nan, "ablation_ci_high": math.nan, "ablation_n": 2,
         "diff_mean": math.nan, "diff_ci_low": math.nan, "diff_ci_high": math.nan}])
    fig = plots.plot_ablation(table)
    success, steps = fig.axes
    bars = [(c[0].get_xydata().tolist(), c[2][0].get_segments()[0].tolist())
            for c in success.containers]
    assert bars == [([[0.0, 0.9]], [[0.0, 0.8], [0.0, 0.95]]),
                    ([[1.0, 0.7]], [[1.0, 0.6], [1.0, 0.85]])]
    assert success.get_title() == "success\ndifference -0.2\n[-0.3, -0.05]"
    assert [t.get_text() for t in success.get_xticklabels()] == ["paper\nn=3", "vicesbook\nn=3"]
    # the vicesbook run never reached the level: no point, "never", no difference
    assert len(steps.containers) == 1
    assert steps.containers[0][0].get_xydata().tolist() == [[0.0, 2e5]]
    assert [t.get_text() for t in steps.texts] == ["never"]
    assert steps.get_title() == "steps to level\ndifference -\n"
    with pytest.raises(ValueError, match="ablation table is empty"):
        plots.plot_ablation(pd.DataFrame())


def test_seed_sets_read_each_column_and_keep_the_presets_apart():
    plan = load_plan()
    sets = analysis.seed_sets(plan)
    names = [s["name"] for s in sets]
    assert names[0] == "tranche 1, seeds 0-2" and sets[0]["seeds"] == [0, 1, 2]
    assert names[1:] == [c["name"] for c in plan.data["tranche2"]["columns"]]
    lineage = next(s for s in sets if s["phases"])
    # seeds 0 and 3 of paper_text (phase1, phase2) and seed 0 of lineage (lineage_phase1, 2)
    ev = pd.concat([_evals({(p, "panda", s): [1.0]}) for p, s in
                    [("phase1", 0), ("phase2", 0), ("phase1", 3), ("phase2", 3),
                     ("lineage_phase1", 0), ("lineage_phase2", 0)]], ignore_index=True)
    first = analysis.in_seed_set(ev, sets[0], sets)
    assert sorted(zip(first["phase"], first["train_seed"])) == [("phase1", 0), ("phase2", 0)]
    new = analysis.in_seed_set(ev, sets[1], sets)
    assert sorted(zip(new["phase"], new["train_seed"])) == [("phase1", 3), ("phase2", 3)]
    assert len(analysis.in_seed_set(ev, sets[2], sets)) == 4  # paper_text 0-4: no lineage row
    lin = analysis.in_seed_set(ev, lineage, sets)
    # the lineage tables renamed to the claims' phases, so the same functions read them
    assert sorted(zip(lin["phase"], lin["train_seed"])) == [("phase1", 0), ("phase2", 0)]
    stacked = analysis.by_seed_set(ev, analysis.energy_phase_table, plan)
    assert stacked.groupby("seed_set")["n_seeds_both"].sum().to_dict() == {
        names[0]: 1, names[1]: 1, names[2]: 2, lineage["name"]: 1}


def test_energy_change_per_seed_is_the_table_s_mean():
    ev = _evals({("phase1", "panda", 0): [1.0], ("phase1", "panda", 1): [1.0],
                 ("phase1", "panda", 2): [1.0], ("phase2", "panda", 0): [1.0],
                 ("phase2", "panda", 1): [0.5]})
    seeds = analysis.energy_change_per_seed(ev)
    assert seeds["train_seed"].tolist() == [0, 1]  # seed 2 has no phase 2
    np.testing.assert_allclose(seeds["energy_change_abs"], [-20.0, -40.0])
    np.testing.assert_allclose(seeds["energy_change_abs"].mean(),
                               analysis.energy_phase_table(ev).iloc[0]["energy_change_abs"])

"""Loading and aggregation of the campaign's results, and the runs and rollouts that notebooks
03-06 open; their figures are :mod:`vicesbook.campaign.plots`.

Every number here is computed from ``data/campaign/`` (or from a run a notebook starts), and every
figure says its n. The conventions follow the campaign's (:mod:`vicesbook.campaign.findings`):

* a *run* is one ``phase / task / action_space / seed``; per run a statistic gives one number;
* across seeds the value is the mean with a percentile-bootstrap 95 % CI over seeds
  (:func:`vicesbook.experiments.stats.bootstrap_ci`: seeds resampled with replacement; the
  CI of identical seeds, or of one seed, is that value);
* steps-to-threshold is the campaign's ``steps_to_level``: the env steps at which the rolling
  mean over ``window`` iterations of a training curve first reaches the level (inf if never).

Loading: :func:`load_campaign_tables` reads ``runs.csv``, ``curves.csv``, ``evaluations.csv``,
``findings.csv``, ``findings_values.csv`` and ``ablation.csv`` when they are newer than every
run file, and
otherwise rebuilds them *in memory* from the run directories (nothing is written).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from vicesbook.campaign.findings import _Data, ablation, findings
from vicesbook.campaign.plan import Plan, load_plan
from vicesbook.campaign.tables import runs_table
from vicesbook.experiments.stats import bootstrap_ci
from vicesbook.paths import campaign_dir

SPACES = ("joint_torque", "joint_velocity", "joint_position", "joint_impedance",
          "ee_low", "ee_medium", "ee_high", "vices")  # the paper's order; labels of every plot
TASKS = ("path_following", "door", "wiping")
EE_SPACES = ("ee_low", "ee_medium", "ee_high", "vices")  # the end-effector family of SPACES
# Success levels of the steps-to-threshold tables: door 0.9 and wiping 0.5 are the plan's claims
# 4 and 7 (data/campaign/plan.toml); path following: 0.95 of the via-points, claim 1's level.
THRESHOLDS = {"path_following": 0.95, "door": 0.9, "wiping": 0.5}
# and ablation.csv, which came later: a folder of older tables has none (its ablation is computed)
TABLES = ("runs", "curves", "evaluations", "findings", "findings_values")
RUN_FILES = ("metrics.csv", "done.json", "skipped.json", "failed.json", "eval_*.csv",
             "failed_eval_*.json", "stiffness_rise.json")


# -- loading ----------------------------------------------------------------------------------
@dataclass
class CampaignTables:
    """The campaign's tables (DataFrames, empty when there is nothing yet) and where they came
    from: ``source`` is ``"csv"`` (the committed tables were fresh) or ``"runs"`` (rebuilt in
    memory from the run directories)."""

    runs: pd.DataFrame
    curves: pd.DataFrame
    evaluations: pd.DataFrame
    findings: pd.DataFrame
    findings_values: pd.DataFrame
    plan: Plan
    source: str
    ablation: pd.DataFrame = field(default_factory=pd.DataFrame)  # findings.ablation's table

    def describe(self) -> str:
        """One line: how many runs have curves, are finished, are evaluated."""
        r = self.runs
        with_curves = 0 if self.curves.empty else self.curves["run"].nunique()
        done = int((r["state"] == "done").sum()) if "state" in r else 0
        evaluated = 0 if self.evaluations.empty else self.evaluations["run"].nunique()
        return (f"campaign tables ({self.source}): {len(r)} planned runs, {with_curves} with "
                f"training curves, {done} finished, {evaluated} evaluated")


def _newest_run_file(runs_dir: Path) -> float:
    newest = 0.0
    for pattern in RUN_FILES:
        for path in runs_dir.glob(f"*/*/*/s*/{pattern}"):
            newest = max(newest, path.stat().st_mtime)
    return newest


def tables_are_fresh(root: str | Path | None = None) -> bool:
    """Whether every table CSV exists and is newer than the plan and every run file."""
    root = Path(root) if root else campaign_dir()
    paths = [root / f"{name}.csv" for name in TABLES]
    if not all(p.exists() for p in paths):
        return False
    oldest = min(p.stat().st_mtime for p in paths)
    plan = load_plan(root / "plan.toml", root)
    return oldest >= max(_newest_run_file(plan.runs_dir), (root / "plan.toml").stat().st_mtime)


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:
        return pd.DataFrame()


def load_campaign_tables(root: str | Path | None = None, rebuild: bool | None = None
                         ) -> CampaignTables:
    """The campaign's six tables, from ``root`` (default ``data/campaign``); a folder written
    before ``ablation.csv`` existed gets its ablation computed from the run directories.

    ``rebuild``: None reads the CSVs if :func:`tables_are_fresh` (and the findings have their
    ``provisional`` column), else rebuilds them in memory from the run directories (the same
    functions ``campaign tables`` uses, nothing written);
    True always rebuilds; False always reads the CSVs (error if one is missing). The
    environment variable ``VICESBOOK_CAMPAIGN`` names another campaign folder (a copy, or a
    cluster's results) for the notebooks.
    """
    root = Path(root or os.environ.get("VICESBOOK_CAMPAIGN") or campaign_dir())
    plan = load_plan(root / "plan.toml", root)
    told = rebuild
    if rebuild is None:
        rebuild = not tables_are_fresh(root)
    if not rebuild:
        t = {name: _read_csv(root / f"{name}.csv") for name in TABLES}
        oldest = min((root / f"{name}.csv").stat().st_mtime for name in TABLES)
        path = root / "ablation.csv"  # read where written with the others, else computed
        t["ablation"] = (_read_csv(path) if path.exists() and path.stat().st_mtime >= oldest
                         else ablation(plan))
        # findings written by code older than the provisional verdict: rebuild unless told not to
        if told is False or t["findings"].empty or "provisional" in t["findings"]:
            return CampaignTables(**t, plan=plan, source="csv")
    data = _Data(plan)
    claims, values = findings(plan, data)
    return CampaignTables(runs=runs_table(plan), curves=data.curves,
                          evaluations=data.evals,
                          findings=claims, findings_values=values, plan=plan, source="runs",
                          ablation=ablation(plan, data))


def no_data(what: str) -> None:
    """Print the standard message of a cell whose data has not arrived yet."""
    print(f"No data yet: {what}. This cell fills in as the campaign (data/campaign/) runs; "
          "re-run the notebook later.")


# -- aggregation over seeds --------------------------------------------------------------------
def select(table: pd.DataFrame, **equal) -> pd.DataFrame:
    """Rows of ``table`` whose columns equal the given values (a missing column: no rows)."""
    if table.empty:
        return table
    mask = np.ones(len(table), bool)
    for col, value in equal.items():
        if col not in table:
            return table.iloc[:0]
        mask &= (table[col] == value).to_numpy()
    return table[mask]


def seed_ci(values: Iterable[float], confidence: float = 0.95, samples: int = 10_000,
            seed: int = 0) -> dict:
    """``{mean, ci_low, ci_high, n}`` of per-seed values (the campaign's bootstrap)."""
    with np.errstate(invalid="ignore"):  # inf values (never reached): mean inf, CI inf/nan
        mean, lo, hi, n = bootstrap_ci(list(values), confidence, samples, seed)
    return {"mean": mean, "ci_low": lo, "ci_high": hi, "n": n}


def curves_with_ci(curves: pd.DataFrame, column: str, by: tuple[str, ...] = ("task",
                   "action_space"), x: str = "env_steps", smooth: int = 1,
                   confidence: float = 0.95, samples: int = 2_000) -> pd.DataFrame:
    """Mean and bootstrap CI over seeds of a training curve, at every ``x``.

    ``curves``: one row per run and iteration (``curves.csv``: columns ``by``, ``seed``, ``x``,
    ``column``). Each seed's curve is first smoothed by a rolling mean over ``smooth``
    iterations. Returns one row per group and ``x``: the ``by`` columns, ``x``, ``mean``,
    ``ci_low``, ``ci_high`` and ``n`` (seeds with a value there: runs still training stop
    early, so n can fall along the curve).
    """
    cols = [*by, "seed", x, column]
    if curves.empty or column not in curves:
        return pd.DataFrame(columns=[*by, x, "mean", "ci_low", "ci_high", "n"])
    data = curves[cols].dropna(subset=[column]).sort_values([*by, "seed", x]).copy()
    data["value"] = data.groupby([*by, "seed"])[column].transform(
        lambda s: s.rolling(smooth, min_periods=1).mean())
    rows = []
    for key, g in data.groupby([*by, x], sort=True):
        rows.append({**dict(zip([*by, x], key)),
                     **seed_ci(g["value"], confidence, samples)})
    return pd.DataFrame(rows)


def steps_to_threshold(curve: pd.DataFrame, column: str, level: float, window: int = 5,
                       x: str = "env_steps") -> float:
    """Env steps at which the rolling mean over ``window`` iterations of one run's ``column``
    first reaches ``level`` (the campaign's ``steps_to_level``); inf if it never does."""
    g = curve.sort_values(x)
    smooth = g[column].rolling(window, min_periods=window).mean().to_numpy()
    hit = np.flatnonzero(smooth >= level)
    return float(g[x].iloc[hit[0]]) if hit.size else math.inf


def threshold_table(curves: pd.DataFrame, evaluations: pd.DataFrame | None = None,
                    column: str = "episode/success", thresholds: dict | None = None,
                    window: int = 5, final_window: int = 10, phase: str = "phase1",
                    finished: Iterable[str] = ()) -> pd.DataFrame:
    """Per task and action space: steps to reach the task's success threshold, final training
    success and (if evaluated) Panda evaluation success, each with its bootstrap CI over seeds.

    ``finished``: ids of finished runs; a run that is still training and has not reached the
    threshold is left out of the steps statistic (it may still get there), a finished one that
    never did counts as inf. Columns: ``steps_*`` (mean / ci_low / ci_high), ``reached`` (seeds
    that reached the level / seeds counted), ``final_*`` (mean over the last ``final_window``
    iterations), ``eval_*`` (mean per-episode success of the Panda evaluation) and their ``n``.
    """
    thresholds = thresholds or THRESHOLDS
    finished = set(finished)
    curves = select(curves, phase=phase) if "phase" in curves else curves
    rows = []
    if curves.empty:
        return pd.DataFrame()
    for (task, space), g in curves.groupby(["task", "action_space"]):
        level = thresholds.get(task, 0.9)
        steps, final = [], []
        for seed, run in g.groupby("seed"):
            s = steps_to_threshold(run, column, level, window)
            run_id = f"{phase}/{task}/{space}/s{int(seed)}"
            if math.isfinite(s) or run_id in finished:
                steps.append(s)
            final.append(float(run.sort_values("env_steps")[column].tail(final_window).mean()))
        st, fi = seed_ci(steps), seed_ci(final)
        row = {"task": task, "action_space": space, "level": level,
               "steps_mean": st["mean"], "steps_ci_low": st["ci_low"],
               "steps_ci_high": st["ci_high"],
               "reached": f"{sum(math.isfinite(v) for v in steps)}/{len(steps)}",
               "final_mean": fi["mean"], "final_ci_low": fi["ci_low"],
               "final_ci_high": fi["ci_high"], "n_seeds": fi["n"]}
        if evaluations is not None and not evaluations.empty:
            ev = select(evaluations, phase=phase, task=task, action_space=space, robot="panda")
            e = seed_ci(ev.groupby("train_seed")["success"].mean()) if not ev.empty else \
                seed_ci([])
            row.update(eval_mean=e["mean"], eval_ci_low=e["ci_low"], eval_ci_high=e["ci_high"],
                       eval_n_seeds=e["n"], eval_episodes=len(ev))
        rows.append(row)
    out = pd.DataFrame(rows)
    out["action_space"] = pd.Categorical(out["action_space"], SPACES, ordered=True)
    return out.sort_values(["task", "action_space"]).reset_index(drop=True)


def per_seed(evaluations: pd.DataFrame, value: str, by: tuple[str, ...] = ("phase", "task",
             "action_space", "robot")) -> pd.DataFrame:
    """Per run (``by`` + ``train_seed``): the mean of ``value`` over its evaluation episodes
    and the number of episodes."""
    if evaluations.empty or value not in evaluations:
        return pd.DataFrame(columns=[*by, "train_seed", value, "episodes"])
    g = evaluations.groupby([*by, "train_seed"])[value]
    return pd.concat([g.mean(), g.size().rename("episodes")], axis=1).reset_index()


def seed_sets(plan: Plan | None = None) -> list[dict]:
    """The seed sets the findings read, in order: tranche 1 (the plan's ``defaults.seeds``,
    phases by name), then each of ``[[tranche2.columns]]``. Each is a dict: ``name``,
    ``seeds``, ``phases`` (a claim's phase -> the phase table it reads; empty: the same name),
    ``unseen``."""
    from vicesbook.campaign.revised import columns
    plan = plan or load_plan()
    seeds = list(plan.seeds)
    first = {"name": f"tranche 1, seeds {seeds[0]}-{seeds[-1]}", "seeds": seeds, "phases": {},
             "unseen": True}
    return [first, *({"name": c["name"], "seeds": list(c["seeds"]),
                      "phases": dict(c.get("phases", {})), "unseen": bool(c.get("unseen"))}
                     for c in columns(plan))]


def in_seed_set(frame: pd.DataFrame, seed_set: dict, sets: list[dict],
                seed_column: str = "train_seed") -> pd.DataFrame:
    """The rows of ``frame`` (with ``phase`` and ``seed_column``) that ``seed_set`` reads, their
    phases renamed to the claims' names (``lineage_phase1`` -> ``phase1``), and a ``seed_set``
    column. A set without a phase map reads no phase that another set maps (``sets``: all of
    them, from :func:`seed_sets`), so the paper_text sets never read the lineage tables."""
    if frame.empty:
        return frame.assign(seed_set=pd.Series(dtype=str))
    mapped = {table for s in sets for table in s["phases"].values()}
    if seed_set["phases"]:
        rename = {table: claim for claim, table in seed_set["phases"].items()}
        rows = frame[frame["phase"].isin(list(rename))]
    else:
        rename = {}
        rows = frame[~frame["phase"].isin(list(mapped))]
    rows = rows[rows[seed_column].isin(seed_set["seeds"])]
    return rows.assign(phase=rows["phase"].replace(rename), seed_set=seed_set["name"])


def by_seed_set(frame: pd.DataFrame, fn: Callable[[pd.DataFrame], pd.DataFrame],
                plan: Plan | None = None, seed_column: str = "train_seed") -> pd.DataFrame:
    """``fn`` applied to each seed set's rows (:func:`in_seed_set`), the results stacked with a
    ``seed_set`` column, in :func:`seed_sets` order (a set with no rows gives no rows)."""
    sets = seed_sets(plan)
    parts = []
    for s in sets:
        rows = in_seed_set(frame, s, sets, seed_column)
        if not rows.empty:
            parts.append(fn(rows.drop(columns="seed_set")).assign(seed_set=s["name"]))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def transfer_table(evaluations: pd.DataFrame, value: str = "success",
                   phase: str = "phase1") -> pd.DataFrame:
    """Per task, action space and robot: the mean over seeds of each run's mean ``value``, the
    range over seeds (``low``, ``high``: min and max), ``n_seeds`` and ``episodes``."""
    runs = per_seed(select(evaluations, phase=phase), value)
    if runs.empty:
        return pd.DataFrame(columns=["task", "action_space", "robot", "mean", "low", "high",
                                     "n_seeds", "episodes"])
    agg = runs.groupby(["task", "action_space", "robot"]).agg(
        mean=(value, "mean"), low=(value, "min"), high=(value, "max"),
        n_seeds=("train_seed", "nunique"), episodes=("episodes", "sum")).reset_index()
    return agg


def transfer_kept(transfer: pd.DataFrame, by: tuple[str, ...] = ()) -> pd.DataFrame:
    """Per action-space family (``end-effector``: :data:`EE_SPACES`, ``joint``) and ``by``
    (e.g. ``("seed_set",)`` on a :func:`by_seed_set` stack of :func:`transfer_table`): the
    median over cells (task, action space) of the Sawyer's mean success over the Panda's
    (``kept``), the cells it is over, and ``no_ratio``: cells whose Panda success is 0 (no
    ratio; left out of the median, counted here). A cell needs both arms."""
    cols = ["family", *by, "kept", "cells", "no_ratio"]
    if transfer.empty:
        return pd.DataFrame(columns=cols)
    two = transfer[transfer["robot"].isin(["panda", "sawyer"])]
    wide = two.pivot_table(index=[*by, "task", "action_space"], columns="robot",
                           values="mean").reset_index()
    if not {"panda", "sawyer"} <= set(wide.columns):
        return pd.DataFrame(columns=cols)
    wide = wide.dropna(subset=["panda", "sawyer"])
    wide["family"] = np.where(wide["action_space"].isin(EE_SPACES), "end-effector", "joint")
    wide["no_ratio"] = wide["panda"] == 0
    wide["kept"] = (wide["sawyer"] / wide["panda"].where(~wide["no_ratio"]))
    out = wide.groupby(["family", *by], sort=False).agg(
        kept=("kept", "median"), cells=("kept", "count"), no_ratio=("no_ratio", "sum"))
    return out.reset_index()[cols]


def energy_phase_table(evaluations: pd.DataFrame, task: str = "path_following",
                       before: str = "phase1", after: str = "phase2",
                       robot: str = "panda") -> pd.DataFrame:
    """Per action space: evaluation energy and success before and after the energy penalty,
    every column over the same seeds, those evaluated in both phases (a phase-1 seed whose
    phase 2 was skipped is left out of both sides): means, the relative energy change with its
    bootstrap CI over seeds (tranche 1's ``energy_change``), the absolute change (N m s,
    tranche 2's ``energy_change_abs``) with its Student-t interval, and n."""
    from vicesbook.experiments.stats import t_interval
    ev = select(evaluations, task=task, robot=robot)
    runs = per_seed(ev, "energy").merge(per_seed(ev, "success"),
                                        on=["phase", "task", "action_space", "robot",
                                            "train_seed", "episodes"])
    rows = []
    for space, g in runs.groupby("action_space"):
        b = g[g.phase == before].set_index("train_seed")
        a = g[g.phase == after].set_index("train_seed")
        both = b.index.intersection(a.index)
        change = ((a.loc[both, "energy"] - b.loc[both, "energy"]) / b.loc[both, "energy"])
        c = seed_ci(change)
        absolute = a.loc[both, "energy"] - b.loc[both, "energy"]
        t_mean, t_low, t_high, _ = t_interval(list(absolute))
        same = (lambda frame, col: frame.loc[both, col].mean() if len(both) else math.nan)
        rows.append({"action_space": space, "energy_before": same(b, "energy"),
                     "energy_after": same(a, "energy"),
                     "success_before": same(b, "success"), "success_after": same(a, "success"),
                     "energy_change": c["mean"], "change_ci_low": c["ci_low"],
                     "change_ci_high": c["ci_high"], "energy_change_abs": t_mean,
                     "abs_t_low": t_low, "abs_t_high": t_high, "n_seeds_before": len(b),
                     "n_seeds_both": len(both)})
    return pd.DataFrame(rows)


def energy_change_per_seed(evaluations: pd.DataFrame, task: str = "path_following",
                           before: str = "phase1", after: str = "phase2",
                           robot: str = "panda") -> pd.DataFrame:
    """The values behind :func:`energy_phase_table`'s ``energy_change_abs``: per action space
    and seed evaluated in both phases, the evaluation energy before and after, and the change
    (after - before, N m s)."""
    ev = select(evaluations, task=task, robot=robot)
    runs = per_seed(ev, "energy")
    b = runs[runs.phase == before].set_index(["action_space", "train_seed"])["energy"]
    a = runs[runs.phase == after].set_index(["action_space", "train_seed"])["energy"]
    both = pd.concat([b.rename("energy_before"), a.rename("energy_after")], axis=1,
                     join="inner").reset_index()
    return both.assign(energy_change_abs=both["energy_after"] - both["energy_before"])


def stiffness_rise(trace: pd.DataFrame, via_points: np.ndarray, window: int = 10,
                   axes: tuple[str, ...] = ("kp_x", "kp_y", "kp_z")) -> float:
    """The statistic of the campaign's claim 10 on one episode of a :func:`policy_trace`:
    :func:`vicesbook.experiments.evaluate.stiffness_rise` (the campaign's definition) applied to
    this trace's columns (``axes`` for the stiffness, ``hits`` via-points passed per step)."""
    from vicesbook.experiments.evaluate import stiffness_rise as campaign_statistic

    steps = pd.DataFrame({"episode": 0, "step": np.arange(len(trace)),
                          "n_hit": np.cumsum(trace["hits"].to_numpy())})
    for i, name in enumerate(axes):
        steps[f"stiffness_{i}"] = trace[name].to_numpy()
    return campaign_statistic(steps, np.asarray(via_points), window)


# -- runs and rollouts -------------------------------------------------------------------------
def find_run(plan: Plan, phase: str, task: str, space: str, seed: int | None = None
             ) -> tuple[Path, str] | None:
    """The run directory with a checkpoint for this cell, with a label saying which; None if
    there is none. A finished run goes first, among finished runs the one whose Panda
    evaluation (``eval_panda.csv``) has the highest mean success, then the one with the most
    env steps (the lowest seed on a tie)."""
    runs = []
    for d in sorted((plan.runs_dir / phase / task / space).glob("s*"),
                    key=lambda p: (len(p.name), p.name)):
        if seed is not None and d.name != f"s{seed}":
            continue
        if not (d / "checkpoint.pt").exists():
            continue
        done = (d / "done.json").exists()
        steps = 0
        if (d / "metrics.csv").exists():
            m = _read_csv(d / "metrics.csv")
            steps = int(m["env_steps"].iloc[-1]) if not m.empty else 0
        success = math.nan
        eval_file = d / "eval_panda.csv"
        evaluation = _read_csv(eval_file) if done and eval_file.exists() else pd.DataFrame()
        if "success" in evaluation and evaluation["success"].notna().any():
            success = float(evaluation["success"].mean())
        runs.append((done, -math.inf if math.isnan(success) else success, steps, d, success))
    if not runs:
        return None
    done, _, steps, d, success = max(runs, key=lambda r: r[:3])  # first of equals: lowest seed
    state = "finished" if done else "still training (partial checkpoint)"
    evaluated = "" if math.isnan(success) else f", Panda evaluation success {success:.3g}"
    return d, f"{phase}/{task}/{space}/{d.name}: {steps:,} env steps, {state}{evaluated}"


def policy_trace(policy, env, max_steps: int | None = None,
                 record: Callable | None = None) -> pd.DataFrame:
    """Run one episode of ``policy(observation) -> action`` in ``env`` and log every control
    step: reward, success, the decoded action fields (``stiffness`` -> ``kp_x`` ...,
    ``delta_pos`` -> ``dx_x`` ..., and ``kp_dx_*`` = kp * dp, m/s^2), the step's peak contact
    force (N), via-points passed in the step (``hits``, path following), door angle (deg) or
    pad contact and wiped fraction (wiping). ``record(env, ts)`` may add columns."""
    task = env.task
    space = task.controller.space
    names = [f.name for f in space.fields]
    ts, rows, step = env.reset(), [], 0
    hit_before = getattr(task, "n_hit", 0)
    while not ts.last() and (max_steps is None or step < max_steps):
        action = policy(ts.observation)
        fields = space.decode(action)
        ts = env.step(action)
        step += 1
        done = task.step_record()
        row = {"step": step, "t": step * 0.05, "reward": ts.reward,
               "success": done.success, "force_max": done.force_max}
        if "stiffness" in names:
            row.update({f"kp_{a}": v for a, v in zip("xyz", fields["stiffness"][:3])})
            row.update({f"zeta_{a}": v for a, v in zip("xyz", fields["damping_ratio"][:3])})
        if "delta_pos" in names:
            row.update({f"dx_{a}": v for a, v in zip("xyz", fields["delta_pos"])})
            if "stiffness" in names:
                row.update({f"kp_dx_{a}": k * d for a, k, d in
                            zip("xyz", fields["stiffness"][:3], fields["delta_pos"])})
        if hasattr(task, "n_hit"):
            row["hits"], hit_before = task.n_hit - hit_before, task.n_hit
        if hasattr(task, "door_angle"):
            row["door_deg"] = float(np.rad2deg(task.door_angle(env.physics)))
        if hasattr(task, "wiped"):
            row["wiped"] = float(np.mean(task.wiped))
            row["pad_contact"] = bool(task.pad_in_contact())
        if record is not None:
            row.update(record(env, ts))
        rows.append(row)
    return pd.DataFrame(rows)


def overlay_stiffness(frame: np.ndarray, kp: np.ndarray, kp_max: float = 300.0,
                      width: int = 6) -> np.ndarray:
    """A copy of ``frame`` (H x W x 3 uint8) with one bar per axis in its lower left corner,
    its height proportional to ``kp / kp_max`` (x red, y green, z blue; the full bar height is
    a third of the frame)."""
    out = frame.copy()
    h = out.shape[0]
    full = h // 3
    colors = ((220, 50, 50), (50, 180, 50), (50, 90, 220))
    for i, (k, c) in enumerate(zip(kp, colors)):
        x0 = 4 + i * (width + 3)
        top = h - 4 - int(round(full * float(np.clip(k / kp_max, 0.0, 1.0))))
        out[h - 4 - full:h - 4, x0:x0 + width] = (out[h - 4 - full:h - 4, x0:x0 + width]
                                                  * 0.5).astype(np.uint8)
        out[top:h - 4, x0:x0 + width] = c
    return out


def replay_actions(robot: str, action_space: str, actions: np.ndarray,
                   profile: str | None = None) -> pd.DataFrame:
    """Apply one normalised action sequence to an arm alone in free space (from rest at home)
    and return its end-effector path relative to the start, world axes, m: ``t``, ``x``, ``y``,
    ``z`` per control step (the test of embodiment independence in ``tests/test_operational``)."""
    from vicesbook.control import free_space_controller
    c = free_space_controller(robot, action_space, profile=profile)
    p0 = c.read_state().ee_pos_world.copy()
    rows = []
    for i, a in enumerate(np.asarray(actions, float)):
        if not c.step(a):
            raise RuntimeError(f"{robot}/{action_space}: the physics diverged at step {i}")
        d = c.last_state.ee_pos_world - p0
        rows.append({"t": (i + 1) * 0.05, "x": d[0], "y": d[1], "z": d[2]})
    return pd.DataFrame(rows)

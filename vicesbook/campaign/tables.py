"""The run directories as tables, and the provenance the written tables carry.

``runs.csv`` (one row per run), ``curves.csv`` (per iteration) and ``evaluations.csv`` (per
episode) come from :func:`runs_table`, :func:`curves_table` and :func:`evaluations_table`;
:func:`_write_table` writes a table with the software versions on every row, and
``tables.json`` (:data:`TABLES_PROVENANCE`) records the code version that wrote them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from vicesbook.campaign.plan import Plan, _eval_path, _phase_steps, training_items, work_items
from vicesbook.campaign.state import _env_steps_done, item_state
from vicesbook.experiments.provenance import code_version, software
from vicesbook.experiments.rundir import (atomic_write_text, read_evaluation, read_json,
                                         read_metrics)

FINAL_WINDOW = 10  # iterations averaged for a run's final training-curve values


def _provenance(plan: Plan) -> dict:
    return {"plan_digest": plan.digest, "tables_code_version": code_version(),
            **{f"sw_{k}": v for k, v in software().items()}}


# Every row of a table carries the software versions. The code version that wrote the tables
# and the plan's digest are not columns: they change with every commit (of the code, or of the
# plan when a later arm is registered), so as columns they rewrote every row of curves.csv and
# evaluations.csv (~26 MB of diff) each time the tables were regenerated, even when no number
# moved. They go to TABLES_PROVENANCE instead; each row keeps the code version of the run that
# made it, and each evaluation row the plan digest it was evaluated under.
TABLES_PROVENANCE = "tables.json"  # in the campaign folder


def _write_table(table: pd.DataFrame, path: Path, plan: Plan, rows: dict | None = None) -> Path:
    """Write ``table`` with the per-row provenance; ``rows`` (if given) records its length."""
    table = table.copy()
    for key, value in _provenance(plan).items():
        if key not in ("tables_code_version", "plan_digest"):
            table[key] = value
    atomic_write_text(path, table.to_csv(index=False))
    if rows is not None:
        rows[path.name] = len(table)
    return path


def _row_versions(metrics: pd.DataFrame) -> str:
    """The code versions that made a run's iterations, in order, with their iteration counts
    (``"<version>:<n> ..."``; ``unrecorded:<n>`` for rows written before rows carried one)."""
    if metrics.empty:
        return ""
    versions = (metrics["code_version"].fillna("unrecorded") if "code_version" in metrics
                else pd.Series(["unrecorded"] * len(metrics)))
    runs = (versions != versions.shift()).cumsum()
    return " ".join(f"{g.iloc[0]}:{len(g)}" for _, g in versions.groupby(runs))


def runs_table(plan: Plan) -> pd.DataFrame:
    rows = []
    for item in training_items(plan):
        run_dir = item.run_dir(plan)
        state, note = item_state(plan, item)
        cfg = read_json(run_dir / "config.json") or {}
        done = read_json(run_dir / "done.json") or {}
        row = {"run": item.run_id, "phase": item.phase, "task": item.task,
               "action_space": item.action_space, "seed": item.seed,
               "robot": plan.data["defaults"].get("robot", "panda"), "profile": item.profile,
               "state": state, "note": note, "env_steps": _env_steps_done(plan, item),
               "env_steps_planned": _phase_steps(plan, item),
               "code_version": done.get("code_version", cfg.get("code_version", "")),
               "config": json.dumps({k: cfg[k] for k in ("env_spec", "ppo_config") if k in cfg},
                                    default=str),
               "run_dir": str(run_dir.relative_to(plan.root))}
        metrics = run_dir / "metrics.csv"
        if metrics.exists():
            table = read_metrics(metrics)  # today's column names, for runs of older code too
            row["code_versions"] = _row_versions(table)
            tail = table.tail(FINAL_WINDOW)
            for col in tail.columns:
                if col.startswith("episode/"):
                    row[f"final_{col.split('/', 1)[1]}"] = float(tail[col].mean())
        for robot in plan.data.get("transfer", {}).get("robots", []):
            ev = run_dir / f"eval_{robot}.csv"
            if ev.exists():
                t = read_evaluation(ev)
                for key in ("success", "return", "energy", "force_mean_contact"):
                    if key in t:
                        row[f"eval_{robot}_{key}"] = float(t[key].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def curves_table(plan: Plan) -> pd.DataFrame:
    parts = []
    for item in training_items(plan):
        metrics = item.run_dir(plan) / "metrics.csv"
        if metrics.exists():
            t = read_metrics(metrics)
            t.insert(0, "run", item.run_id)
            t.insert(1, "phase", item.phase)
            t["profile"] = item.profile
            cfg = read_json(item.run_dir(plan) / "config.json") or {}
            # per iteration, the code that made it (recorded since early in tranche 1: older rows are
            # empty); run_code_version is the code of the run's latest start
            t["code_version"] = (t["code_version"].fillna("") if "code_version" in t else "")
            t["run_code_version"] = cfg.get("code_version", "")
            parts.append(t)
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def evaluations_table(plan: Plan) -> pd.DataFrame:
    parts = [read_evaluation(p) for it in work_items(plan) if it.kind == "eval"
             for p in [_eval_path(plan, it)] if p.exists()]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()

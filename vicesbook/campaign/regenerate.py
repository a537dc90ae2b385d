"""``campaign tables``: every table and ``findings.md``, rewritten from the run directories."""

from __future__ import annotations

import json
from pathlib import Path

from vicesbook.campaign.findings import _Data, ablation, findings
from vicesbook.campaign.plan import Plan, load_plan
from vicesbook.campaign.report import findings_report, later_sections
from vicesbook.campaign.rules import new_pass
from vicesbook.campaign.sensitivity import claims_left
from vicesbook.campaign.tables import TABLES_PROVENANCE, _provenance, _write_table, runs_table
from vicesbook.experiments.rundir import atomic_write_text


def regenerate_tables(plan: Plan | None = None) -> dict[str, Path]:
    """Rewrite ``runs.csv``, ``curves.csv``, ``evaluations.csv``, ``findings.csv``,
    ``findings_values.csv`` and ``ablation.csv`` from the run directories, with ``findings.md`` and
    ``tables.json`` (the code version that wrote them); returns their paths. A row's numbers
    change only when its run's files do, so a regeneration's diff is what the runs added."""
    plan = plan or load_plan()
    new_pass(plan)  # the gates that read run directories read them afresh
    out, rows = {}, {}
    # what each claim still waits for, counted before the runs are read: a run that ends
    # meanwhile counts as to come, and no claim reads settled on verdicts that lack it
    to_come = claims_left(plan)  # None where the plan compares no two columns
    data = _Data(plan)  # one read of the curves and evaluations, for the tables and findings
    out["runs"] = _write_table(runs_table(plan), plan.root / "runs.csv", plan, rows)
    out["curves"] = _write_table(data.curves, plan.root / "curves.csv", plan, rows)
    out["evaluations"] = _write_table(data.evals, plan.root / "evaluations.csv", plan, rows)
    claims, values = findings(plan, data)
    out["findings"] = _write_table(claims, plan.root / "findings.csv", plan, rows)
    out["findings_values"] = _write_table(values, plan.root / "findings_values.csv", plan, rows)
    ablated = ablation(plan, data)
    out["ablation"] = _write_table(ablated, plan.root / "ablation.csv", plan, rows)
    sections, later = later_sections(plan, data, claims, to_come)
    for name, table in later.items():
        out[name] = _write_table(table, plan.root / f"{name}.csv", plan, rows)
    out["findings_report"] = plan.root / "findings.md"
    atomic_write_text(out["findings_report"], findings_report(plan, claims, values, ablated,
                                                          sections))
    out["provenance"] = plan.root / TABLES_PROVENANCE
    atomic_write_text(out["provenance"], json.dumps({**_provenance(plan), "rows": rows},
                                                indent=2) + "\n")
    return out

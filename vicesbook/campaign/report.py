"""``findings.md``: the findings as a report to read (``campaign findings`` prints it), with
tranche 2's revised findings and the re-analyses of tranche 1 as its later sections."""

from __future__ import annotations

import json
import math

import pandas as pd

from vicesbook.campaign import parking, proofs, reanalysis, revised, sensitivity
from vicesbook.campaign.findings import _Data, _skipped_note
from vicesbook.campaign.plan import Plan
from vicesbook.campaign.tables import _provenance
from vicesbook.campaign.sim_to_real import stop_rule_lines


def _report_number(x: float, steps: bool = False) -> str:
    """3 significant digits (whole numbers from 1000 on); env-step counts (``steps``) in
    thousands from 1000 on, whole below, and inf as 'never'; below 1e-6 in magnitude as 0 (a closed door's success is
    ~1e-10, not a value to read)."""
    if math.isinf(x):
        return "never" if steps else f"{x}"
    if abs(x) < 1e-6:
        return "0"
    if steps and abs(x) >= 1000:
        return f"{x / 1000:.0f}k"
    if steps:
        return f"{x:.0f}"
    return f"{x:.0f}" if abs(x) >= 999.5 else f"{x:.3g}"  # never 1e+03


def _report_label(row, phase: bool = True) -> str:
    """What a value row measures: the statistic with its phase (unless not ``phase``), arm and
    curve qualifiers."""
    label = row["statistic"]
    if isinstance(row.get("column"), str):
        level = f" {_report_number(row['level'])}" if pd.notna(row.get("level")) else ""
        label += f" ({row['column']}{level})"
    robot = "panda - sawyer" if row["statistic"] == "transfer_drop" else row["robot"]
    return f"{label}, {row['phase']}, {robot}" if phase else f"{label}, {robot}"


def _claim_spaces(plan: Plan, claim_id) -> set[str]:
    """The action spaces a claim's conditions name (``spaces``, ``among``, ``space``)."""
    claim = next(c for c in plan.data.get("claims", []) if c["id"] == claim_id)
    named: set[str] = set()
    for cond in claim["conditions"]:
        named |= set(cond.get("spaces", [])) | set(cond.get("among", []))
        named |= {cond["space"]} if "space" in cond else set()
    return named


def findings_report(plan: Plan, claims: pd.DataFrame, values: pd.DataFrame,
                    ablation_table: pd.DataFrame | None = None,
                    sections: list[str] | None = None) -> str:
    """The findings as Markdown (``findings.md``, ``campaign findings``): a summary table of
    the verdicts, then per claim the paper's statement, the rule, every statistic the rule
    reads per action space as ``mean [95 % CI] n`` (bootstrap over seeds) and, where the
    verdict is not ``reproduced``, the reasons the rule gives; while a claim lacks seeds, its
    verdict *so far* (``provisional``) with its reasons. Findings tables from code older than
    the provisional verdict show "-" for it. With ``ablation_table`` (:func:`ablation`), a last
    section gives the ablation's numbers; ``sections``: more lines at the end (tranche 2's
    revised findings and the re-analyses, see :func:`later_sections`)."""
    lines = _report_header(plan) + _verdict_table(claims)
    for _, c in claims.iterrows():
        lines += _claim_section(plan, c, values)
    if ablation_table is not None and not ablation_table.empty:
        lines += _ablation_report(ablation_table)
    lines += sections or []
    return "\n".join(lines) + "\n"


def _report_header(plan: Plan) -> list[str]:
    """The report's title, provenance and how to read tranche 1's values."""
    prov = _provenance(plan)
    confidence = plan.data.get("findings", {}).get("confidence", 0.95)
    return [f"# Findings of the {plan.data.get('name', 'campaign')} campaign", "",
            f"Plan digest {prov['plan_digest']}, tables made by code version "
            f"{prov['tables_code_version']}.", "",
            "## Tranche 1: the registered verdicts (seeds 0-2)", "",
            "Each value: the mean over seeds of one number per run, its percentile-bootstrap "
            f"{confidence:.0%} CI over seeds in brackets, n seeds, then the value of each "
            "seed. With 3 seeds that bootstrap interval is exactly [min, max] of the seeds: "
            "read it as a range, not as a 95 % interval (tranche 2's revised rules below use "
            "the Student-t interval instead). n counts seeds, never episodes. Verdicts "
            "follow the rules written in `plan.toml` before the data came in; they stand as "
            "registered.", "",
            ]


def _verdict_table(claims: pd.DataFrame) -> list[str]:
    """The summary table of the verdicts, with the verdict *so far* while a claim lacks
    seeds."""
    lacking = bool(len(claims)) and (claims["verdict"] == "insufficient data").any()
    if lacking:  # the provisional column says something only while a claim lacks seeds
        lines = ["The column *so far* is the verdict the same rule gives on the seeds "
                 "finished so far (one per space is enough), while a claim lacks seeds: "
                 "where it leans, not a result.", "",
                 "| claim | task | verdict | so far | paper |", "|---|---|---|---|---|"]
        lines += [f"| {c['claim']} | {c['task']} | {c['verdict']} | "
                  f"{_provisional(c) or '-'} | {c['paper']} |" for _, c in claims.iterrows()]
    else:
        lines = ["| claim | task | registered verdict | paper |", "|---|---|---|---|"]
        lines += [f"| {c['claim']} | {c['task']} | {c['verdict']} | {c['paper']} |"
                  for _, c in claims.iterrows()]
    return lines


def _claim_section(plan: Plan, c, values: pd.DataFrame) -> list[str]:
    """One claim's section: the paper, the rule, the verdict so far, the values the rule
    reads and, unless reproduced, the reasons."""
    lines = ["", f"## Claim {c['claim']}: {c['verdict']}", "", f"Paper: {c['paper']}", "",
             f"Rule: {c['rule'].rstrip('.')}.", ""]
    provisional = _provisional(c)
    if provisional and c["verdict"] == "insufficient data":  # else it is the verdict
        lines += [f"So far (the seeds in hand, one per space is enough): {provisional}.",
                  ""]
    rows = values[values["claim"] == c["claim"]] if not values.empty else values
    if rows.empty:
        lines.append("No values yet.")
        return lines
    lines += _values_table(plan, c["claim"], rows)
    if c["verdict"] != "reproduced":
        lines += _report_reasons("Why", c["reasons"])
    if c["verdict"] == "insufficient data" and provisional not in ("reproduced", None):
        lines += _report_reasons("Why, so far", c.get("provisional_reasons"))
    return lines


def _values_table(plan: Plan, claim_id, rows: pd.DataFrame) -> list[str]:
    """A claim's values: one row per statistic, one column per action space."""
    # the spaces the rule names, and the others where they have values
    named = _claim_spaces(plan, claim_id)
    measured = set(rows.loc[rows["n"] > 0, "action_space"])
    spaces = [s for s in plan.data["phase1"]["action_spaces"] if s in named | measured]
    lines = ["| statistic | " + " | ".join(spaces) + " |",
             "|---|" + "---|" * len(spaces)]
    keys = ["statistic", "phase", "robot", "column", "level"]
    for _, group in rows.groupby(keys, dropna=False, sort=False):
        by_space = {r["action_space"]: r for _, r in group.iterrows()}
        steps = group.iloc[0]["statistic"] == "steps_to_level"
        cells = []
        for space in spaces:
            r = by_space.get(space)
            if r is None:
                cells.append("")
            else:
                cells.append(_report_cell(r["mean"], r["ci_low"], r["ci_high"], r["n"],
                                          steps) + _per_seed_note(r, steps)
                             + _skipped_note(r))
        lines.append(f"| {_report_label(group.iloc[0])} | " + " | ".join(cells) + " |")
    return lines


def _per_seed_note(row, steps: bool = False) -> str:
    """`` (s0 0.9, s1 1)``: a summary's per-seed values (from ``per_seed``, JSON); "" for one
    seed or none, or a table written before per-seed values existed."""
    text = row.get("per_seed") if hasattr(row, "get") else None
    if not isinstance(text, str) or not row["n"] or row["n"] < 2:
        return ""
    per = json.loads(text)
    return " (" + ", ".join(f"s{k} {_report_number(v, steps)}" for k, v in per.items()) + ")"


def later_sections(plan: Plan, data: _Data, registered: pd.DataFrame,
                   to_come: dict | None = None) -> tuple[list[str], dict]:
    """Tranche 2's revised findings, arm C's sensitivity table and the re-analyses of tranche
    1, then the closing summary per claim, as report lines and their tables
    (``tranche2_findings``, ``tranche2_values``, ``sensitivity``, ``reanalysis``,
    ``reanalysis_verdicts``, ``path_parking``, ``wiping_proofs``, ``tranche2_summary``).
    ``to_come``: :func:`vicesbook.campaign.sensitivity.claims_left`, counted before ``data``
    was read (default: counted here)."""
    tables, lines, glance = {}, [], []
    if "tranche2" in plan.data:
        claims2, values2 = revised.revised_findings(plan, data)
        tables["tranche2_findings"], tables["tranche2_values"] = claims2, values2
        lines += revised.report_lines(plan, claims2, values2, registered)
        if sensitivity.sensitivity_arms(plan):  # arm C: which task setting turns a verdict
            tables["sensitivity"] = sensitivity.sensitivity_findings(plan, data)
            lines += sensitivity.report_lines(plan, tables["sensitivity"])
        tables["tranche2_summary"] = sensitivity.summary_table(
            plan, registered, claims2, tables.get("sensitivity"), to_come)
        glance = sensitivity.summary_lines(tables["tranche2_summary"])
    if plan.data.get("claims") and "tranche2" in plan.data:
        table = reanalysis.reanalysis_table(plan)
        judged = reanalysis.verdicts(plan, table, data) if not table.empty else pd.DataFrame()
        tables["reanalysis"], tables["reanalysis_verdicts"] = table, judged
        lines += reanalysis.report_lines(table, judged)
        if parking.parking_spec(plan):  # the registered parking mechanism (claims 1, 3)
            tables["path_parking"] = parking.parking_table(plan)
            lines += parking.report_lines(plan, tables["path_parking"])
        tables["wiping_proofs"] = proofs.proof_table(plan)
        lines += proofs.report_lines(tables["wiping_proofs"])
        lines += stop_rule_lines(plan)
    return lines + glance, tables


def _report_cell(mean: float, low: float, high: float, n, steps: bool = False) -> str:
    """``mean [low, high] n=N``: no interval for one seed; ``n=0`` without values; ``never``
    without an interval where a seed never reached the level (its mean is infinite)."""
    if not n or (isinstance(n, float) and math.isnan(n)):
        return "n=0"
    if math.isinf(mean):
        return f"{_report_number(mean, steps)} n={int(n)}"
    ci = f" [{_report_number(low, steps)}, {_report_number(high, steps)}]" if n > 1 else ""
    return f"{_report_number(mean, steps)}{ci} n={int(n)}"


def _ablation_report(table: pd.DataFrame) -> list[str]:
    """``findings.md``'s last section: the ablation's two sides and their difference."""
    first = table.iloc[0]
    base, other = first["base_profile"], first["ablation_profile"]
    lines = ["", "## Ablation: the controller profile", "",
             f"Beyond the paper, no rule and no verdict: the same cells trained under the "
             f"`{other}` profile (phase `ablation`) against the `{base}` profile (phase "
             f"`{first['base_phase']}`). Each side: the mean over seeds with its bootstrap CI; "
             f"the difference `{other} - {base}` with its CI, the seeds of each side resampled "
             "independently (\"-\" where a side has no seeds or a run never reached the level; "
             "no interval where a side has one seed). "
             "With 2-3 seeds a side the intervals are narrow by construction: read them as a "
             "spread, not a test."]
    for (task, space), group in table.groupby(["task", "action_space"], sort=False):
        lines += ["", f"### {task}, {space}", "",
                  f"| statistic | {base} | {other} | difference |", "|---|---|---|---|"]
        for _, r in group.iterrows():
            steps = r["statistic"] == "steps_to_level"
            label = _report_label(r, phase=False)  # each column has its phase
            sides = [_report_cell(r[f"{k}_mean"], r[f"{k}_ci_low"], r[f"{k}_ci_high"],
                                  r[f"{k}_n"], steps) for k in ("base", "ablation")]
            num = (lambda x: ("+" if x > 0 else "") + _report_number(x, steps))
            if math.isnan(r["diff_mean"]):
                diff = "-"
            elif min(r["base_n"], r["ablation_n"]) < 2:  # no spread to resample on a side
                diff = num(r["diff_mean"])
            else:
                diff = f"{num(r['diff_mean'])} [{num(r['diff_ci_low'])}, {num(r['diff_ci_high'])}]"
            lines.append(f"| {label} | " + " | ".join(sides) + f" | {diff} |")
    return lines


def _provisional(claim_row) -> str | None:
    """A findings row's provisional verdict; None for a table written before it existed."""
    value = claim_row.get("provisional")
    return value if isinstance(value, str) else None


def _report_reasons(title: str, reasons) -> list[str]:
    """A report's reasons line, each reason once in order; none for an empty (or, read back
    from CSV, NaN) field."""
    if not isinstance(reasons, str) or not reasons:
        return []
    once = dict.fromkeys(r for part in reasons.split(" | ") for r in part.split("; "))
    return ["", f"{title}: " + "; ".join(once)]

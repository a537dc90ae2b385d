"""Arm C of tranche 2: which task setting turns a verdict between the two presets.

The design is registered in ``plan.toml`` (``[tranche2.sensitivity]``, the ``sens_*`` phase
tables and the arms whose ``gate`` is ``{ turns = [claims] }``) before any lineage run. Each
sensitivity phase is the ``paper_text`` preset with one group of fields taken from ``lineage``
(:func:`vicesbook.tasks.settings.mixed_settings`). Its runs wait until both compared columns
(``compare``) are *settled* for their task: every run a claim of the arm reads is finished and
evaluated on each column's seeds. Then a claim is *examined* when its verdict is "reproduced"
in one column and not in the other, or one of its conditions holds in one column and fails in
the other; the arm trains the action spaces the examined claims read, and its other runs are
skipped, with the reason. Evaluation-only groups (``evaluation_only``: a field that acts only
on the score) need no run: the base column's evaluation episodes are re-scored.

:func:`turn_state` is the state of an arm-C item (:func:`vicesbook.campaign.state.item_state`);
:func:`sensitivity_findings` and :func:`report_lines` give findings.md's arm-C section.
"""

from __future__ import annotations

import os
import time

import pandas as pd

from vicesbook.campaign.plan import Plan, arms
from vicesbook.campaign.revised import _phase, columns, condition_spaces, judge_claim
from vicesbook.campaign.rules import register_gate

_BOTH = {"holds", "fails"}


def design(plan: Plan) -> dict:
    """``[tranche2.sensitivity]`` (an empty dict if the plan has no arm C)."""
    return dict(plan.data.get("tranche2", {}).get("sensitivity", {}))


def _claims(plan: Plan, ids) -> list[dict]:
    by_id = {c["id"]: c for c in plan.data.get("tranche2", {}).get("claims", [])}
    unknown = [i for i in ids if i not in by_id]
    if unknown:
        raise ValueError(f"plan arm C names unknown claim(s) {unknown}; tranche-2 claims: "
                         f"{sorted(by_id)}")
    return [by_id[i] for i in ids]


def _compared(plan: Plan) -> list[dict]:
    names = design(plan).get("compare", [])
    cols = {c["name"]: c for c in columns(plan)}
    missing = [n for n in names if n not in cols]
    if len(names) != 2 or missing:
        raise ValueError(f"plan [tranche2.sensitivity] compare must name two of the columns "
                         f"{', '.join(cols)}; got {names}")
    return [cols[n] for n in names]


def claim_spaces(claim: dict) -> list[str]:
    """Every action space a claim's conditions read."""
    return list(dict.fromkeys(sp for cond in claim["conditions"]
                              for sp in condition_spaces(cond)))


def _reads_sawyer(claim: dict) -> bool:
    return any(c.get("robot") == "sawyer" or c["statistic"] == "transfer_drop"
               for c in claim["conditions"])


MISSING_SECONDS = 5.0  # how long missing_runs' answer is reused (a status asks once per item)


def missing_runs(plan: Plan, claims: list[dict]) -> list[str]:
    """The runs or evaluations, of both compared columns, that the claims read and that are
    not finished yet (empty: the columns are settled for these claims). The answer is kept on
    ``plan`` for ``MISSING_SECONDS``: every arm-C item of a status table asks it."""
    key = tuple(c["id"] for c in claims)
    memo = plan.__dict__.setdefault("_missing", {})
    now = time.monotonic()
    if key in memo and now - memo[key][0] < MISSING_SECONDS:
        return list(memo[key][1])
    out = []
    root = str(plan.runs_dir)
    for column in _compared(plan):
        for claim in claims:
            phase = _phase(column, claim["phase"])
            files = ["done.json", "eval_panda.csv"] + (["eval_sawyer.csv"]
                                                      if _reads_sawyer(claim) else [])
            for seed in column["seeds"]:
                for space in claim_spaces(claim):
                    run = f"{phase}/{claim['task']}/{space}/s{seed}"
                    out += [f"{run}/{name}" for name in files
                            if not os.path.exists(os.path.join(root, run, name))]
    out = list(dict.fromkeys(out))
    memo[key] = (now, out)
    return list(out)


def examined(a: dict, b: dict) -> bool:
    """Whether a claim's two rows (:func:`~vicesbook.campaign.revised.judge_claim`) differ
    as arm C counts it: reproduced in one and not the other, or a condition that holds in one
    and fails in the other."""
    if (a["verdict"] == "reproduced") != (b["verdict"] == "reproduced"):
        return True
    return any({x, y} == _BOTH for x, y in zip(a["conditions"].split(),
                                               b["conditions"].split()))


def turns(plan: Plan, claim_ids) -> tuple[bool, dict]:
    """``(settled, {claim id: (row of the first column, row of the second)})`` for the
    claims; the rows only once settled. Kept on ``plan`` while the same files are missing, so
    that the state of every arm-C item does not judge the claims again."""
    claims = _claims(plan, list(claim_ids))
    missing = missing_runs(plan, claims)
    key = (tuple(c["id"] for c in claims), tuple(missing))
    memo = plan.__dict__.setdefault("_turns", {})
    if key not in memo:
        rows = {}
        if not missing:
            from vicesbook.campaign.findings import _Data
            data = _Data(plan)
            first, second = _compared(plan)
            rows = {c["id"]: (judge_claim(data, first, c), judge_claim(data, second, c))
                    for c in claims}
        memo[key] = (not missing, rows, missing)
    settled, rows, _ = memo[key]
    return settled, rows


def turn_state(plan: Plan, item, claim_ids) -> tuple[str, str]:
    """The state of an arm-C training item whose run directory holds nothing yet: blocked
    until the compared columns are settled for the arm's claims, then pending if an examined
    claim reads its action space, else skipped (with the verdicts that say why)."""
    claims = _claims(plan, list(claim_ids))
    settled, rows = turns(plan, claim_ids)
    first, second = (c["name"] for c in _compared(plan))
    if not settled:
        missing = missing_runs(plan, claims)
        return "blocked", (f"waits until {first!r} and {second!r} are settled for claims "
                           f"{', '.join(str(c['id']) for c in claims)} ({len(missing)} runs or "
                           f"evaluations left, e.g. {missing[0]})")
    chosen = [c for c in claims if examined(*rows[c["id"]])]
    if any(item.action_space in claim_spaces(c) for c in chosen):
        return "pending", ""
    said = "; ".join(f"claim {c['id']}: {a['verdict']} ({a['conditions']}) / {b['verdict']} "
                     f"({b['conditions']})" for c in claims for a, b in [rows[c["id"]]])
    return "skipped", (f"no claim that reads {item.action_space} turns between {first!r} and "
                       f"{second!r}: {said}")


def _group_fields(plan: Plan, phase: str, task: str) -> list[str]:
    """The fields an add-one phase takes from the other preset (its mixed ``settings``)."""
    mix = plan.data[phase].get("task_options", {}).get(task, {}).get("settings")
    return list(mix.get("fields", [])) if isinstance(mix, dict) else []


def _eval_only(plan: Plan) -> list[str]:
    return [ev["name"] for ev in design(plan).get("evaluation_only", [])]


def sensitivity_arms(plan: Plan) -> list[dict]:
    return [a for a in arms(plan) if "turns" in a.get("gate", {})]


def _rescored(data, task: str, phase: str):
    """``data`` with ``phase``'s ``task`` evaluation episodes that a safety stop ended scored
    0 (the ``unsafe_success = "zero"`` field, which acts only on the score)."""
    from vicesbook.campaign.reanalysis import unsafe_stop
    other = data.view(data.seeds)
    e = data.evals.copy()
    if not e.empty:
        sel = (e["phase"] == phase) & (e["task"] == task)
        e.loc[sel, "success"] = e.loc[sel, "success"].where(~unsafe_stop(e.loc[sel], task), 0.0)
    other.evals = e
    return other


def sensitivity_findings(plan: Plan, data=None) -> pd.DataFrame:
    """One row per arm-C claim and group (each add-one phase of its arm, each evaluation-only
    group of its task): whether the claim is examined, the group's revised verdict and
    condition outcomes, the two compared columns' own, and whether the group alone gives the
    second column's outcome (``turns``: the verdict and every condition equal to it)."""
    from vicesbook.campaign.findings import _Data
    if not sensitivity_arms(plan):
        return pd.DataFrame()
    data = data or _Data(plan)
    spec = design(plan)
    first, second = _compared(plan)
    rows = []
    for arm in sensitivity_arms(plan):
        settled, pairs = turns(plan, arm["gate"]["turns"])
        left = len(missing_runs(plan, _claims(plan, arm["gate"]["turns"])))
        groups = [(ph, _group_fields(plan, ph, arm["tasks"][0]),
                   {"name": f"{spec.get('base', 'paper_text')} + {ph}",
                    "seeds": list(arm["seeds"]), "phases": {"phase1": ph}}, data)
                  for ph in arm["phases"]]
        for ev in spec.get("evaluation_only", []):
            if ev["task"] in arm["tasks"]:
                name = f"{spec.get('base', 'paper_text')} + {ev['name']} (evaluation only)"
                column = {**first, "name": name, "seeds": list(ev["seeds"])}
                groups.append((ev["name"], ev["fields"], column,
                               _rescored(data, ev["task"], _phase(first, "phase1"))))
        for claim in _claims(plan, arm["gate"]["turns"]):
            pair = pairs.get(claim["id"])
            for group, fields, column, source in groups:
                row = judge_claim(source, column, claim)
                rows.append({
                    "claim": claim["id"], "task": claim["task"], "group": group,
                    "fields": " ".join(fields), "seeds": row["seeds"],
                    "settled": settled, "left": left,
                    "examined": bool(pair and examined(*pair)),
                    "verdict": row["verdict"], "conditions": row["conditions"],
                    "base_verdict": pair[0]["verdict"] if pair else "",
                    "base_conditions": pair[0]["conditions"] if pair else "",
                    "other_verdict": pair[1]["verdict"] if pair else "",
                    "other_conditions": pair[1]["conditions"] if pair else "",
                    "turns": bool(pair and examined(*pair)
                                  and row["verdict"] == pair[1]["verdict"]
                                  and row["conditions"] == pair[1]["conditions"]),
                    "reasons": row["reasons"]})
    return pd.DataFrame(rows)


def report_lines(plan: Plan, table: pd.DataFrame) -> list[str]:
    """findings.md's arm-C section: per claim, each group's outcome beside the two presets'."""
    if table is None or table.empty:
        return []
    first, second = (c["name"] for c in _compared(plan))
    lines = ["", "## Tranche 2, arm C: which task setting turns a verdict", "",
             "Each group is the paper_text preset with that group of fields taken from the "
             "lineage preset (registered in `plan.toml`, `[tranche2.sensitivity]`, before any "
             "lineage run), judged by the revised rules on the seeds given. A claim is "
             f"examined once *{first}* and *{second}* are settled for it (every run it reads "
             "finished and evaluated) and it is reproduced in one and not the other, or a "
             "condition holds in one and fails in the other; only then do its add-one runs "
             "start. A group *turns* the claim when its outcome (the verdict and every "
             f"condition) equals *{second}*'s. Evaluation-only groups re-score paper_text's "
             "own evaluation episodes (no runs).", ""]
    for cid, g in table.groupby("claim", sort=False):
        head = g.iloc[0]
        if not head["settled"]:
            now = [f"{r['group']} (evaluation only, seeds {r['seeds']}): {r['verdict']} "
                   f"({r['conditions']})" for _, r in g.iterrows()
                   if r["group"] in _eval_only(plan)]
            lines.append(f"- claim {cid} ({head['task']}): not settled yet ({head['left']} runs "
                         "or evaluations of the two columns left); its add-one runs wait."
                         + (f" Already: {'; '.join(now)}." if now else ""))
            continue
        state = "examined" if head["examined"] else "not examined (it does not turn)"
        lines += ["", f"### Claim {cid} ({head['task']}): {state}", "",
                  f"- {first}: {head['base_verdict']} ({head['base_conditions']})",
                  f"- {second}: {head['other_verdict']} ({head['other_conditions']})"]
        if not head["examined"]:
            continue
        lines += ["", "| group | fields | seeds | verdict | conditions | turns it |",
                  "|---|---|---|---|---|---|"]
        for _, r in g.iterrows():
            lines.append(f"| {r['group']} | {r['fields']} | {r['seeds']} | {r['verdict']} | "
                         f"{r['conditions']} | {'yes' if r['turns'] else 'no'} |")
        named = [r["group"] for _, r in g.iterrows() if r["turns"]]
        lines.append("")
        lines.append(f"Turned by: {', '.join(named)}." if named else
                     "No single group turns it: the groups act together, or the add-one "
                     "runs are not all finished.")
    return lines


register_gate("turns", turn_state)

__all__ = ["design", "claim_spaces", "missing_runs", "examined", "turns", "turn_state",
           "sensitivity_findings", "report_lines"]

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

import pandas as pd

from vicesbook.campaign.plan import Plan, arms
from vicesbook.campaign.revised import (_phase, _value_cell, columns, condition_spaces,
                                        judge_claim)
from vicesbook.campaign.rules import item_arm, register_gate

_BOTH = {"holds", "fails"}
_CHANGES = ("energy_change_abs", "success_change")  # phase 2 against the phase it continues


def design(plan: Plan) -> dict:
    """``[tranche2.sensitivity]`` (an empty dict if the plan has no arm C)."""
    return dict(plan.data.get("tranche2", {}).get("sensitivity", {}))


def _claims(plan: Plan, ids, arm: dict | None = None) -> list[dict]:
    """The tranche-2 claims ``ids``; with ``arm``, checked to be ones arm C can judge: of the
    arm's own task, on a phase that trains from scratch (a continued phase's runs can be
    skipped as never learned, so its columns would never settle), and the arm's ``claims``."""
    by_id = {c["id"]: c for c in plan.data.get("tranche2", {}).get("claims", [])}
    unknown = [i for i in ids if i not in by_id]
    if unknown:
        raise ValueError(f"plan arm C names unknown claim(s) {unknown}; tranche-2 claims: "
                         f"{sorted(by_id)}")
    out = [by_id[i] for i in ids]
    if arm is not None:
        for c in out:
            phase = plan.data.get(c["phase"], {})
            if c["task"] not in arm["tasks"] or "from" in phase:
                raise ValueError(
                    f"plan arm {arm['name']!r}: claim {c['id']} ({c['task']}, {c['phase']}) "
                    f"cannot gate it: a turns gate names claims of the arm's tasks "
                    f"({', '.join(arm['tasks'])}) on a phase trained from scratch")
        if sorted(arm.get("claims", ids)) != sorted(ids):
            raise ValueError(f"plan arm {arm['name']!r}: its claims {arm.get('claims')} and its "
                             f"gate's turns {list(ids)} differ")
    return out


def _compared(plan: Plan) -> list[dict]:
    names = design(plan).get("compare", [])
    cols = {c["name"]: c for c in columns(plan)}
    missing = [n for n in names if n not in cols]
    if len(names) != 2 or missing:
        raise ValueError(f"plan [tranche2.sensitivity] compare must name two of the columns "
                         f"{', '.join(cols)}; got {names}")
    return [cols[n] for n in names]


def _conditions(claim: dict):
    """A claim's conditions, each ``any`` condition's sub-conditions too."""
    for cond in claim["conditions"]:
        yield cond
        yield from cond.get("of", [])


def claim_spaces(claim: dict) -> list[str]:
    """Every action space a claim's conditions read."""
    return list(dict.fromkeys(sp for cond in claim["conditions"]
                              for sp in condition_spaces(cond)))


def _files(claim: dict) -> list[str]:
    """The files of each run a claim reads: the finished run, its Panda evaluation, the
    Sawyer's where a condition reads it, and the Panda trace where claim 10's statistic does."""
    conds = list(_conditions(claim))
    files = ["done.json", "eval_panda.csv"]
    if any(c.get("robot") == "sawyer" or c.get("statistic") == "transfer_drop" for c in conds):
        files.append("eval_sawyer.csv")
    if any(c.get("statistic") == "stiffness_rise_hits" for c in conds):
        files.append("trace_panda.csv")
    return files


def forget_file_state(plan: Plan) -> None:
    """Drop what arm C read from the run directories (:func:`missing_runs`), so that the
    next question reads them again: the scheduler calls it before each pass over the items,
    as does a status table."""
    for key in ("_files_missing", "_files_order", "_files_data"):
        plan.__dict__.pop(key, None)


def missing_runs(plan: Plan, claims: list[dict]) -> list[str]:
    """The runs or evaluations, of both compared columns, that the claims read and that are
    not finished yet (empty: the columns are settled for these claims), in plan order. Read
    once per pass over the items (see :func:`forget_file_state`): every arm-C item of a status
    table asks it."""
    key = tuple(c["id"] for c in claims)
    memo = plan.__dict__.setdefault("_files_missing", {})
    if key in memo:
        return list(memo[key])
    out = []
    root = str(plan.runs_dir)
    for column in _compared(plan):
        for claim in claims:
            phases = {_phase(column, c.get("phase", claim["phase"]))
                      for c in _conditions(claim)} or {_phase(column, claim["phase"])}
            reads = [(phase, _files(claim)) for phase in sorted(phases)]
            # a change between phases (claim 2) reads the earlier phase's evaluation too
            if any(c.get("statistic") in _CHANGES for c in _conditions(claim)):
                later = _phase(column, "phase2")
                earlier = plan.data.get(later, {}).get("from")
                if earlier and earlier not in phases:
                    reads.append((earlier, ["eval_panda.csv"]))
            for phase, files in reads:
                for seed in column["seeds"]:
                    for space in claim_spaces(claim):
                        run = f"{phase}/{claim['task']}/{space}/s{seed}"
                        out += [f"{run}/{name}" for name in files
                                if not os.path.exists(os.path.join(root, run, name))]
    memo[key] = list(dict.fromkeys(out))
    return list(memo[key])


def _missing_item(path: str) -> str:
    """The work item that writes a missing file: ``phase/task/space/sN/done.json`` is the
    run's training, an ``eval_<robot>.csv`` (or the Panda trace) its evaluation on the robot."""
    run, name = path.rsplit("/", 1)
    if name == "done.json":
        return run
    robot = "panda" if name.startswith("trace_") else name[len("eval_"):-len(".csv")]
    return f"eval:{run}:{robot}"


def examined(a: dict, b: dict) -> bool:
    """Whether a claim's two rows (:func:`~vicesbook.campaign.revised.judge_claim`) differ
    as arm C counts it: reproduced in one and not the other, or a condition that holds in one
    and fails in the other."""
    if (a["verdict"] == "reproduced") != (b["verdict"] == "reproduced"):
        return True
    return any({x, y} == _BOTH for x, y in zip(a["conditions"].split(),
                                               b["conditions"].split()))


def turns(plan: Plan, claim_ids, data=None) -> tuple[bool, dict, list[str]]:
    """``(settled, {claim id: (row of the first column, row of the second)}, missing)`` for
    the claims; the rows only once settled (``missing``: :func:`missing_runs`). The rows are
    kept on ``plan`` once settled (finished runs and evaluations never change), so that the
    state of every arm-C item does not judge the claims again."""
    claims = _claims(plan, list(claim_ids))
    missing = missing_runs(plan, claims)
    if missing:
        return False, {}, missing
    key = tuple(c["id"] for c in claims)
    memo = plan.__dict__.setdefault("_turns", {})
    if key not in memo:
        if data is None:  # one read of the tables per pass, for every arm's claims
            from vicesbook.campaign.findings import _Data
            data = plan.__dict__.get("_files_data") or _Data(plan)
            plan.__dict__["_files_data"] = data
        first, second = _compared(plan)
        memo[key] = {c["id"]: (judge_claim(data, first, c), judge_claim(data, second, c))
                     for c in claims}
    return True, memo[key], []


def turn_state(plan: Plan, item, claim_ids) -> tuple[str, str]:
    """The state of an arm-C training item whose run directory holds nothing yet: blocked
    until the compared columns are settled for the arm's claims, then pending if an examined
    claim reads its action space, else skipped (with the verdicts that say why)."""
    claims = _claims(plan, list(claim_ids), item_arm(plan, item))
    settled, rows, missing = turns(plan, claim_ids)
    first, second = (c["name"] for c in _compared(plan))
    if not settled:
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


def turn_prerequisite(plan: Plan, item, claim_ids) -> str:
    """The item an arm-C run waits for (``campaign status``'s ``after``): the last one, in
    plan order, of the compared columns' missing runs and evaluations ("" once settled)."""
    missing = missing_runs(plan, _claims(plan, list(claim_ids)))
    if not missing:
        return ""
    from vicesbook.campaign.plan import work_items
    order = plan.__dict__.get("_files_order")  # once per pass (see forget_file_state)
    if order is None:
        order = {it.id: k for k, it in enumerate(work_items(plan))}
        plan.__dict__["_files_order"] = order
    return max((_missing_item(m) for m in missing), key=lambda i: order.get(i, -1))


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
        settled, pairs, missing = turns(plan, arm["gate"]["turns"], data)
        left = len(missing)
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
                values: list = []
                row = judge_claim(source, column, claim, values)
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
                    "values": _values_text(values), "reasons": row["reasons"]})
    return pd.DataFrame(rows)


def _values_text(values: list[dict]) -> str:
    """The values behind a group's verdict: per statistic, each space's mean, t-interval, n
    and per-seed values (as findings.md's tranche-2 section writes them)."""
    if not values:
        return ""
    table = pd.DataFrame(values).drop_duplicates(subset=["statistic", "phase", "robot",
                                                         "action_space"])
    parts = []
    for (statistic, phase, robot), g in table.groupby(["statistic", "phase", "robot"],
                                                      sort=False):
        cells = "; ".join(f"{r['action_space']} {_value_cell(r)}" for _, r in g.iterrows())
        parts.append(f"{statistic} ({robot}): {cells}")
    return " | ".join(parts)


# a settled claim whose verdict and conditions agree between the columns: arm C runs nothing
NOT_EXAMINED = "not examined (it does not turn)"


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
        state = "examined" if head["examined"] else NOT_EXAMINED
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
        lines.append("")
        lines += [f"- {r['group']}: {r['values']}" for _, r in g.iterrows()
                  if isinstance(r["values"], str) and r["values"]]
        named = [r["group"] for _, r in g.iterrows() if r["turns"]]
        lines.append("")
        lines.append(f"Turned by: {', '.join(named)}." if named else
                     "No single group turns it: the groups act together, or the add-one "
                     "runs are not all finished.")
    return lines


def turned_by(table: pd.DataFrame | None, claim: int) -> str:
    """Arm C's answer for a claim (``table``: :func:`sensitivity_findings`): the add-one groups
    that give the second column's outcome; "none" once examined with every add-one run in and
    no single group doing it; "add-one runs not finished"; "not examined (it does not turn)"
    once both columns are settled and neither its verdict nor a condition turns between them
    (arm C runs nothing for it); "-" while it is not examined and the columns are not
    settled."""
    if table is None or table.empty or claim not in set(table["claim"]):
        return "-"
    rows = table[table["claim"] == claim]
    if not rows["examined"].astype(bool).any():
        return NOT_EXAMINED if rows["settled"].astype(bool).all() else "-"
    named = list(rows.loc[rows["turns"].astype(bool), "group"])
    if named:
        return ", ".join(named)
    return "add-one runs not finished" if (rows["verdict"] == "insufficient data").any() \
        else "none"


def claim_left(plan: Plan, claim_id: int, items: dict | None = None) -> int:
    """How many runs and evaluations that claim ``claim_id`` reads, under either compared
    column, are still to come: the work items (:func:`_missing_item`) of its missing files that
    are neither done nor skipped (a failed one counts until it is retried). 0: the claim's
    verdicts under both presets are final (a skipped run, such as a phase 2 whose phase 1 never
    learned, never writes its files; a done Panda evaluation from before the trace was recorded
    never will either). ``items``: the plan's work items by id, where the caller asks for
    several claims."""
    from vicesbook.campaign.plan import work_items
    from vicesbook.campaign.state import item_state
    missing = missing_runs(plan, _claims(plan, [claim_id]))
    if not missing:
        return 0
    items = items if items is not None else {it.id: it for it in work_items(plan)}
    ids = dict.fromkeys(_missing_item(path) for path in missing)
    return sum(1 for i in ids if i in items
               and item_state(plan, items[i])[0] not in ("done", "skipped"))


def claims_left(plan: Plan) -> dict[int, int] | None:
    """:func:`claim_left` of every tranche-2 claim, or None where the plan names no two
    columns to compare (``[tranche2.sensitivity] compare``). Count them before the runs are
    read for the verdicts (:func:`vicesbook.campaign.regenerate.regenerate_tables` does): a
    run that finishes in between then counts as still to come, and no claim reads settled on
    verdicts that lack it."""
    from vicesbook.campaign.plan import work_items
    if len(design(plan).get("compare", [])) != 2:
        return None
    items = {it.id: it for it in work_items(plan)}
    return {c["id"]: claim_left(plan, c["id"], items)
            for c in plan.data.get("tranche2", {}).get("claims", [])}


def _verdict_phrase(name: str, verdict: str, fails: bool) -> str:
    """One column's verdict, as a final reading says it."""
    if verdict == "reproduced":
        return f"reproduced under {name}"
    if verdict == "not reproduced":
        return f"not reproduced under {name}"
    if verdict == "inconclusive":
        return f"{name}'s seeds cannot tell (inconclusive)"
    if verdict == "insufficient data":
        return f"{name} has too few seeds in a space (insufficient data" + (
            "; a condition fails)" if fails else ")")
    return f"{name}: {verdict}"


def reading(base: str, other: str, turned: str = "-", base_fails: bool = False,
            other_fails: bool = False, left: int | None = None) -> str:
    """One line a reader takes away from a claim's verdicts under the two presets (``base``:
    paper_text on all its seeds, ``other``: lineage) and arm C's answer. ``*_fails``: that
    column has a condition that fails; the registered rule reads "insufficient data" before
    "fails" (a space with too few seeds), and the line says so: once every seed of the
    column is in, such a claim cannot read reproduced there (a best-seed condition, or one on
    a space whose seeds all skipped phase 2, can still turn while seeds are missing).
    ``left``: the runs and evaluations of the claim still to come (:func:`claim_left`; None:
    not counted). While any are, a reading is marked as one on the seeds in so far; once none
    are, a claim that fits none of the readings below is said as each column's final verdict
    (an inconclusive column: its seeds cannot tell)."""
    if base == "reproduced" and other == "reproduced":
        line = "reproduced under both presets"
    elif other == "reproduced" and base == "not reproduced":
        if turned == "none":
            why = "no single field group turns it"
        elif turned in ("-", "add-one runs not finished"):
            why = "arm C's add-one runs name the field group"
        else:
            why = f"the field group that turns it is {turned}"
        line = f"reproduced only under the authors' settings: {why}"
    elif base == "not reproduced" and other == "not reproduced":
        line = "not reproduced under either preset"
    elif base == "reproduced" and other == "not reproduced":
        line = "reproduced only under paper_text"
    elif left == 0:
        return "settled: " + "; ".join([_verdict_phrase("paper_text", base, base_fails),
                                        _verdict_phrase("lineage", other, other_fails)])
    else:
        def open_part(name, verdict, fails):
            return f"{name} {verdict}" + (" (a condition fails on the seeds in so far)"
                                          if fails and verdict == "insufficient data" else "")
        return (f"open: {open_part('paper_text', base, base_fails)}, "
                f"{open_part('lineage', other, other_fails)}")
    return f"{line} (so far)" if left else line


def summary_table(plan: Plan, registered: pd.DataFrame, revised: pd.DataFrame,
                  table: pd.DataFrame | None, to_come: dict | None = None) -> pd.DataFrame:
    """One row per claim: tranche 1's registered verdict, the revised verdict on every
    tranche-2 column, arm C's answer, the runs and evaluations still to come
    (:func:`claim_left`) and the reading (:func:`reading`), the table a reader
    takes away (``tranche2_summary.csv``, findings.md's "at a glance"). ``to_come``:
    :func:`claims_left`, counted before ``revised`` was judged (default: counted now; "-"
    where the plan compares no two columns)."""
    if registered is None or registered.empty:
        return pd.DataFrame()
    names = [c["name"] for c in columns(plan)]
    to_come = to_come if to_come is not None else claims_left(plan)
    base, other = (design(plan).get("compare") or [None, None])[:2]
    rows = []
    for _, c in registered.iterrows():
        cid = int(c["claim"])
        row = {"claim": cid, "task": c["task"], "tranche 1 (registered)": c["verdict"]}
        got = revised[revised["claim"] == cid] if revised is not None and not revised.empty \
            else pd.DataFrame(columns=["column", "verdict"])
        by_col = dict(zip(got["column"], got["verdict"]))
        fails = {col: "fails" in str(cond).split()
                 for col, cond in zip(got["column"], got.get("conditions", [""] * len(got)))}
        for n in names:
            row[n] = by_col.get(n, "-")
        row["arm C: turned by"] = turned_by(table, cid)
        left = (to_come or {}).get(cid)
        row["to come"] = "-" if left is None else left
        row["reading"] = reading(by_col.get(base, "-"), by_col.get(other, "-"),
                                 row["arm C: turned by"], fails.get(base, False),
                                 fails.get(other, False), left)
        rows.append(row)
    return pd.DataFrame(rows)


def summary_lines(summary: pd.DataFrame) -> list[str]:
    """findings.md's closing table: every verdict column, arm C and the reading per claim."""
    if summary is None or summary.empty:
        return []
    cols = [c for c in summary.columns if c != "claim"]
    lines = ["", "## At a glance: what to take away", "",
             "Per claim: tranche 1's registered verdict, the revised rule's verdict on each "
             "tranche-2 column, the field group arm C names where the presets disagree, and a "
             "one-line reading (reproduced under both presets; reproduced only under the "
             "authors' settings, with the field group; not reproduced under either; "
             "reproduced only under paper_text; or open while runs or evaluations the claim "
             "reads are to come). *to come*: how many, under either preset, are neither done "
             "nor skipped; a reading with some to come says *so far*. Once none are, a claim "
             "that fits none of these readings is *settled* with each preset's final verdict "
             "(inconclusive: five seeds cannot tell).", "",
             "| claim | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for _, r in summary.iterrows():
        lines.append(f"| {r['claim']} | " + " | ".join(str(r[c]) for c in cols) + " |")
    return lines


register_gate("turns", turn_state, turn_prerequisite, forget_file_state)

__all__ = ["design", "claim_spaces", "missing_runs", "forget_file_state", "examined", "turns",
           "turn_state", "turn_prerequisite", "sensitivity_findings", "report_lines",
           "turned_by", "claim_left", "claims_left", "reading", "summary_table", "summary_lines"]

"""The state of a work item, read from its run directory, and the env steps it has done."""

from __future__ import annotations

import pandas as pd

from vicesbook.campaign.plan import Item, Plan, _eval_path, _run_item, _source_item
from vicesbook.campaign.rules import (GATE_KINDS, eligibility, gate, gate_spec, registered_gate,
                                      transfer_not_applicable)
from vicesbook.experiments.rundir import read_json, run_is_locked


def item_state(plan: Plan, item: Item) -> tuple[str, str]:
    """``(state, note)`` of an item, read from its run directory: done, running (another
    process trains it now), partial (a checkpoint, not finished), pending, blocked (waits for
    another item), skipped (phase 2: never learned; an evaluation that is not applicable, see
    :func:`transfer_not_applicable`; an arm-C run whose claims do not turn, see
    :func:`vicesbook.campaign.sensitivity.turn_state`) or failed."""
    run_dir = item.run_dir(plan)
    if item.kind == "eval":
        if _eval_path(plan, item).exists():
            return "done", ""
        why = transfer_not_applicable(plan, item)
        if why:
            return "skipped", why
        failed = read_json(run_dir / f"failed_eval_{item.robot}.json")
        if failed:
            return "failed", failed.get("error", "")
        run_state, _ = item_state(plan, _run_item(plan, item))
        if run_state == "done":
            return "pending", ""
        if run_state == "skipped":
            return "skipped", "its run was skipped"
        return "blocked", f"waits for {item.run_id} ({run_state})"
    if (run_dir / "done.json").exists():
        return "done", ""
    skipped = read_json(run_dir / "skipped.json")
    if skipped:
        return "skipped", skipped.get("reason", "")
    failed = read_json(run_dir / "failed.json")
    if failed:
        return "failed", failed.get("error", "")
    if run_is_locked(run_dir):
        return "running", ""
    if (run_dir / "checkpoint.pt").exists():
        return "partial", ""
    if item.kind == "continue":
        ok, why = eligibility(plan, item)
        if ok is None:
            return "blocked", why
        if ok is False:
            return "skipped", why
    spec = gate_spec(plan, item)
    kind = registered_gate(spec)
    if kind:  # arm C: waits for two columns' verdicts, then pending or skipped
        return GATE_KINDS[kind](plan, item, spec[kind])
    ok, why = gate(plan, item)
    if not ok:
        return "blocked", why
    return "pending", ""


def _env_steps_done(plan: Plan, item: Item) -> int:
    metrics = item.run_dir(plan) / "metrics.csv"
    if item.kind == "eval" or not metrics.exists():
        return 0
    try:
        table = pd.read_csv(metrics, usecols=["env_steps"])
    except (ValueError, pd.errors.EmptyDataError):
        return 0
    if table.empty:
        return 0
    done = int(table["env_steps"].iloc[-1])
    if item.kind == "continue":  # count this phase's steps only
        first = _source_item(plan, item).steps
        return max(0, done - first)
    return done

"""The plan's rules on when an item may run: ``order.gates`` (a proof run's conditions hold a
task's other runs), phase 2's eligibility (a phase-1 run that never learned is not continued),
whether an evaluation applies to an arm at all, and the item each one waits for."""

from __future__ import annotations

import numpy as np
import pandas as pd

from vicesbook.campaign.plan import (Item, Plan, _eval_path, _run_item, _source_item, arms,
                                     training_items)


GATE_SOURCES = ("training", "evaluation")


def gate_conditions(spec: dict) -> list[tuple[str, str, float, str]]:
    """A gate's conditions as (column, "at_least" | "below", value, source): ``conditions =
    [{column, at_least | below, source}, ...]``, or the short form ``column`` and ``level`` (at
    least). ``source``: ``training`` (default: the mean of a ``metrics.csv`` column over the
    proof's last ``window`` iterations) or ``evaluation`` (the mean of an ``eval_panda.csv``
    column over the proof's deterministic Panda evaluation episodes, the statistic the findings
    use)."""
    if "conditions" not in spec:
        return [(spec.get("column", "episode/success"), "at_least", float(spec["level"]),
                 "training")]
    if not spec["conditions"]:
        raise ValueError("plan order.gates: an empty conditions list would open the gate "
                         "unconditionally; give at least one condition")
    out = []
    for c in spec["conditions"]:
        kinds = [k for k in ("at_least", "below") if k in c]
        if "column" not in c or len(kinds) != 1:
            raise ValueError(f"plan order.gates condition {c!r}: give a column and exactly one "
                             "of at_least, below")
        source = c.get("source", "training")
        if source not in GATE_SOURCES:
            raise ValueError(f"plan order.gates condition {c!r}: unknown source {source!r}; "
                             f"choose one of {', '.join(GATE_SOURCES)}")
        out.append((c["column"], kinds[0], float(c[kinds[0]]), source))
    return out


# Gate kinds judged by a module above this one, registered by it: ``{kind: state(plan, item,
# spec[kind]) -> (state, why)}`` with state pending, blocked or skipped, and what the item
# waits for (``campaign status``'s ``after``). Arm C's ``turns`` (the verdicts of two columns)
# is registered by vicesbook.campaign.sensitivity, which the package imports, so that an
# item's state never imports the findings it may depend on.
GATE_KINDS: dict = {}
GATE_PREREQUISITES: dict = {}
_PASS_HOOKS: list = []


def register_gate(kind: str, state, prerequisite=None, new_pass=None) -> None:
    """Register a gate kind: its ``state`` and ``prerequisite`` functions, and ``new_pass``
    (plan), called by :func:`new_pass` to drop what it read from the run directories."""
    GATE_KINDS[kind] = state
    if prerequisite is not None:
        GATE_PREREQUISITES[kind] = prerequisite
    if new_pass is not None and new_pass not in _PASS_HOOKS:
        _PASS_HOOKS.append(new_pass)


def new_pass(plan: Plan) -> None:
    """Before a pass over the items (the scheduler's choice of what starts, a status table):
    the registered gate kinds read the run directories afresh."""
    for hook in _PASS_HOOKS:
        hook(plan)


def registered_gate(spec: dict | None) -> str:
    """The registered kind a gate spec names ("" for tranche 1's proof-run gates)."""
    kinds = [k for k in (spec or {}) if k in GATE_KINDS]
    if not kinds and spec and "run" not in spec:
        raise ValueError(f"plan gate {spec!r} names no proof run and no gate kind; kinds: "
                         f"run, {', '.join(GATE_KINDS) or '(none registered)'}")
    if kinds and (len(kinds) > 1 or "run" in spec):
        raise ValueError(f"plan gate {spec!r} names more than one of run, "
                         f"{', '.join(GATE_KINDS)}: give one")
    return kinds[0] if kinds else ""


def item_arm(plan: Plan, item: Item) -> dict | None:
    """The first ``[[tranche2.arms]]`` entry whose phases, tasks, seeds (and action spaces, if
    it names them) hold ``item``'s run; None for tranche 1's runs."""
    for arm in arms(plan):
        if (item.phase in arm["phases"] and item.task in arm["tasks"]
                and item.seed in arm["seeds"]
                and item.action_space in arm.get("action_spaces", [item.action_space])):
            return arm
    return None


def gate_spec(plan: Plan, item: Item) -> dict | None:
    """The gate that holds ``item``'s run: its arm's own ``gate`` if it has one, else
    ``order.gates.<task>`` (tranche 1's). An arm-C gate is ``{turns = [claims]}``: see
    :mod:`vicesbook.campaign.sensitivity`."""
    arm = item_arm(plan, item)
    if arm is not None and "gate" in arm:
        return arm["gate"]
    return plan.data.get("order", {}).get("gates", {}).get(item.task)


def gate(plan: Plan, item: Item) -> tuple[bool, str]:
    """Whether ``order.gates`` lets a training item of this task start: a gate names a proof run
    and conditions that must hold once it is finished, before the task's other runs may spend
    CPU: on its training curves (each curve's mean over the last ``window`` iterations, e.g.
    wiped fraction at least 0.7) or on its deterministic Panda evaluation (the episodes' mean,
    e.g. contact force below 40 N); see :func:`gate_conditions`."""
    spec = gate_spec(plan, item)
    kind = registered_gate(spec)
    if kind:  # a registered kind (arm C's turns: vicesbook.campaign.sensitivity)
        if item.kind == "eval":
            return True, ""
        state, why = GATE_KINDS[kind](plan, item, spec[kind])
        return state == "pending", why
    if not spec or item.kind == "eval" or item.run_id == spec["run"]:
        return True, ""
    waiting, levels = proof_levels(plan, spec, f"plan gate of {item.id}")
    if waiting:
        return False, waiting
    failed = [c["failed"] for c in levels if c["failed"]]
    if not failed:
        return True, ""
    return False, (f"the proof run {spec['run']} reached {'; '.join(failed)}: find out why "
                   "before spending the other runs")


def proof_levels(plan: Plan, spec: dict, who: str = "plan gate") -> tuple[str, list[dict]]:
    """A proof gate's conditions read on its proof run: ``(what it waits for, [])`` until the
    run is finished (and evaluated on the Panda, where a condition reads the evaluation), then
    ``("", conditions)``, each a dict with the condition (``column``, ``kind``, ``value``,
    ``source``), ``where`` it was read (the last ``window`` iterations or the evaluation
    episodes), its ``level`` (NaN where it cannot be read) and why it ``failed`` ("" if it
    holds). ``who`` names the gate in the error for an unknown proof run."""
    proof = next((x for x in training_items(plan) if x.id == spec["run"]), None)
    if proof is None:
        raise ValueError(f"{who} names an unknown run {spec['run']!r}")
    run_dir = proof.run_dir(plan)
    if not (run_dir / "done.json").exists():
        return f"waits for the proof run {proof.id}", []
    conditions = gate_conditions(spec)
    evaluation = None
    if any(source == "evaluation" for *_, source in conditions):
        path = run_dir / "eval_panda.csv"
        if not path.exists():
            return f"waits for the Panda evaluation of the proof run {proof.id}", []
        evaluation = pd.read_csv(path)
    metrics = pd.read_csv(run_dir / "metrics.csv")
    window = int(spec.get("window", 10))
    out = []
    for column, kind, value, source in conditions:
        table = metrics if source == "training" else evaluation
        where = (f"last {window} iterations" if source == "training"
                 else f"{len(evaluation)} evaluation episodes")
        row = {"column": column, "kind": kind, "value": value, "source": source,
               "where": where, "level": float("nan"), "failed": ""}
        out.append(row)
        if column not in table:
            row["failed"] = f"no column {column} ({source})"
            continue
        # training: the last `window` iterations, each with a value; evaluation: every episode
        tail = table[column].tail(window) if source == "training" else table[column]
        if (source == "training" and len(tail) < window) or len(tail) == 0 \
                or not np.isfinite(tail).all():
            row["failed"] = f"{column} has {int(np.isfinite(tail).sum())} values in the {where}"
            continue
        row["level"] = level = float(tail.mean())
        ok = level >= value if kind == "at_least" else level < value
        if not ok:
            row["failed"] = (f"{column} {level:.3f} {'<' if kind == 'at_least' else '>='} "
                             f"{value:g} ({where})")
    return "", out


def eligibility(plan: Plan, item: Item) -> tuple[bool | None, str]:
    """Whether a phase-2 item may start: None while its phase-1 run or evaluation is missing."""
    src = _source_item(plan, item)
    if not (src.run_dir(plan) / "done.json").exists():
        return None, f"waits for {src.id}"
    ev = _eval_path(plan, Item("eval", src.phase, src.task, src.action_space, src.seed, "panda"))
    if not ev.exists():
        return None, f"waits for the Panda evaluation of {src.id}"
    table = pd.read_csv(ev)
    full = float((table["success"] >= 1.0 - 1e-9).mean())
    need = float(plan.data[item.phase].get("eligible_min_full_episodes", 0.5))
    if full >= need:
        return True, f"{full:.2f} of the evaluation episodes passed every via-point"
    return False, (f"never learned: {full:.2f} of the Panda evaluation episodes passed every "
                   f"via-point (< {need})")


def transfer_not_applicable(plan: Plan, item: Item) -> str:
    """Why an evaluation cannot run at all ("" if it can): a joint-space policy outputs one
    command per joint of the arm it was trained on, so it cannot drive an arm with another
    number of joints (a 7-joint Panda policy on the 6-joint UR5e), and a policy trained with
    ``joint_observations`` cannot read one; other end-effector policies can."""
    from vicesbook.control import JOINT_SPACES
    from vicesbook.robots import arm_spec
    trained = plan.data["defaults"].get("robot", "panda")
    joint_obs = bool(_run_item(plan, item).task_options.get("joint_observations"))
    if item.action_space not in JOINT_SPACES and not joint_obs:
        return ""
    n_trained, n_eval = len(arm_spec(trained).joints), len(arm_spec(item.robot).joints)
    if n_trained == n_eval:
        return ""
    if item.action_space in JOINT_SPACES:
        return (f"not applicable: a {item.action_space} policy of the {n_trained}-joint "
                f"{trained} has no command for the {n_eval}-joint {item.robot}")
    return (f"not applicable: a policy that observes the {n_trained} joints of the {trained} "
            f"cannot read the {n_eval}-joint {item.robot}")


def _prerequisite(plan: Plan, item: Item) -> str:
    """The item that must be done before ``item`` can start ("" if none): an evaluation's run;
    a phase-2 run's phase-1 Panda evaluation (which decides whether it runs at all); for a run
    held by an ``order.gates`` gate, its proof run (or the proof's Panda evaluation, when a
    condition reads the evaluation)."""
    if item.kind == "eval":
        return item.run_id
    if item.kind == "continue":
        return f"eval:{_source_item(plan, item).id}:panda"
    spec = gate_spec(plan, item)
    kind = registered_gate(spec)
    if kind:
        why = GATE_PREREQUISITES.get(kind)
        return why(plan, item, spec[kind]) if why else ""
    if spec and item.run_id != spec["run"]:
        evaluation = any(source == "evaluation" for *_, source in gate_conditions(spec))
        return f"eval:{spec['run']}:panda" if evaluation else spec["run"]
    return ""

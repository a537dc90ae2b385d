"""The wiping proofs: the one run per task-settings preset that must learn before that preset's
other wiping runs may spend CPU.

Tranche 1's proof is ``order.gates.wiping`` (``phase1/wiping/vices/s0``: wiped >= 0.7 over its
last 10 iterations and a mean contact force below the 40 N payload in its Panda evaluation);
tranche 2's is arm D, the ``lineage_wiping_proof`` arm, held to the same wiped level by the
``lineage_wiping`` arm's gate. :func:`proof_table` reads each one as the gate does (its
conditions, :func:`vicesbook.campaign.rules.proof_levels`) and beside it the numbers the issue
asks of it: the training curve's wiped fraction and contact force so far, and the deterministic
Panda evaluation's wiped fraction and contact force against the paper's 28 N.
:func:`report_lines` is ``findings.md``'s section, :func:`proof_curves` the training curves
notebook 07 plots.
"""

from __future__ import annotations

import math

import pandas as pd

from vicesbook.campaign.plan import Plan, _phase_steps, arms, training_items
from vicesbook.campaign.rules import gate_conditions, proof_levels
from vicesbook.campaign.state import _env_steps_done, item_state
from vicesbook.experiments.rundir import read_evaluation, read_metrics

# The paper (section V-C, wiping): "The mean force applied by the policies with variable
# impedance in end-effector space is 28 N, less than the robot's payload."
PAPER_FORCE = 28.0
CURVE_COLUMNS = ("episode/success", "episode/force_mean_contact")


def proof_gates(plan: Plan) -> list[tuple[str, dict]]:
    """Each proof run once, with the gate that reads it: ``(where the gate is registered,
    spec)``, tranche 1's ``order.gates`` first, then the arms' gates that name a run."""
    found = [(f"order.gates.{task}", spec)
             for task, spec in plan.data.get("order", {}).get("gates", {}).items()
             if "run" in spec]
    found += [(f"arm {arm['name']}", arm["gate"]) for arm in arms(plan)
              if "run" in arm.get("gate", {})]
    seen, out = set(), []
    for where, spec in found:
        if spec["run"] not in seen:
            seen.add(spec["run"])
            out.append((where, spec))
    return out


def _item(plan: Plan, run_id: str):
    item = next((x for x in training_items(plan) if x.id == run_id), None)
    if item is None:
        raise ValueError(f"a proof gate names an unknown run {run_id!r}")
    return item


def proof_table(plan: Plan) -> pd.DataFrame:
    """One row per proof run: its preset, state and env steps; the training curve's wiped
    fraction and contact force over the gate's window (so far, while it trains); its Panda
    evaluation (episodes, wiped fraction, contact force, peak force); the paper's 28 N; and the
    gate: ``open``, ``held`` (with the failed conditions) or ``waits`` (what for)."""
    rows = []
    for where, spec in proof_gates(plan):
        item = _item(plan, spec["run"])
        run_dir = item.run_dir(plan)
        state, note = item_state(plan, item)
        window = int(spec.get("window", 10))
        row = {"run": item.run_id, "preset": item.task_options.get("settings", "paper_text"),
               "task": item.task, "gate": where, "state": state, "note": note,
               "env_steps": _env_steps_done(plan, item),
               "env_steps_planned": _phase_steps(plan, item), "window": window,
               "iterations": 0, "paper_force": PAPER_FORCE}
        metrics = run_dir / "metrics.csv"
        if metrics.exists():
            curve = read_metrics(metrics)
            row["iterations"] = len(curve)
            for column in CURVE_COLUMNS:
                if column in curve and len(curve):
                    row[f"train_{column.split('/', 1)[1]}"] = float(
                        curve[column].tail(window).mean())
        evaluation = run_dir / "eval_panda.csv"
        if evaluation.exists():
            ev = read_evaluation(evaluation)
            row.update(eval_episodes=len(ev), eval_success=float(ev["success"].mean()),
                       eval_force_mean_contact=float(ev["force_mean_contact"].mean()),
                       eval_force_max=float(ev["force_max"].max()),
                       eval_collisions=float(ev["collisions"].sum()) if "collisions" in ev
                       else math.nan)
        waiting, levels = proof_levels(plan, spec)
        failed = [c["failed"] for c in levels if c["failed"]]
        row["gate_state"] = "waits" if waiting else ("held" if failed else "open")
        row["gate_why"] = waiting or "; ".join(failed)
        row["gate_conditions"] = "; ".join(_condition_text(c) for c in levels) or \
            "; ".join(_spec_text(spec))
        rows.append(row)
    return pd.DataFrame(rows)


def _spec_text(spec: dict) -> list[str]:
    window = int(spec.get("window", 10))
    return [f"{column} {'>=' if kind == 'at_least' else '<'} {value:g} ("
            + (f"last {window} iterations" if source == "training" else "Panda evaluation") + ")"
            for column, kind, value, source in gate_conditions(spec)]


def _condition_text(c: dict) -> str:
    sign = ">=" if c["kind"] == "at_least" else "<"
    level = "unread" if math.isnan(c["level"]) else f"{c['level']:.3f}"
    return (f"{c['column']} {level} (needs {sign} {c['value']:g}, {c['where']}): "
            + ("fails" if c["failed"] else "holds"))


def proof_curves(plan: Plan) -> pd.DataFrame:
    """The proof runs' training curves, long form: run, preset, env_steps, and the wiped
    fraction and contact force of each iteration (their unbiased episode sample)."""
    parts = []
    for _, spec in proof_gates(plan):
        item = _item(plan, spec["run"])
        metrics = item.run_dir(plan) / "metrics.csv"
        if not metrics.exists():
            continue
        curve = read_metrics(metrics)
        keep = ["env_steps", *[c for c in CURVE_COLUMNS if c in curve]]
        parts.append(curve[keep].assign(run=item.run_id, preset=item.task_options.get(
            "settings", "paper_text")))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def _number(x, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def report_lines(table: pd.DataFrame) -> list[str]:
    """``findings.md``'s section on the proofs: per proof, its state, its training and
    evaluation numbers against the gate and the paper's 28 N, and the gate's outcome."""
    if table.empty:
        return []
    lines = ["", "## The wiping proofs: does the image task learn under each preset", "",
             "A preset's other wiping runs wait for its proof run (vices, seed 0, the 48x48 "
             "image): tranche 1's `order.gates.wiping`, and tranche 2's arm D "
             "(`lineage_wiping_proof`, gate of arm `lineage_wiping`). Training numbers are the "
             "curve's mean over the gate's window (the stochastic policy; so far, while it "
             "trains); evaluation numbers are the deterministic Panda evaluation (mean action, "
             f"randomised starts). Arm D runs after arms A-C, in the plan's order. Paper: VICES pressed with a {PAPER_FORCE:g} N mean "
             "(section V-C), below the 40 N payload.", "",
             "| preset | run | state | env steps | training: wiped, contact force | "
             "evaluation: wiped, contact force, peak (episodes) | gate |",
             "|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        steps = f"{r['env_steps'] / 1e6:.2f}M of {r['env_steps_planned'] / 1e6:.2f}M"
        train = (f"{_number(r.get('train_success'), '.3f')}, "
                 f"{_number(r.get('train_force_mean_contact'), '.1f')} N"
                 if r["iterations"] else "-")
        ev = ("-" if pd.isna(r.get("eval_episodes")) else
              f"{r['eval_success']:.3f}, {r['eval_force_mean_contact']:.1f} N, "
              f"{r['eval_force_max']:.0f} N ({int(r['eval_episodes'])})")
        gate = {"open": "open", "held": f"held: {r['gate_why']}"}.get(
            r["gate_state"], r["gate_why"].replace(f"the proof run {r['run']}", "this run"))
        lines.append(f"| {r['preset']} | {r['run']} | {r['state']} | {steps} | {train} | {ev} "
                     f"| {gate} |")
    lines += [""] + [f"- {r['run']} ({r['gate']}): {r['gate_conditions']}."
                     for _, r in table.iterrows()]
    return lines

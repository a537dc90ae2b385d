"""Free re-analyses of tranche 1: evaluations only, no training, on the committed checkpoints.
They are written as their own table (``data/campaign/reanalysis.csv`` and
``reanalysis_verdicts.csv``) and never overwrite tranche 1's registered verdicts.

* ``unsafe_zero`` (claims 4, 5, 8 and every door and wiping evaluation): the success of an
  episode that a joint limit or an arm collision ended, scored 0 (the settings field
  ``unsafe_success="zero"``). The field acts only on the score, not on the physics or the
  reward, so the re-scored success follows exactly from each evaluation episode's record (a
  stop is its only limit or collision step, since both end the episode); a test re-runs one
  evaluation under the field and checks the two agree to the bit.
* ``sawyer_proximity`` and ``sawyer_threshold_5N`` (claim 9): the phase-1 wiping policies
  evaluated zero-shot on the Sawyer again, under the paper_text settings with the authors'
  proximity wipe rule, or with a 5 N wipe threshold instead of 10 N (the Sawyer's vices
  policy presses 7.4 N). 20 episodes, the same seeds as ``[transfer]``; each run's result is
  ``reanalysis_sawyer_<variant>.csv`` in its run directory (resumable).
* ``stiffness_hits`` (claim 10): the stiffness rise with windows bounded by the hits, on the
  evaluation episodes that pass 4/4 (:func:`vicesbook.campaign.revised.stiffness_rise_hits`),
  from the committed traces.

Each analysis is judged by the tranche-1 rule (bootstrap, registered) and the revised rule
(t-intervals) of the claims it concerns, on seeds 0-2: what would change, not a new verdict.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from vicesbook.campaign import revised
from vicesbook.campaign.findings import _bootstrap_settings, _Data, evaluate_condition, run_values
from vicesbook.campaign.plan import training_items, work_items
from vicesbook.campaign.revised import stiffness_rise_hits
from vicesbook.experiments.rundir import atomic_write_text, read_json
from vicesbook.experiments.stats import bootstrap_ci, per_seed_text

SAWYER_VARIANTS = {"proximity": {"wipe_rule": "proximity"},
                   "threshold_5N": {"wipe_threshold": 5.0}}


def unsafe_stop(rows: pd.DataFrame, task: str) -> pd.Series:
    """Per evaluation episode: did a joint limit (door, wiping: it ends the episode) or an
    arm collision (wiping: it ends the episode) end it?"""
    stop = rows["joint_limit_hits"] > 0
    if task == "wiping":
        stop |= rows["collisions"] > 0
    return stop


def unsafe_zero_table(plan) -> pd.DataFrame:
    """Per run and robot of phase 1 door and wiping: the mean success as registered and with
    safety-stopped episodes scored 0, and how many episodes a stop ended."""
    rows = []
    for item in work_items(plan):
        if item.kind != "eval" or item.phase != "phase1" or item.task not in ("door", "wiping") \
                or item.seed not in plan.seeds or item.robot not in ("panda", "sawyer"):
            continue
        path = item.run_dir(plan) / f"eval_{item.robot}.csv"
        if not path.exists():
            continue
        ev = pd.read_csv(path)
        stop = unsafe_stop(ev, item.task)
        rows.append({"analysis": "unsafe_zero", "task": item.task, "phase": item.phase,
                     "action_space": item.action_space, "seed": item.seed,
                     "robot": item.robot, "value": float(ev["success"].where(~stop, 0.0).mean()),
                     "registered_value": float(ev["success"].mean()),
                     "episodes_stopped": int(stop.sum()), "episodes": len(ev)})
    return pd.DataFrame(rows)


def sawyer_variant_path(run_dir: Path, variant: str) -> Path:
    return Path(run_dir) / f"reanalysis_sawyer_{variant}.csv"


def run_sawyer_variants(plan, variants=tuple(SAWYER_VARIANTS), show_progress: bool = True
                        ) -> int:
    """Evaluate every finished phase-1 wiping run of seeds 0-2 on the Sawyer under each
    variant (skipping those already written); returns how many it ran."""
    from tqdm.auto import tqdm

    from vicesbook.experiments.evaluate import evaluate
    from vicesbook.tasks.settings import PRESETS, resolve_settings
    tr = plan.data.get("transfer", {})
    # variant by variant: the first variant's comparison across the 8 spaces is whole first
    todo = [(it, v) for v in variants for it in training_items(plan)
            if it.phase == "phase1" and it.task == "wiping" and it.seed in plan.seeds
            and (it.run_dir(plan) / "done.json").exists()
            and not sawyer_variant_path(it.run_dir(plan), v).exists()]
    for item, variant in tqdm(todo, desc="re-analysis: Sawyer wiping", disable=not show_progress):
        # the variant on the settings the run recorded (today's paper_text for runs older
        # than the record, which is what they trained under)
        recorded = (read_json(item.run_dir(plan) / "config.json") or {}).get("task_settings")
        base = (resolve_settings("wiping", recorded) if recorded
                else PRESETS["wiping"]["paper_text"])
        settings = base.replace(**SAWYER_VARIANTS[variant]).to_dict()
        table = evaluate(item.run_dir(plan) / "checkpoint.pt", robot="sawyer",
                         episodes=int(tr.get("episodes", 20)), seed=int(tr.get("seed", 10_000)),
                         task_options={"settings": settings})
        table.insert(0, "variant", variant)
        table["train_seed"] = item.seed
        table["settings"] = json.dumps(settings)
        atomic_write_text(sawyer_variant_path(item.run_dir(plan), variant), table.to_csv(index=False))
    return len(todo)


def sawyer_variants_table(plan) -> pd.DataFrame:
    rows = []
    for item in training_items(plan):
        if item.phase != "phase1" or item.task != "wiping" or item.seed not in plan.seeds:
            continue
        base = item.run_dir(plan) / "eval_sawyer.csv"
        for variant in SAWYER_VARIANTS:
            path = sawyer_variant_path(item.run_dir(plan), variant)
            if not path.exists():
                continue
            ev = pd.read_csv(path)
            rows.append({"analysis": f"sawyer_{variant}", "task": "wiping", "phase": "phase1",
                         "action_space": item.action_space, "seed": item.seed,
                         "robot": "sawyer", "value": float(ev["success"].mean()),
                         "registered_value": (float(pd.read_csv(base)["success"].mean())
                                              if base.exists() else math.nan),
                         "force_mean_contact": float(ev["force_mean_contact"].mean()),
                         "episodes": len(ev)})
    return pd.DataFrame(rows)


def stiffness_hits_table(plan) -> pd.DataFrame:
    from vicesbook.tasks.path_following import VIA_OFFSETS
    rows = []
    for seed in plan.seeds:
        run = plan.runs_dir / "phase1" / "path_following" / "vices" / f"s{seed}"
        trace, old = run / "trace_panda.csv", run / "stiffness_rise.json"
        if not trace.exists():
            continue
        t = pd.read_csv(trace)
        full = t.groupby("episode")["n_hit"].max() >= len(VIA_OFFSETS)
        registered = json.loads(old.read_text()).get("value") if old.exists() else None
        rows.append({"analysis": "stiffness_hits", "task": "path_following", "phase": "phase1",
                     "action_space": "vices", "seed": seed, "robot": "panda",
                     "value": stiffness_rise_hits(t, VIA_OFFSETS),
                     "registered_value": math.nan if registered is None else float(registered),
                     "episodes": int(full.sum())})
    return pd.DataFrame(rows)


# which claim conditions each analysis substitutes: (analysis, claim id, statistic replaced)
SUBSTITUTIONS = (("unsafe_zero", 4, "eval_success"), ("unsafe_zero", 5, "eval_success"),
                 ("unsafe_zero", 6, "eval_success"),
                 ("sawyer_proximity", 9, "eval_success"),
                 ("sawyer_threshold_5N", 9, "eval_success"),
                 ("stiffness_hits", 10, None))


def _values_for(table: pd.DataFrame, analysis: str, task: str, space: str, robot: str
                ) -> dict[int, float]:
    sel = table[(table["analysis"] == analysis) & (table["task"] == task)
                & (table["action_space"] == space) & (table["robot"] == robot)]
    return {int(r["seed"]): float(r["value"]) for _, r in sel.iterrows()
            if not math.isnan(r["value"])}


def verdicts(plan, table: pd.DataFrame, data=None) -> pd.DataFrame:
    """Each analysis judged by the registered (bootstrap) and revised (t-interval) rules of
    the claims it concerns, on seeds 0-2: its statistic replaced in the conditions that read
    it, every other condition as the tranche-1 data give it."""
    data = data or _Data(plan)
    fcfg = plan.data.get("findings", {})
    confidence, min_seeds = revised._stats_settings(plan)
    column = {"name": "tranche 1 seeds", "seeds": list(plan.seeds)}
    rows = []
    for analysis, cid, statistic in SUBSTITUTIONS:
        if table.empty or analysis not in set(table["analysis"]):
            continue
        for rule in ("registered", "revised"):
            claims = plan.data["claims"] if rule == "registered" else \
                plan.data["tranche2"]["claims"]
            claim = next(c for c in claims if c["id"] == cid)
            outcomes, reasons = [], []
            for cond in claim["conditions"]:
                if "of" in cond:  # none of the substituted claims has an "any" condition
                    continue
                robot = cond.get("robot", "panda")
                spaces = list(dict.fromkeys(cond.get("spaces") or
                                            [cond["space"], *cond.get("among", [])]))
                substituted = statistic is None or cond["statistic"] == statistic
                per_space = {}
                for sp in spaces:
                    vals = (_values_for(table, analysis, claim["task"], sp, robot) if substituted
                            else _unsubstituted_values(table, data, column, analysis, rule,
                                                       claim, cond, sp, robot))
                    per_space[sp] = vals
                o, why = _judge(rule, cond, per_space, fcfg, confidence, min_seeds)
                outcomes.append(o)
                if why:
                    reasons.append(why)
            verdict = revised.VERDICTS[revised._combine(outcomes)]
            rows.append({"analysis": analysis, "claim": cid, "rule": rule, "verdict": verdict,
                         "conditions": " ".join(outcomes), "reasons": " | ".join(reasons)})
    return pd.DataFrame(rows)


def _unsubstituted_values(table: pd.DataFrame, data, column: dict, analysis: str, rule: str,
                          claim: dict, cond: dict, sp: str, robot: str) -> dict[int, float]:
    """A condition the analysis does not substitute: its values as the tranche-1 data give
    them (for ``unsafe_zero``, the transfer drop of its re-scored successes)."""
    if cond["statistic"] == "transfer_drop" and analysis == "unsafe_zero":
        a = _values_for(table, analysis, claim["task"], sp, "panda")
        b = _values_for(table, analysis, claim["task"], sp, "sawyer")
        return {s: a[s] - b[s] for s in a if s in b}
    if rule == "revised":
        vals, _ = revised.column_values(data, column, claim, cond, sp)
        return vals
    return run_values(data, cond["statistic"], cond.get(
        "phase", claim["phase"]), claim["task"], sp, robot,
        cond.get("column"), cond.get("level"), cond.get("window", 5))


def _judge(rule: str, cond: dict, per_space: dict, fcfg: dict, confidence: float,
           min_seeds: int) -> tuple[str, str]:
    """One condition's outcome and reason on per-space values, by the registered rule
    (bootstrap, :func:`evaluate_condition`) or the revised one (t-intervals,
    :func:`vicesbook.campaign.revised.judge`)."""
    if rule == "registered":
        summaries = {}
        for sp, vals in per_space.items():
            mean, lo, hi, n = bootstrap_ci(list(vals.values()),
                                           *_bootstrap_settings(fcfg))
            summaries[sp] = {"mean": mean, "ci_low": lo, "ci_high": hi, "n": n}
        ok, why = evaluate_condition(cond, summaries, int(fcfg.get("min_seeds", 3)))
        return {True: "holds", False: "fails", None: "insufficient"}[ok], why
    sides = {sp: revised._side(v, confidence) for sp, v in per_space.items()}
    return revised.judge(cond, sides, {}, min_seeds, confidence)


def reanalysis_table(plan) -> pd.DataFrame:
    parts = [unsafe_zero_table(plan), sawyer_variants_table(plan), stiffness_hits_table(plan)]
    parts = [p for p in parts if not p.empty]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def report_lines(table: pd.DataFrame, judged: pd.DataFrame) -> list[str]:
    """``findings.md``'s re-analysis section: per analysis, the per-space numbers (mean over
    seeds 0-2 as registered and re-analysed, per seed) and what the rules then say."""
    lines = ["", "## Re-analyses of tranche 1 (evaluations only; registered verdicts unchanged)",
             "", "See `vicesbook/campaign/reanalysis.py` for each analysis. Values: the "
             "mean over seeds 0-2 as registered -> re-analysed, per seed re-analysed."]
    if table.empty:
        return lines + ["", "None yet."]
    for (analysis, robot), g in table.groupby(["analysis", "robot"], sort=False):
        lines += ["", f"### {analysis}, {robot}", ""]
        for (task, space), s in g.groupby(["task", "action_space"], sort=False):
            per = {int(r["seed"]): r["value"] for _, r in s.iterrows()}
            extra = (f", {int(s['episodes_stopped'].sum())} of {int(s['episodes'].sum())} "
                     "episodes ended by a safety stop" if "episodes_stopped" in s
                     and s["episodes_stopped"].notna().all() else "")
            lines.append(f"- {task} {space}: {s['registered_value'].mean():.3g} -> "
                         f"{s['value'].mean():.3g} ({per_seed_text(per)}){extra}")
    if not judged.empty:
        lines += ["", "| analysis | claim | registered rule | revised rule |", "|---|---|---|---|"]
        for (analysis, cid), g in judged.groupby(["analysis", "claim"], sort=False):
            by = {r["rule"]: r["verdict"] for _, r in g.iterrows()}
            lines.append(f"| {analysis} | {cid} | {by.get('registered', '-')} | "
                         f"{by.get('revised', '-')} |")
    return lines


__all__ = ["unsafe_zero_table", "run_sawyer_variants", "sawyer_variants_table",
           "stiffness_hits_table", "reanalysis_table", "verdicts", "report_lines"]

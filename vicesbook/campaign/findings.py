"""Tranche 1's statistics and verdicts: the per-run values of a statistic (:func:`run_values`),
their bootstrap CIs over seeds, each claim judged by its plan rule (:func:`findings`), and the
ablation against phase 1 (:func:`ablation`)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from vicesbook.campaign.plan import Plan, _phase_items, load_plan
from vicesbook.campaign.state import item_state
from vicesbook.campaign.tables import curves_table, evaluations_table
from vicesbook.experiments.rundir import read_json
from vicesbook.experiments.stats import bootstrap_ci, bootstrap_diff_ci


class _Data:
    """Per-run inputs of the statistics, loaded once. The statistics read the runs of
    ``seeds`` only (default: the plan's tranche-1 seeds, ``[defaults] seeds``), so that later
    seeds never enter a verdict registered for earlier ones; :meth:`view` gives the same data
    for another seed set."""

    def __init__(self, plan: Plan, seeds=None) -> None:
        self.plan = plan
        self.evals = evaluations_table(plan)
        self.curves = curves_table(plan)
        self.seeds = list(plan.seeds if seeds is None else seeds)

    def view(self, seeds) -> "_Data":
        """The same loaded tables, read for ``seeds``."""
        other = object.__new__(_Data)
        other.plan, other.evals, other.curves, other.seeds = (self.plan, self.evals,
                                                              self.curves, list(seeds))
        return other

    def eval_runs(self, phase, task, space, robot) -> dict[int, pd.DataFrame]:
        e = self.evals
        if e.empty:
            return {}
        sel = e[(e["phase"] == phase) & (e["task"] == task) & (e["action_space"] == space)
                & (e["robot"] == robot) & e["train_seed"].isin(self.seeds)]
        return {int(s): g for s, g in sel.groupby("train_seed")}

    def curve_runs(self, phase, task, space) -> dict[int, pd.DataFrame]:
        c = self.curves
        if c.empty:
            return {}
        sel = c[(c["phase"] == phase) & (c["task"] == task) & (c["action_space"] == space)
                & c["seed"].isin(self.seeds)]
        out = {}
        for seed, g in sel.groupby("seed"):
            run_dir = self.plan.runs_dir / phase / task / space / f"s{int(seed)}"
            if (run_dir / "done.json").exists():  # curves count from finished runs only
                out[int(seed)] = g
        return out


def _mean_col(col):
    return lambda g: float(g[col].mean()) if col in g and g[col].notna().any() else math.nan


def run_values(data: _Data, statistic: str, phase: str, task: str, space: str,
               robot: str = "panda", column: str | None = None, level: float | None = None,
               window: int = 5) -> dict[int, float]:
    """The per-seed values of one statistic (see the plan's comments)."""
    per_episode = {"eval_success": "success", "eval_return": "return", "eval_energy": "energy",
                   "eval_force_mean_contact": "force_mean_contact",
                   "eval_joint_limit_hits": "joint_limit_hits"}
    if statistic in per_episode:
        return {s: _mean_col(per_episode[statistic])(g)
                for s, g in data.eval_runs(phase, task, space, robot).items()}
    if statistic == "eval_full_success":
        return {s: float((g["success"] >= 1 - 1e-9).mean())
                for s, g in data.eval_runs(phase, task, space, robot).items()}
    if statistic == "transfer_drop":
        a = run_values(data, "eval_success", phase, task, space, "panda")
        b = run_values(data, "eval_success", phase, task, space, "sawyer")
        return {s: a[s] - b[s] for s in a if s in b}
    if statistic in ("energy_change", "success_change"):
        src = data.plan.data.get("phase2", {}).get("from", "phase1")
        key = "eval_energy" if statistic == "energy_change" else "eval_success"
        before = run_values(data, key, src, task, space, "panda")
        after = run_values(data, key, "phase2", task, space, "panda")
        if statistic == "energy_change":
            return {s: (after[s] - before[s]) / before[s] for s in after
                    if s in before and before[s]}
        return {s: after[s] - before[s] for s in after if s in before}
    if statistic == "final_curve":
        return {s: float(g[column].tail(window).mean())
                for s, g in data.curve_runs(phase, task, space).items() if column in g}
    if statistic == "steps_to_level":
        out = {}
        for s, g in data.curve_runs(phase, task, space).items():
            if column not in g:
                continue
            smooth = g[column].rolling(window, min_periods=window).mean().to_numpy()
            hit = np.nonzero(smooth >= level)[0]
            out[s] = float(g["env_steps"].iloc[hit[0]]) if hit.size else math.inf
        return out
    if statistic == "stiffness_rise":
        out = {}
        for seed in data.seeds:
            path = data.plan.runs_dir / phase / task / space / f"s{seed}" / "stiffness_rise.json"
            value = read_json(path)
            if value is not None and value.get("value") is not None:
                out[seed] = float(value["value"])
        return out
    raise ValueError(f"unknown statistic {statistic!r}")


def _space_summary(data: _Data, cond: dict, claim: dict, space: str, cache: dict) -> dict:
    fcfg = data.plan.data.get("findings", {})
    key = (cond["statistic"], cond.get("phase", claim["phase"]), claim["task"], space,
           cond.get("robot", "panda"), cond.get("column"), cond.get("level"),
           cond.get("window", 5))
    if key not in cache:
        vals = run_values(data, key[0], key[1], key[2], key[3], key[4], key[5], key[6], key[7])
        mean, lo, hi, n = bootstrap_ci(list(vals.values()), *_bootstrap_settings(fcfg))
        cache[key] = {"statistic": key[0], "phase": key[1], "task": key[2], "action_space": space,
                      "robot": key[4], "column": key[5], "level": key[6], "mean": mean,
                      "ci_low": lo, "ci_high": hi, "n": n,
                      "seeds": " ".join(str(s) for s in sorted(vals)),
                      "per_seed": json.dumps({str(k): v for k, v in sorted(vals.items())})}
        # phase 2: seeds skipped as never learned have no value; the others are needed
        min_seeds = int(fcfg.get("min_seeds", 3))
        skipped = _phase2_skipped(data, claim, cond, space)
        cache[key]["required"] = (min_seeds if skipped is None
                                  else max(1, min_seeds - len(skipped[0])))
        cache[key]["skipped_seeds"] = " ".join(str(x) for x in skipped[0]) if skipped else ""
    return cache[key]


def _phase2_skipped(data: _Data, claim: dict, cond: dict, space: str
                    ) -> tuple[list[int], int] | None:
    """For a phase-2 statistic of ``space``: ``(seeds whose phase-2 run was skipped as never
    learned, number of its phase-2 runs)``; None for any other statistic."""
    if cond.get("phase", claim["phase"]) != "phase2" and not cond["statistic"].endswith("_change"):
        return None
    plan = data.plan
    if "phase2" not in plan.data or space not in plan.data["phase2"]["action_spaces"]:
        return None
    items = [x for seed in data.seeds for x in _phase_items(plan, "phase2", seed)
             if x.task == claim["task"] and x.action_space == space]
    if not items:
        return None
    return sorted(x.seed for x in items if item_state(plan, x)[0] == "skipped"), len(items)


def _excluded(data: _Data, claim: dict, cond: dict, space: str) -> bool:
    """Phase-2 spaces whose every seed was skipped (never learned) leave the comparison."""
    skipped = _phase2_skipped(data, claim, cond, space)
    return skipped is not None and len(skipped[0]) == skipped[1]


IF_SKIPPED = ("fails", "holds")


def _skipped_note(summary: dict) -> str:
    seeds = summary.get("skipped_seeds", "")
    # read back from findings_values.csv, "" is NaN and a lone seed an integer
    if isinstance(seeds, (int, float, np.integer, np.floating)):
        seeds = "" if math.isnan(seeds) else str(int(seeds))
    seeds = seeds or ""
    if not seeds:
        return ""
    return f" (seed{'s' if ' ' in seeds else ''} {seeds} never learned)"


def _needed(s: dict | None, min_seeds: int) -> tuple[int, int]:
    """``(n, seeds needed)`` of a space's summary (``required`` where the summary sets it)."""
    if s is None:
        return 0, min_seeds
    return s["n"], int(s.get("required", min_seeds))


def evaluate_condition(cond: dict, summaries: dict[str, dict], min_seeds: int,
                       excluded: set[str] = frozenset()) -> tuple[bool | None, str]:
    """One rule condition on per-space summaries ``{space: {mean, ci_low, ci_high, n}}``:
    True / False, or None when a space it names has fewer values than it needs
    (``min_seeds``, or the summary's ``required``: a phase-2 statistic needs ``min_seeds`` less
    the seeds skipped as never learned, at least 1).

    ``excluded`` spaces (phase 2: every seed never learned) have no value. An above / below
    condition on such a space fails (the claim names a space that never learned) unless the
    condition says ``if_skipped = "holds"`` (a claim that the space does *not* do something,
    e.g. keep its success); ``best`` fails when its ``space`` is excluded and leaves excluded
    spaces out of ``among``."""
    kind = cond["kind"]
    if_skipped = cond.get("if_skipped", "fails")
    if if_skipped not in IF_SKIPPED:
        raise ValueError(f"claim condition if_skipped = {if_skipped!r}; choose one of "
                         f"{', '.join(IF_SKIPPED)}")
    if kind in ("above", "below"):
        bound, value = cond.get("bound", "mean"), float(cond["value"])
        named = [sp for sp in cond["spaces"] if sp not in excluded]
        short = [f"{space}: n={n} < {need}" for space in named
                 for n, need in [_needed(summaries.get(space), min_seeds)] if n < need]
        if short:  # insufficient data first, as the plan's rule reads; every space short
            return None, "; ".join(short)
        skipped = [sp for sp in cond["spaces"] if sp in excluded]
        if skipped and if_skipped == "fails":
            return False, (f"{', '.join(skipped)}: skipped in this phase (never learned), no "
                           f"{cond['statistic']}")
        failed = [f"{space}: {cond['statistic']} {bound} {x:.4g} "
                  f"{'<' if kind == 'above' else '>='} {value:g}" for space in named
                  for x in [summaries[space][bound]]
                  if not (x >= value if kind == "above" else x < value)]
        return (False, "; ".join(failed)) if failed else (True, "")  # every space that fails
    if kind == "best":
        space, among = cond["space"], [a for a in cond["among"] if a not in excluded]
        short = [f"{a}: n={n} < {need}" for a in among
                 for n, need in [_needed(summaries.get(a), min_seeds)] if n < need]
        if short:
            return None, "; ".join(short)
        if space in excluded:
            return False, f"{space} was skipped in this phase (never learned)"
        me = summaries[space]["mean"]
        others = {a: summaries[a]["mean"] for a in among if a != space}
        better = (lambda x, y: x > y) if cond.get("direction", "max") == "max" else \
            (lambda x, y: x < y)
        beaten = [a for a, v in others.items() if not better(me, v)]
        if beaten:
            return False, (f"{space} ({me:.4g}) is not strictly "
                           f"{'above' if cond.get('direction', 'max') == 'max' else 'below'} "
                           + ", ".join(f"{a} ({others[a]:.4g})" for a in beaten))
        return True, ""
    raise ValueError(f"unknown condition kind {kind!r}; choose one of above, below, best, any")


def _claim_verdict(data: _Data, claim: dict, cache: dict, min_seeds: int,
                   provisional: bool = False) -> tuple[str, list[str], set[str]]:
    """``(verdict, reasons, excluded spaces)`` of one claim by its plan rule, with at least
    ``min_seeds`` seeds per space (phase 2: less the seeds skipped as never learned). With
    ``provisional``, one seed per space is enough: the verdict the rule gives on the seeds
    finished so far."""
    verdicts, reasons, excluded_all = [], [], set()

    def summaries_for(cond, spaces):
        out = {sp: _space_summary(data, cond, claim, sp, cache) for sp in spaces}
        return {sp: {**s, "required": 1} for sp, s in out.items()} if provisional else out

    for cond in claim["conditions"]:
        if cond["kind"] == "any":
            per_space = []
            for space in cond["spaces"]:
                subs = []
                for sub in cond["of"]:
                    ex = {space} if _excluded(data, claim, sub, space) else set()
                    excluded_all |= ex
                    subs.append(evaluate_condition(
                        {"if_skipped": cond.get("if_skipped", "fails"), **sub,
                         "spaces": [space]},
                        summaries_for(sub, [space]), min_seeds, ex))
                if any(v is True for v, _ in subs):
                    per_space.append((True, ""))
                elif any(v is None for v, _ in subs):
                    per_space.append((None, "; ".join(r for v, r in subs if v is None)))
                else:
                    per_space.append((False, " and ".join(r for _, r in subs)))
            v = (None if any(x is None for x, _ in per_space) else
                 all(x for x, _ in per_space))
            why = "; ".join(r for x, r in per_space if x is not True)
        else:
            spaces = cond.get("spaces") or cond.get("among")
            ex = {s for s in spaces if _excluded(data, claim, cond, s)}
            excluded_all |= ex
            v, why = evaluate_condition(cond, summaries_for(cond, spaces), min_seeds, ex)
        verdicts.append(v)
        if why:
            reasons.append(why)
    if any(v is None for v in verdicts):
        verdict = "insufficient data"
    elif all(verdicts):
        verdict = "reproduced"
    else:
        verdict = "not reproduced"
    return verdict, reasons, excluded_all


def findings(plan: Plan | None = None, data: _Data | None = None
             ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(claims, values)``: one row per claim with its verdict by the plan's rule, and the
    per-space values (mean, bootstrap CI over seeds, n) behind it.

    While a claim lacks seeds (``insufficient data``), its ``provisional`` verdict is what the
    same rule gives on the seeds finished so far (one per space is enough; still
    ``insufficient data`` where a space has none), with its ``provisional_reasons``: where
    the claim leans, not a result. Once the seeds are in, it equals ``verdict``."""
    plan = plan or load_plan()
    data = data or _Data(plan)
    min_seeds = int(plan.data.get("findings", {}).get("min_seeds", 3))
    spaces_all = plan.data["phase1"]["action_spaces"]
    claim_rows, value_rows = [], []
    for claim in plan.data.get("claims", []):
        cache: dict = {}
        verdict, reasons, excluded_all = _claim_verdict(data, claim, cache, min_seeds)
        # the same rule on the seeds in hand (one is enough) while min_seeds are not all in
        provisional, provisional_reasons, _ = (
            (verdict, reasons, excluded_all) if verdict != "insufficient data" else
            _claim_verdict(data, claim, cache, 1, provisional=True))
        main = {"statistic": claim["statistic"], "robot": claim.get("robot", "panda"),
                **{k: claim[k] for k in ("column", "level", "window") if k in claim}}
        shown = {sp: _space_summary(data, main, claim, sp, cache) for sp in spaces_all}
        value_rows += [{"claim": claim["id"], **s} for s in cache.values()]
        claim_rows.append({
            "claim": claim["id"], "task": claim["task"], "phase": claim["phase"],
            "statistic": claim["statistic"], "robot": main["robot"], "unit": claim["unit"],
            "values": "; ".join(
                (f"{sp}: {s['mean']:.3g} [{s['ci_low']:.3g}, {s['ci_high']:.3g}] n={s['n']}"
                 if s["n"] else f"{sp}: n=0") + _skipped_note(s) for sp, s in shown.items()),
            "paper": claim["statement"], "rule": claim["rule"], "verdict": verdict,
            "reasons": " | ".join(reasons),
            "excluded": " ".join(sorted(excluded_all)),
            "provisional": provisional,
            "provisional_reasons": " | ".join(provisional_reasons),
        })
    values = pd.DataFrame(value_rows).drop_duplicates(
        subset=["claim", "statistic", "phase", "task", "action_space", "robot", "column",
                "level"]) if value_rows else pd.DataFrame()
    return pd.DataFrame(claim_rows), values


# The ablation's statistics: (statistic, arm). steps_to_level takes its column, level and window
# from the task's phase-1 claims (door 0.9, wiping 0.5 in the campaign's plan).
ABLATION_STATISTICS = (("eval_success", "panda"), ("eval_return", "panda"),
                       ("eval_force_mean_contact", "panda"), ("eval_energy", "panda"),
                       ("eval_joint_limit_hits", "panda"), ("eval_success", "sawyer"),
                       ("transfer_drop", "panda"), ("steps_to_level", "panda"))


def _task_level(plan: Plan, task: str, phase: str) -> dict | None:
    """The first ``steps_to_level`` condition (column, level, window) of ``task``'s claims in
    ``phase``; None if its claims have none."""
    for claim in plan.data.get("claims", []):
        if claim["task"] != task:
            continue
        # an "any" condition holds its statistics in "of"
        for cond in (c for top in claim["conditions"] for c in [top, *top.get("of", [])]):
            if (cond.get("statistic") == "steps_to_level"
                    and cond.get("phase", claim["phase"]) == phase):
                return {"column": cond["column"], "level": float(cond["level"]),
                        "window": int(cond.get("window", 5))}
    return None


def _bootstrap_settings(fcfg: dict) -> tuple[float, int, int]:
    """The plan's ``[findings]`` bootstrap: (confidence, samples, seed)."""
    return (float(fcfg.get("confidence", 0.95)), int(fcfg.get("bootstrap_samples", 10_000)),
            int(fcfg.get("bootstrap_seed", 0)))


def _side(values: dict[int, float], fcfg: dict) -> dict:
    """Mean, bootstrap CI and n of one side's per-seed values (inf: a run never got there)."""
    with np.errstate(invalid="ignore"):
        mean, lo, hi, n = bootstrap_ci(list(values.values()), *_bootstrap_settings(fcfg))
    return {"mean": mean, "ci_low": lo, "ci_high": hi, "n": n,
            "seeds": " ".join(str(k) for k in sorted(values)),
            "per_seed": json.dumps({str(k): v for k, v in sorted(values.items())})}


def ablation(plan: Plan | None = None, data: _Data | None = None) -> pd.DataFrame:
    """The plan's ``[ablation]`` against its baseline, as numbers: per task, action space and
    statistic (:data:`ABLATION_STATISTICS`), the baseline (``phase1``, under its profile) and
    the ablation (the same cells under ``[ablation] profile``), each a mean
    with its bootstrap CI over seeds and n, and the difference ``ablation - baseline`` with its
    CI (:func:`bootstrap_diff_ci`, seeds resampled per side). No rule and no verdict: the plan
    wrote none. Empty if the plan has no ablation. ``steps_to_level`` counts finished runs
    only; where a side's run never reached the level its mean is inf and the difference NaN."""
    plan = plan or load_plan()
    if "ablation" not in plan.data:
        return pd.DataFrame()
    data = data or _Data(plan)
    fcfg = plan.data.get("findings", {})
    cfg = plan.data["ablation"]
    base = "phase1"
    rows = []
    for task in cfg["tasks"]:
        for space in cfg["action_spaces"]:
            for statistic, robot in ABLATION_STATISTICS:
                level = {"column": None, "level": None, "window": 5}
                if statistic == "steps_to_level":
                    level = _task_level(plan, task, base)
                    if level is None:
                        continue
                sides = {name: run_values(data, statistic, phase, task, space, robot,
                                          level["column"], level["level"], level["window"])
                         for name, phase in (("base", base), ("ablation", "ablation"))}
                diff = bootstrap_diff_ci(list(sides["base"].values()),
                                         list(sides["ablation"].values()),
                                         *_bootstrap_settings(fcfg))
                row = {"task": task, "action_space": space, "statistic": statistic,
                       "robot": robot, **level, "base_phase": base,
                       "base_profile": plan.data["phase1"].get("profile", "paper"),
                       "ablation_profile": cfg.get("profile", "paper")}  # as _phase_items
                for name, values in sides.items():
                    row.update({f"{name}_{k}": v for k, v in _side(values, fcfg).items()})
                row.update(diff_mean=diff[0], diff_ci_low=diff[1], diff_ci_high=diff[2])
                rows.append(row)
    return pd.DataFrame(rows)

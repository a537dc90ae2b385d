"""Tranche 2's findings: the revised rules (``[[tranche2.claims]]`` of ``plan.toml``) judged
on each column of ``[[tranche2.columns]]`` (a seed set, and a map from the claims' phases to
the phase tables it reads: the lineage column reads ``lineage_phase1`` / ``lineage_phase2``).

A condition holds, fails or is unresolved by Student-t intervals over seeds (comparisons: Welch
intervals of the difference), see :mod:`vicesbook.experiments.stats` and the plan's comments;
a claim is reproduced (every condition holds), not reproduced (one fails), inconclusive, or
"insufficient data" (a space it names has fewer than ``min_seeds`` values). Tranche 1's
registered verdicts (:func:`vicesbook.campaign.findings.findings`) are never touched.

For notebooks: :func:`revised_findings` -> ``(claims, values)`` tables, :func:`report_lines`.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from vicesbook.campaign.findings import _Data, run_values
from vicesbook.campaign.plan import _phase_items, load_plan
from vicesbook.campaign.state import item_state
from vicesbook.experiments.stats import per_seed_text, t_interval, welch_interval

OUTCOMES = ("holds", "fails", "unresolved", "insufficient")


def _stats_settings(plan) -> tuple[float, int]:
    st = plan.data.get("tranche2", {}).get("statistics", {})
    return float(st.get("confidence", 0.95)), int(st.get("min_seeds", 2))


def columns(plan) -> list[dict]:
    return list(plan.data.get("tranche2", {}).get("columns", []))


def _phase(column: dict, phase: str) -> str:
    return column.get("phases", {}).get(phase, phase)


def stiffness_rise_hits(trace: pd.DataFrame, via_offsets: np.ndarray) -> float:
    """Claim 10's revised statistic: per hit with a next via-point, the mean commanded
    stiffness on the axis towards the next via-point over the steps from this hit to the next
    (after) minus its mean over the steps from the previous hit to this one (before), on the
    evaluation episodes that pass all the via-points; the mean over those hits (1/s^2). NaN
    without such an episode. Windows bounded by the hits never straddle a neighbouring hit, as
    the fixed 10-step windows of tranche 1 did (segments are 5-14 steps long)."""
    rises = []
    n_via = len(via_offsets)
    for _, ep in trace.sort_values(["episode", "step"]).groupby("episode"):
        hits = ep["n_hit"].to_numpy()
        if hits.max() < n_via:
            continue
        # the step at which each via-point was passed (several in one step: the same step)
        at = [int(np.argmax(hits >= h)) for h in range(1, n_via + 1)]
        for h in range(1, n_via):  # via-point h-1 was just passed; the next is h
            axis = int(np.argmax(np.abs(via_offsets[h] - via_offsets[h - 1])))
            k = ep[f"stiffness_{axis}"].to_numpy()
            start = at[h - 2] + 1 if h >= 2 else 0
            before, after = k[start:at[h - 1] + 1], k[at[h - 1] + 1:at[h] + 1]
            if before.size and after.size:
                rises.append(after.mean() - before.mean())
    return float(np.mean(rises)) if rises else math.nan


def _trace_values(data, phase: str, task: str, space: str) -> dict[int, float]:
    from vicesbook.tasks.path_following import VIA_OFFSETS
    out = {}
    for seed in data.seeds:
        path = data.plan.runs_dir / phase / task / space / f"s{seed}" / "trace_panda.csv"
        if path.exists():
            value = stiffness_rise_hits(pd.read_csv(path), VIA_OFFSETS)
            if not math.isnan(value):
                out[seed] = value
    return out


def column_values(data, column: dict, claim: dict, cond: dict, space: str
                  ) -> tuple[dict[int, float], list[int]]:
    """``(per-seed values, seeds skipped as never learned)`` of one condition's statistic for
    ``space`` on ``column``'s seeds and phases."""
    plan = data.plan
    view = data.view(column["seeds"])
    statistic = cond["statistic"]
    phase = _phase(column, cond.get("phase", claim["phase"]))
    robot = cond.get("robot", "panda")
    task = claim["task"]
    skipped: list[int] = []
    if statistic in ("energy_change_abs", "success_change"):
        phase = _phase(column, "phase2")
    if phase in plan.data and "from" in plan.data[phase]:  # a continued phase: who was skipped
        skipped = sorted(x.seed for seed in column["seeds"]
                         for x in _phase_items(plan, phase, seed, [task], [space])
                         if item_state(plan, x)[0] == "skipped")
    if statistic in ("energy_change_abs", "success_change"):
        src = plan.data[phase]["from"]
        key = "eval_energy" if statistic == "energy_change_abs" else "eval_success"
        before = run_values(view, key, src, task, space, "panda")
        after = run_values(view, key, phase, task, space, "panda")
        return {s: after[s] - before[s] for s in after if s in before}, skipped
    if statistic == "steps_to_level":
        out = {}
        column_name, level, window = cond["column"], cond["level"], cond.get("window", 5)
        for s, g in view.curve_runs(phase, task, space).items():
            if column_name not in g:
                continue
            smooth = g[column_name].rolling(window, min_periods=window).mean().to_numpy()
            hit = np.nonzero(smooth >= level)[0]
            # never reached: censored at the run's own env steps (registered)
            out[s] = float(g["env_steps"].iloc[hit[0]] if hit.size else g["env_steps"].iloc[-1])
        return out, skipped
    if statistic == "stiffness_rise_hits":
        return _trace_values(view, phase, task, space), skipped
    vals = run_values(view, statistic, phase, task, space, robot, cond.get("column"),
                      cond.get("level"), cond.get("window", 5))
    return vals, skipped


def _side(values: dict[int, float], confidence: float) -> dict:
    mean, low, high, n = t_interval(list(values.values()), confidence)
    return {"mean": mean, "low": low, "high": high, "n": n, "values": values}


def _interval_outcome(kind: str, s: dict, value: float, bound: str) -> str:
    if bound == "mean":
        ok = s["mean"] >= value if kind == "above" else s["mean"] < value
        return "holds" if ok else "fails"
    low, high = s["low"], s["high"]
    if kind == "above":
        return "holds" if low >= value else "fails" if high < value else "unresolved"
    return "holds" if high < value else "fails" if low >= value else "unresolved"


def judge(cond: dict, sides: dict[str, dict], skipped: dict[str, list[int]],
          min_seeds: int, confidence: float) -> tuple[str, str]:
    """One condition's outcome (:data:`OUTCOMES`) and its reason on per-space sides
    (``{space: {mean, low, high, n, values}}``) and skipped seeds (phase 2: never learned)."""
    kind = cond["kind"]
    excluded = {sp for sp, s in sides.items() if s["n"] == 0 and skipped.get(sp)
                and len(skipped[sp]) >= 1}
    if kind in ("above", "below", "seed_max_above"):
        value, bound = float(cond["value"]), cond.get("bound", "interval")
        outcomes, why = [], []
        for sp in cond["spaces"]:
            s = sides[sp]
            if sp in excluded:
                holds = cond.get("if_skipped", "fails") == "holds"
                outcomes.append("holds" if holds else "fails")
                if not holds:
                    why.append(f"{sp}: never learned (no {cond['statistic']})")
                continue
            if s["n"] < (1 if kind == "seed_max_above" else min_seeds):
                outcomes.append("insufficient")
                why.append(f"{sp}: n={s['n']}")
                continue
            if kind == "seed_max_above":
                best = max(s["values"].values())
                o = "holds" if best >= value else "fails"
                if o != "holds":
                    why.append(f"{sp}: best seed {best:.3g} < {value:g}")
            else:
                o = _interval_outcome(kind, s, value, bound)
                if o != "holds":
                    side = "above" if kind == "above" else "below"
                    why.append(f"{sp}: {cond['statistic']} {s['mean']:.3g} "
                               f"[{s['low']:.3g}, {s['high']:.3g}], needs {side} {value:g}: "
                               f"{o}")
            outcomes.append(o)
        return _combine(outcomes), "; ".join(why)
    if kind == "best":
        space = cond["space"]
        maximise = cond.get("direction", "max") == "max"
        if space in excluded:
            return "fails", f"{space} never learned"
        among = [a for a in cond["among"] if a != space and a not in excluded]
        short = [f"{a}: n={sides[a]['n']}" for a in [space, *among]
                 if sides[a]["n"] < min_seeds]
        if short:
            return "insufficient", "; ".join(short)
        outcomes, why = [], []
        me = list(sides[space]["values"].values())
        for a in among:
            other = list(sides[a]["values"].values())
            # the space's advantage over a: positive is better for the claim
            d, lo, hi = welch_interval(me, other, confidence) if maximise else \
                welch_interval(other, me, confidence)
            o = "holds" if lo > 0 else "fails" if hi < 0 else "unresolved"
            if o != "holds":
                why.append(f"{space} vs {a}: advantage {d:.3g} [{lo:.3g}, {hi:.3g}] ({o})")
            outcomes.append(o)
        return _combine(outcomes), "; ".join(why)
    raise ValueError(f"unknown revised condition kind {kind!r}; choose one of above, below, "
                     "best, seed_max_above, any")


def _combine(outcomes: list[str]) -> str:
    """Every part must hold: insufficient first, then fails, then unresolved."""
    for o in ("insufficient", "fails", "unresolved"):
        if o in outcomes:
            return o
    return "holds"


VERDICTS = {"holds": "reproduced", "fails": "not reproduced", "unresolved": "inconclusive",
            "insufficient": "insufficient data"}


def revised_findings(plan=None, data=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(claims, values)``: one row per claim and column with its revised verdict and
    reasons, and the per-space values (mean, t-interval, n, per-seed) behind it."""
    plan = plan or load_plan()
    data = data or _Data(plan)
    claim_rows, value_rows = [], []
    for column in columns(plan):
        for claim in plan.data.get("tranche2", {}).get("claims", []):
            claim_rows.append(judge_claim(data, column, claim, value_rows))
    values = pd.DataFrame(value_rows)
    if not values.empty:
        values = values.drop_duplicates(subset=["column", "claim", "statistic", "phase",
                                                "robot", "action_space"])
    return pd.DataFrame(claim_rows), values


def condition_spaces(cond: dict) -> list[str]:
    """The action spaces one condition reads, in its order."""
    return list(dict.fromkeys(cond.get("spaces") or [cond["space"], *cond.get("among", [])]))


def judge_claim(data, column: dict, claim: dict, value_rows: list | None = None) -> dict:
    """One claim's revised verdict on one column (a seed set and its phase map): a row of
    :func:`revised_findings`' claims table; the values behind it are appended to
    ``value_rows``."""
    confidence, min_seeds = _stats_settings(data.plan)
    value_rows = [] if value_rows is None else value_rows
    outcomes, reasons = [], []
    for cond in claim["conditions"]:
        subs = cond.get("of")
        spaces = condition_spaces(cond)
        if subs:  # any: per space, one sub-condition holding is enough
            per_space = []
            for sp in spaces:
                results = []
                for sub in subs:
                    full = {"if_skipped": cond.get("if_skipped", "fails"), **sub, "spaces": [sp]}
                    sides, skipped = _sides(data, column, claim, full, [sp], confidence,
                                            value_rows)
                    results.append(judge(full, sides, skipped, min_seeds, confidence))
                kinds = [o for o, _ in results]
                o = ("holds" if "holds" in kinds else
                     "insufficient" if "insufficient" in kinds else
                     "unresolved" if "unresolved" in kinds else "fails")
                per_space.append(o)
                if o != "holds":
                    reasons.append(" and ".join(r for _, r in results if r))
            outcomes.append(_combine(per_space))
        else:
            sides, skipped = _sides(data, column, claim, cond, spaces, confidence, value_rows)
            o, why = judge(cond, sides, skipped, min_seeds, confidence)
            outcomes.append(o)
            if why:
                reasons.append(why)
    return {"claim": claim["id"], "task": claim["task"], "column": column["name"],
            "seeds": " ".join(map(str, column["seeds"])),
            "unseen": bool(column.get("unseen", False)),
            "verdict": VERDICTS[_combine(outcomes)], "conditions": " ".join(outcomes),
            "rule": claim["rule"], "reasons": " | ".join(r for r in reasons if r)}


def _sides(data, column, claim, cond, spaces, confidence, value_rows):
    sides, skipped = {}, {}
    for sp in spaces:
        vals, skip = column_values(data, column, claim, cond, sp)
        sides[sp] = _side(vals, confidence)
        skipped[sp] = skip
        s = sides[sp]
        value_rows.append({
            "column": column["name"], "claim": claim["id"], "statistic": cond["statistic"],
            "phase": _phase(column, "phase2") if cond["statistic"] in (
                "energy_change_abs", "success_change") else
            _phase(column, cond.get("phase", claim["phase"])),
            "robot": cond.get("robot", "panda"), "action_space": sp, "mean": s["mean"],
            "t_low": s["low"], "t_high": s["high"], "n": s["n"],
            "per_seed": json.dumps({str(k): v for k, v in sorted(vals.items())}),
            "skipped_seeds": " ".join(map(str, skip))})
    return sides, skipped


def report_lines(plan, claims: pd.DataFrame, values: pd.DataFrame,
                 registered: pd.DataFrame | None = None) -> list[str]:
    """``findings.md``'s tranche-2 section: the verdicts side by side, then per claim the
    values with per-seed numbers."""
    confidence, min_seeds = _stats_settings(plan)
    cols = [c["name"] for c in columns(plan)]
    lines = ["", "## Tranche 2: the revised rules", "",
             "The revised rules (`plan.toml`, `[[tranche2.claims]]`, registered before any "
             "tranche-2 run) judge each claim again on data no one had seen when they were "
             "written (columns marked *unseen*), and on all five paper_text seeds. Interval: "
             f"the Student-t {confidence:.0%} interval over seeds, mean +- t s / sqrt(n), "
             "because with 3 seeds the percentile bootstrap is exactly [min, max] (a range, "
             "not a 95 % interval); comparisons: Welch's interval of the difference. A "
             "condition holds when its interval lies on the claim's side of the threshold, "
             "fails when it lies on the other side, and is unresolved otherwise; a claim is "
             "reproduced when every condition holds, not reproduced when one fails, "
             f"inconclusive otherwise, and has insufficient data below {min_seeds} seeds a "
             "space. n counts seeds (a deterministic evaluation's 20 episodes are one "
             "policy's). Door success is the mean of 1 - |theta - 60 deg| / 60 deg (1 at the "
             "goal). Claim 2 reads the absolute energy change (N m s, phase 2 minus phase 1 "
             "of the same seed); claim 10 windows bounded by the hits, on episodes passing "
             "4/4.", ""]
    if claims.empty:
        return lines + ["No tranche-2 claims in the plan."]
    head = "| claim | tranche 1 (registered, seeds 0-2) | " + " | ".join(
        f"{c}{' (unseen)' if any(x['name'] == c and x.get('unseen') for x in columns(plan)) else ''}"
        for c in cols) + " |"
    lines += [head, "|---|---|" + "---|" * len(cols)]
    for cid, group in claims.groupby("claim", sort=False):
        by_col = {r["column"]: r["verdict"] for _, r in group.iterrows()}
        reg = "-"
        if registered is not None and not registered.empty:
            hit = registered[registered["claim"] == cid]
            reg = hit.iloc[0]["verdict"] if len(hit) else "-"
        lines.append(f"| {cid} | {reg} | " + " | ".join(by_col.get(c, "-") for c in cols)
                     + " |")
    for cid, group in claims.groupby("claim", sort=False):
        lines += _claim_lines(cid, group, values)
    return lines


def _claim_lines(cid, group: pd.DataFrame, values: pd.DataFrame) -> list[str]:
    """One claim's revised verdict per column, with the values behind each and the reasons."""
    lines = ["", f"### Claim {cid} (revised rule)", "", f"Rule: {group.iloc[0]['rule']}."]
    for _, row in group.iterrows():
        lines += ["", f"*{row['column']}*: **{row['verdict']}** "
                      f"(conditions: {row['conditions']})"]
        rows = values[(values["claim"] == cid) & (values["column"] == row["column"])]
        for key, g in rows.groupby(["statistic", "phase", "robot"], sort=False):
            cells = [f"{r['action_space']}: {_value_cell(r)}" for _, r in g.iterrows()]
            lines.append(f"- {key[0]}, {key[1]}, {key[2]}: " + "; ".join(cells))
        if row["verdict"] != "reproduced" and isinstance(row["reasons"], str) \
                and row["reasons"]:
            lines.append(f"- why: {row['reasons']}")
    return lines


def _value_cell(r) -> str:
    """One space's value: mean, t-interval (two seeds or more), n and the per-seed values; for
    no seeds, those skipped as never learned."""
    per = {int(k): v for k, v in json.loads(r["per_seed"]).items()}
    if not r["n"]:
        return "n=0" + (f" (seeds {r['skipped_seeds']} never learned)"
                        if isinstance(r["skipped_seeds"], str)
                        and r["skipped_seeds"] else "")
    if r["n"] == 1:
        return f"{r['mean']:.3g} n=1 ({per_seed_text(per)})"
    return (f"{r['mean']:.3g} [{r['t_low']:.3g}, {r['t_high']:.3g}] "
            f"n={r['n']} ({per_seed_text(per)})")

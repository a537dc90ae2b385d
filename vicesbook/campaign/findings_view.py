"""Notebook 07's views of the findings: every claim's verdicts side by side (tranche 1 as
registered, tranche 2's revised rules per column), its per-seed values as a plot, and the
closing summary a reader takes away.

For notebooks: :func:`load_findings`, :func:`summary_table`, :func:`plot_claim`,
:func:`takeaway`, :func:`wiping_proofs`, :func:`plot_proofs`, :func:`path_parking`,
:func:`plot_parking`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from vicesbook.campaign import parking, proofs, sensitivity
from vicesbook.campaign.plan import load_plan
from vicesbook.paths import campaign_dir

LATER_TABLES = ("tranche2_findings", "tranche2_values", "reanalysis", "reanalysis_verdicts",
                "sensitivity")
SPACE_LABELS = {"joint_torque": "joint torque", "joint_velocity": "joint velocity",
                "joint_position": "joint position", "joint_impedance": "joint impedance",
                "ee_low": "ee low", "ee_medium": "ee medium", "ee_high": "ee high",
                "vices": "VICES"}
STAT_LABELS = {"eval_success": "success", "eval_return": "return",
               "eval_force_mean_contact": "mean contact force (N)",
               "energy_change": "relative energy change", "energy_change_abs":
               "energy change (N m s)", "success_change": "success change",
               "stiffness_rise": "stiffness rise (1/s^2)",
               "stiffness_rise_hits": "stiffness rise, hit-bounded (1/s^2)",
               "steps_to_level": "env steps to the level", "transfer_drop": "Panda - Sawyer success"}


@dataclass
class Findings:
    plan: object
    registered: pd.DataFrame         # findings.csv (tranche 1)
    registered_values: pd.DataFrame  # findings_values.csv
    revised: pd.DataFrame            # tranche2_findings.csv
    revised_values: pd.DataFrame     # tranche2_values.csv
    reanalysis: pd.DataFrame
    reanalysis_verdicts: pd.DataFrame
    sensitivity: pd.DataFrame | None = None  # sensitivity.csv (arm C)


def load_findings(root: str | Path | None = None) -> Findings:
    """The findings tables of the campaign folder (``data/campaign``, or
    ``VICESBOOK_CAMPAIGN``): read as ``campaign tables`` wrote them, or computed from the runs
    where a table is missing."""
    root = Path(root or os.environ.get("VICESBOOK_CAMPAIGN") or campaign_dir())
    plan = load_plan(root / "plan.toml", root)
    read = {}
    for name in ("findings", "findings_values", *LATER_TABLES):
        path = root / f"{name}.csv"
        read[name] = pd.read_csv(path) if path.exists() and path.stat().st_size else None
    # sensitivity.csv is written only by plans with an arm C; the others read without it
    optional = {"sensitivity"} if not plan.data.get("tranche2", {}).get("sensitivity") else set()
    if any(v is None for k, v in read.items() if k not in optional):
        from vicesbook.campaign.findings import _Data, findings
        from vicesbook.campaign.report import later_sections
        from vicesbook.campaign.sensitivity import claims_left
        to_come = claims_left(plan)  # before the runs are read (None: no compared columns)
        data = _Data(plan)
        claims, values = findings(plan, data)
        _, later = later_sections(plan, data, claims, to_come)
        read = {"findings": claims, "findings_values": values, **later}
    return Findings(plan, read["findings"], read["findings_values"], read["tranche2_findings"],
                    read["tranche2_values"], read["reanalysis"], read["reanalysis_verdicts"],
                    read.get("sensitivity"))


def columns(f: Findings) -> list[str]:
    return [c["name"] for c in f.plan.data.get("tranche2", {}).get("columns", [])]


def summary_table(f: Findings) -> pd.DataFrame:
    """One row per claim: the paper's sentence, tranche 1's registered verdict, and the
    revised verdict on every tranche-2 column."""
    rows = []
    for _, c in f.registered.iterrows():
        row = {"claim": int(c["claim"]), "task": c["task"], "paper": c["paper"],
               "tranche 1 (registered)": c["verdict"]}
        if f.revised is not None and not f.revised.empty:
            for _, r in f.revised[f.revised["claim"] == c["claim"]].iterrows():
                row[r["column"]] = r["verdict"]
        rows.append(row)
    return pd.DataFrame(rows).set_index("claim")


def _per_seed_points(values: pd.DataFrame, claim: int, statistic: str, robot: str,
                     column: str | None = None) -> pd.DataFrame:
    sel = values[(values["claim"] == claim) & (values["statistic"] == statistic)
                 & (values["robot"] == robot)]
    if column is not None:
        sel = sel[sel["column"] == column]
    rows = []
    for _, r in sel.iterrows():
        text = r["per_seed"]
        if not isinstance(text, str):
            continue
        for seed, value in json.loads(text).items():
            rows.append({"action_space": r["action_space"], "seed": int(seed),
                         "value": float(value)})
    return pd.DataFrame(rows, columns=["action_space", "seed", "value"])


def claim_statistic(f: Findings, claim: int) -> tuple[str, str]:
    """The (statistic, robot) a claim's plot shows: its main statistic."""
    c = next(x for x in f.plan.data["claims"] if x["id"] == claim)
    return c["statistic"], c.get("robot", "panda")


def plot_claim(f: Findings, claim: int, ax=None):
    """The per-seed values of a claim's main statistic, per action space: tranche 1's seeds
    (as registered, circles) and, for each tranche-2 column with values, its seeds (other
    markers; lineage in its own colour), the threshold of the rule's first condition dashed.
    Every point is one seed's run; n per space in the tick labels."""
    import matplotlib.pyplot as plt

    statistic, robot = claim_statistic(f, claim)
    spaces = list(f.plan.data["phase1"]["action_spaces"])
    ax = ax or plt.subplots(figsize=(9, 3.2))[1]
    sets = [("tranche 1, seeds 0-2", _per_seed_points(f.registered_values, claim, statistic,
                                                      robot), "o", "#4c72b0")]
    revised_stat = next((x for x in f.plan.data.get("tranche2", {}).get("claims", [])
                         if x["id"] == claim), {}).get("statistic", statistic)
    markers = {"paper_text, new seeds 3-4": ("s", "#dd8452"),
               "lineage, seeds 0-4": ("D", "#55a868")}
    if f.revised_values is not None and not f.revised_values.empty:
        for name, (marker, colour) in markers.items():
            pts = _per_seed_points(f.revised_values, claim, revised_stat, robot, name)
            if not pts.empty:
                sets.append((name, pts, marker, colour))
    with_data = [sp for sp in spaces if any((pts["action_space"] == sp).any()
                                            for _, pts, _, _ in sets)]
    spaces = with_data or spaces  # a claim on one space (claim 10) shows that space
    counts = {sp: [] for sp in spaces}
    for k, (label, pts, marker, colour) in enumerate(sets):
        offset = (k - (len(sets) - 1) / 2) * 0.22
        for i, sp in enumerate(spaces):
            v = pts.loc[pts["action_space"] == sp, "value"].to_numpy()
            v = v[np.isfinite(v)]
            counts[sp].append(str(v.size))
            ax.scatter(np.full(v.size, i + offset), v, marker=marker, color=colour, s=28,
                       alpha=0.85, label=label if i == 0 else None, zorder=3)
            if v.size:
                ax.hlines(v.mean(), i + offset - 0.09, i + offset + 0.09, color=colour, lw=2)
    cond = next(x for x in f.plan.data["claims"] if x["id"] == claim)["conditions"][0]
    if "value" in cond and cond.get("statistic") == statistic:
        level = float(cond["value"])
        level = 0.0 if abs(level) < 1e-6 else level  # "> 0" is written as 1e-9
        ax.axhline(level, color="0.4", ls="--", lw=1, label=f"tranche-1 rule's threshold ({level:g})")
    ax.set_xticks(range(len(spaces)))
    ax.set_xticklabels([f"{SPACE_LABELS[sp]}\nn={'/'.join(counts[sp])}" for sp in spaces],
                       fontsize=9)
    ax.set_ylabel(STAT_LABELS.get(statistic, statistic) + ("" if robot == "panda"
                                                            else f", {robot}"))
    ax.set_title(f"Claim {claim}: one point per seed (bar: mean)", fontsize=11)
    ax.legend(fontsize=8, loc="best", framealpha=0.8)
    return ax


def takeaway(f: Findings) -> pd.DataFrame:
    """The closing summary: per claim, one reading of its verdicts
    (:func:`vicesbook.campaign.sensitivity.reading`), as findings.md's "at a glance" table.

    * reproduced: the revised rule reproduces it under both presets;
    * reproduced only under the authors' settings: under lineage and not paper_text (arm C's
      add-one runs name the field group that turns it);
    * not reproduced under either (or reproduced only under paper_text);
    * open, while runs or evaluations the claim reads are to come (their number: the column
      ``to come``; a reading above with some to come says "so far");
    * settled, once none are to come and none of the above fits: each preset's final verdict
      (inconclusive: its seeds cannot tell).

    Read from ``tranche2_summary.csv`` as ``campaign tables`` wrote it, with the verdicts it
    read; computed from ``f``'s tables where it is missing."""
    path = f.plan.root / "tranche2_summary.csv"
    table = pd.read_csv(path) if path.exists() and path.stat().st_size else None
    if table is None or "to come" not in table:
        table = sensitivity.summary_table(f.plan, f.registered, f.revised, f.sensitivity)
    keep = ["claim", "tranche 1 (registered)", "reading", "arm C: turned by", "to come"]
    return table[keep].rename(columns={"arm C: turned by": "turned by (arm C)"}
                              ).set_index("claim")


def wiping_proofs(f: Findings) -> pd.DataFrame:
    """The wiping proofs (:func:`vicesbook.campaign.proofs.proof_table`), as ``campaign
    tables`` wrote them (``wiping_proofs.csv``) or read from the runs where it is missing."""
    path = f.plan.root / "wiping_proofs.csv"
    if path.exists() and path.stat().st_size:
        return pd.read_csv(path)
    return proofs.proof_table(f.plan)


def plot_proofs(f: Findings, axes=None):
    """The proof runs' training curves, one line per preset: the wiped fraction against the
    gate's 0.7, and the contact force against the 40 N payload and the paper's 28 N (the
    stochastic policy's, which presses harder than the evaluation's mean action)."""
    import matplotlib.pyplot as plt

    curves = proofs.proof_curves(f.plan)
    if axes is None:
        axes = plt.subplots(1, 2, figsize=(10, 3.2))[1]
    for (preset, run), g in curves.groupby(["preset", "run"], sort=False) if not curves.empty \
            else []:
        for ax, column in zip(axes, proofs.CURVE_COLUMNS):
            if column in g:
                ax.plot(g["env_steps"] / 1e6, g[column], lw=1.2, label=f"{preset} ({run})")
    axes[0].axhline(0.7, color="0.4", ls="--", lw=1, label="gate: 0.7")
    axes[1].axhline(40.0, color="tab:red", ls="--", lw=1, label="payload 40 N")
    axes[1].axhline(proofs.PAPER_FORCE, color="0.4", ls=":", lw=1,
                    label=f"paper {proofs.PAPER_FORCE:g} N")
    for ax, label in zip(axes, ("wiped fraction", "contact force (N)")):
        ax.set_xlabel("env steps (M)")
        ax.set_ylabel(label)
        ax.legend(fontsize=8, framealpha=0.8)
    axes[0].set_title("Wiping proofs: training curves (one run each, n=1)", fontsize=11)
    return axes


def path_parking(f: Findings) -> pd.DataFrame:
    """The registered parking diagnostic per run (:func:`vicesbook.campaign.parking.
    parking_table`), as ``campaign tables`` wrote it (``path_parking.csv``) or read from the
    runs where it is missing."""
    path = f.plan.root / "path_parking.csv"
    if path.exists() and path.stat().st_size:
        return pd.read_csv(path)
    return parking.parking_table(f.plan)


def plot_parking(f: Findings, ax=None):
    """Each diagnosed run's parking distance per action space (one marker per seed: open for
    the seeds the mechanism was stated from, filled for the judged seeds; grey where the run
    passed all four via-points or its space is excluded), with the registered band and the
    5 cm hit sphere (a run parked beyond 12 cm is drawn at the top edge as a triangle, with its
    distance); the title states n."""
    import matplotlib.pyplot as plt

    from vicesbook.tasks.path_following import HIT_RADIUS
    table = path_parking(f)
    spec = parking.parking_spec(f.plan)
    if spec is None:
        raise ValueError("the plan has no [tranche2.diagnostics.path_parking] table")
    if ax is None:
        ax = plt.subplots(figsize=(9, 3.4))[1]
    shown = table[table["episodes"] > 0] if not table.empty else table
    spaces = list(dict.fromkeys(shown["action_space"])) if not shown.empty else []
    top = 12.0  # cm: the band and the sphere in view; farther parking marked at the edge
    for _, r in shown.iterrows():
        x = spaces.index(r["action_space"]) + 0.08 * (r["seed"] - 2)
        grey = not r["failing"] or r["excluded"]
        colour = "0.6" if grey or r["role"] == "other" else (
            "tab:blue" if r["role"] == "formed on" else "tab:orange")
        y, marker = 100 * r["d_park_m"], "o"
        if y > top:  # off the axis: drawn at its top edge, with its value
            ax.annotate(f"{y:.0f}", (x, top), textcoords="offset points", xytext=(4, -9),
                        fontsize=7, color=colour)
            y, marker = top, "^"
        ax.plot(x, y, marker, ms=6, color=colour,
                mfc="none" if r["role"] == "formed on" else colour, clip_on=False)
    low, high = (100 * float(v) for v in spec["band_m"])
    ax.axhspan(low, high, color="tab:green", alpha=0.12, label=f"registered band {low:g}-{high:g} cm")
    ax.axhline(100 * HIT_RADIUS, color="tab:red", ls="--", lw=1, label="hit sphere 5 cm")
    ax.set_xticks(range(len(spaces)), spaces, rotation=20, fontsize=8)
    ax.set_ylabel("parking distance (cm)")
    ax.set_ylim(0, top)
    named = lambda key: ", ".join(map(str, spec.get(key, [])))  # noqa: E731
    ax.plot([], [], "o", mfc="none", color="tab:blue",
            label=f"formed on (seeds {named('formed_on_seeds')})")
    ax.plot([], [], "o", color="tab:orange", label=f"judged (seeds {named('judged_seeds')})")
    ax.plot([], [], "o", color="0.6", label="passed 4/4, excluded, or a seed neither formed on nor judged")
    ax.legend(fontsize=7, ncol=2, framealpha=0.8)
    ax.set_title(f"Lineage path following: where each policy parks (n={len(shown)} runs, "
                 f"one marker per seed)", fontsize=11)
    return ax


def turned_by(f: Findings, claim: int) -> str:
    """Arm C's answer for a claim (:func:`vicesbook.campaign.sensitivity.turned_by`)."""
    return sensitivity.turned_by(f.sensitivity, claim)


__all__ = ["load_findings", "summary_table", "plot_claim", "takeaway", "turned_by",
           "wiping_proofs", "plot_proofs", "path_parking", "plot_parking", "Findings"]

"""The figures of notebooks 03-06, from the tables of :mod:`vicesbook.campaign.analysis`: each
space in one colour throughout the series, and every figure says its n."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
import pandas as pd

from vicesbook.campaign.analysis import SPACES, TASKS, select
from vicesbook.constants import PAYLOAD


def space_palette() -> dict[str, tuple]:
    """One colour per action space, the same in every figure of the series."""
    import seaborn as sns
    return dict(zip(SPACES, sns.color_palette("tab10", len(SPACES))))


def plot_curves(ci: pd.DataFrame, ylabel: str, tasks: Iterable[str] = TASKS, x: str = "env_steps",
                axes=None, ylim: tuple | None = None, hline: float | None = None):
    """One panel per task: each space's mean over seeds with its 95 % bootstrap CI band; the
    legend gives each space's n (the most seeds at any point of its curve)."""
    import matplotlib.pyplot as plt
    tasks = list(tasks)
    if axes is None:
        _, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.4), squeeze=False)
        axes = axes[0]
    palette = space_palette()
    for ax, task in zip(axes, tasks):
        g = select(ci, task=task)
        for space in SPACES:
            s = g[g.action_space == space].sort_values(x)
            if s.empty:
                continue
            ax.plot(s[x], s["mean"], color=palette[space],
                    label=f"{space} (n={int(s['n'].max())})")
            ax.fill_between(s[x], s["ci_low"], s["ci_high"], color=palette[space], alpha=0.2)
        ax.set(title=task, xlabel="environment steps", ylabel=ylabel)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        if ylim is not None:
            ax.set_ylim(*ylim)
        if hline is not None:
            ax.axhline(hline, color="tab:red", ls="--", lw=1)
        if g.empty:
            ax.text(0.5, 0.5, "no runs yet", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.legend(fontsize=7)
    return axes


def plot_findings(claims: pd.DataFrame, values: pd.DataFrame, columns: int = 5):
    """One small figure per claim of the campaign's findings: the claim's statistic per action
    space (mean over seeds, bootstrap 95 % CI as error bars, n seeds under each bar), titled
    with the claim's number and verdict (and, while it lacks seeds, its verdict so far); a
    claim without data says so. Returns the figure."""
    import matplotlib.pyplot as plt

    rows = math.ceil(len(claims) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 2.6 * rows), squeeze=False)
    palette = space_palette()
    for ax, (_, claim) in zip(axes.ravel(), claims.iterrows()):
        v = values[(values["claim"] == claim["claim"]) & (values["n"] > 0)]
        v = v.drop_duplicates(["action_space", "statistic", "robot"])
        v = v[v["statistic"] == claim["statistic"]] if (v["statistic"] == claim["statistic"]).any() else v
        so_far = claim.get("provisional", claim["verdict"])
        ax.set_title(f"claim {claim['claim']}: {claim['verdict']}"
                     + (f"\n(so far: {so_far})" if so_far != claim["verdict"] else ""),
                     fontsize=9)
        ax.set_ylabel(str(claim["statistic"]), fontsize=8)
        if v.empty:
            ax.text(0.5, 0.5, "no data yet", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            continue
        x = np.arange(len(v))
        mean = v["mean"].to_numpy(float)
        err = np.vstack((mean - v["ci_low"].to_numpy(float), v["ci_high"].to_numpy(float) - mean))
        ax.bar(x, mean, yerr=np.nan_to_num(err), capsize=2,
               color=[palette.get(s, "grey") for s in v["action_space"]])
        ax.set_xticks(x, [f"{s}\nn={n}" for s, n in zip(v["action_space"], v["n"])],
                      rotation=90, fontsize=6)
    for ax in axes.ravel()[len(claims):]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig


ABLATION_LABELS = {"eval_success": "success", "eval_return": "return",
                   "eval_force_mean_contact": "force in contact (N)", "eval_energy": "energy (N m s)",
                   "eval_joint_limit_hits": "joint-limit hits", "transfer_drop": "transfer drop",
                   "steps_to_level": "steps to level"}


def plot_ablation(table: pd.DataFrame):
    """The ablation (:func:`vicesbook.campaign.findings.ablation`): one row of panels per
    task and action space, one panel per statistic; in each, the baseline profile and the
    ablation's profile as points at their mean over seeds with the bootstrap 95 % CI as error
    bars and n under each, titled with the difference and its CI (no CI where a side has one
    seed). A side of which a run never reached the level (steps to level: its mean is inf) is
    marked "never" at the top of its panel. Returns the figure."""
    import matplotlib.pyplot as plt

    if table.empty:
        raise ValueError("plot_ablation: the ablation table is empty (the plan has no "
                         "[ablation], or none of its runs has finished yet)")
    groups = list(table.groupby(["task", "action_space"], sort=False))
    stats = list(dict.fromkeys(zip(table["statistic"], table["robot"])))
    fig, axes = plt.subplots(len(groups), len(stats), squeeze=False,
                             figsize=(2.1 * len(stats), 2.9 * len(groups)))
    colours = ("tab:grey", "tab:purple")
    for row, ((task, space), g) in zip(axes, groups):
        by_stat = {(r["statistic"], r["robot"]): r for _, r in g.iterrows()}
        for ax, key in zip(row, stats):
            r = by_stat.get(key)
            ax.set_xlim(-0.6, 1.6)
            if r is None:
                ax.set_visible(False)
                continue
            steps = r["statistic"] == "steps_to_level"
            names = ("base", "ablation")
            ticks = []
            finite = [r[f"{k}_mean"] for k in names if np.isfinite(r[f"{k}_mean"])]
            for x, (k, colour) in enumerate(zip(names, colours)):
                mean, n = r[f"{k}_mean"], int(r[f"{k}_n"]) if pd.notna(r[f"{k}_n"]) else 0
                ticks.append(f"{r[f'{k}_profile']}\nn={n}")
                if n == 0:
                    continue
                if not np.isfinite(mean):  # never reached the level
                    ax.text(x, 0.95, "never", ha="center", va="top", color=colour,
                            transform=ax.get_xaxis_transform(), fontsize=8)
                    continue
                lo, hi = r[f"{k}_ci_low"], r[f"{k}_ci_high"]
                ax.errorbar([x], [mean], yerr=[[mean - lo], [hi - mean]], fmt="o",
                            color=colour, capsize=4)
            ax.set_xticks([0, 1], ticks, fontsize=7)
            label = ABLATION_LABELS.get(r["statistic"], r["statistic"])
            if r["robot"] != "panda" and r["statistic"] != "transfer_drop":
                label += f" ({r['robot']})"
            d = r["diff_mean"]
            unit, k = ("k", 1e-3) if steps else ("", 1.0)
            if not np.isfinite(d):
                diff = "-\n"
            elif min(r["base_n"], r["ablation_n"]) < 2:  # one seed a side: no interval
                diff = f"{d * k:+.3g}{unit}\n"
            else:
                diff = (f"{d * k:+.3g}{unit}\n[{r['diff_ci_low'] * k:+.3g}{unit}, "
                        f"{r['diff_ci_high'] * k:+.3g}{unit}]")
            ax.set_title(f"{label}\ndifference {diff}", fontsize=8)
            if not finite:
                ax.set_yticks([])
        row[0].set_ylabel(f"{task}\n{space}")
    fig.tight_layout()
    return fig


def transfer_bars(table: pd.DataFrame, task: str, ax=None, value_label: str = "success"):
    """Paper Fig. 5: per action space a dark bar (Panda) and a light bar (Sawyer, zero-shot),
    the mean over seeds with the range over seeds as error bars; n seeds under each pair."""
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 3.2))
    palette = space_palette()
    t = select(table, task=task)
    width = 0.4
    for i, space in enumerate(SPACES):
        for j, robot in enumerate(("panda", "sawyer")):
            r = t[(t.action_space == space) & (t.robot == robot)]
            if r.empty:
                continue
            r = r.iloc[0]
            color = palette[space] if robot == "panda" else tuple(
                0.45 * np.array(palette[space]) + 0.55)
            ax.bar(i + (j - 0.5) * width, r["mean"], width, color=color, edgecolor="k",
                   linewidth=0.5,
                   yerr=[[r["mean"] - r["low"]], [r["high"] - r["mean"]]], capsize=2)
    n = {s: "/".join(str(int(t[(t.action_space == s) & (t.robot == rb)]["n_seeds"].sum()))
                     for rb in ("panda", "sawyer")) for s in SPACES}
    ax.set_xticks(range(len(SPACES)),
                  [f"{s}\nn={n[s]}" for s in SPACES], rotation=30, ha="right", fontsize=8)
    from matplotlib.patches import Patch
    ax.legend(handles=[Patch(facecolor="0.3", edgecolor="k", label="panda (trained)"),
                       Patch(facecolor="0.8", edgecolor="k", label="sawyer (zero-shot)")],
              fontsize=8, loc="upper left")
    ax.set(title=f"{task}: Panda (dark) -> Sawyer zero-shot (light); range over seeds",
           ylabel=value_label, ylim=(0, 1.05))
    return ax


def plot_stiffness_trace(trace: pd.DataFrame, title: str, axes=None):
    """Paper Fig. 4: kp (1/s^2) and kp * dx (m/s^2) per axis over one episode, with a vertical
    line at every control step in which a via-point was passed."""
    import matplotlib.pyplot as plt
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True)
    for axis, color in zip("xyz", ("tab:red", "tab:green", "tab:blue")):
        axes[0].plot(trace["t"], trace[f"kp_{axis}"], color=color, label=axis)
        axes[1].plot(trace["t"], trace[f"kp_dx_{axis}"], color=color, label=axis)
    for t in trace.loc[trace.get("hits", pd.Series(0, index=trace.index)) > 0, "t"]:
        for ax in axes:
            ax.axvline(t, color="k", ls="--", lw=0.8)
    axes[0].set(ylabel="kp (1/s$^2$)", title=title)
    axes[1].set(ylabel="kp dx (m/s$^2$)", xlabel="time (s); dashed: via-point passed")
    axes[0].legend(ncol=3, fontsize=8)
    return axes


def plot_contact_trace(trace: pd.DataFrame, task: str, title: str, axes=None):
    """Door / wiping: the chosen stiffness per axis over the episode, above the step's peak
    contact force (payload drawn) and the task's phase (door angle, or wiped fraction with the
    steps in pad contact shaded)."""
    import matplotlib.pyplot as plt
    if axes is None:
        _, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for axis, color in zip("xyz", ("tab:red", "tab:green", "tab:blue")):
        axes[0].plot(trace["t"], trace[f"kp_{axis}"], color=color, label=axis)
    axes[0].set(ylabel="kp (1/s$^2$)", title=title)
    axes[0].legend(ncol=3, fontsize=8)
    axes[1].plot(trace["t"], trace["force_max"], color="k")
    axes[1].axhline(PAYLOAD, color="tab:red", ls="--", label="40 N payload")
    axes[1].set(ylabel="peak contact force (N)")
    axes[1].legend(fontsize=8)
    if task == "door":
        axes[2].plot(trace["t"], trace["door_deg"], color="tab:purple")
        axes[2].axhline(60.0, color="k", ls=":", label="goal 60 deg")
        axes[2].set(ylabel="door angle (deg)")
        axes[2].legend(fontsize=8)
    else:
        axes[2].plot(trace["t"], trace["wiped"], color="tab:purple")
        axes[2].fill_between(trace["t"], 0, 1, where=trace["pad_contact"], color="0.85",
                             step="mid", label="pad in contact")
        axes[2].set(ylabel="wiped fraction", ylim=(0, 1))
        axes[2].legend(fontsize=8)
    axes[2].set_xlabel("time (s)")
    return axes

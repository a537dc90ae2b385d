"""Plotting helpers for training results (seaborn): learning curves with confidence bands."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

METRICS = {"episode/return": "return", "episode/success": "success",
           "episode/energy": "energy (N m s)", "episode/force_mean": "mean force (N)"}


def learning_curves(curves: pd.DataFrame, metrics=("episode/return", "episode/success"),
                    hue: str = "action_space", col: str | None = "task"):
    """One panel per metric (x task): mean over seeds with a 95 % bootstrap interval."""
    long = curves.melt(id_vars=[c for c in ("env_steps", "task", "robot", "action_space", "seed")
                                if c in curves], value_vars=list(metrics), var_name="metric")
    long["metric"] = long["metric"].map(lambda m: METRICS.get(m, m))
    grid = sns.relplot(data=long, x="env_steps", y="value", hue=hue, row="metric", col=col,
                       kind="line", errorbar=("ci", 95), height=2.8, aspect=1.6,
                       facet_kws={"sharey": "row"})
    grid.set_axis_labels("environment steps", "")
    return grid


def save_learning_curves(run_dirs: list[str | Path], out: str | Path) -> Path:
    """Read the runs' metrics.csv and save their curves as a PNG."""
    curves = pd.concat([pd.read_csv(Path(d) / "metrics.csv") for d in run_dirs], ignore_index=True)
    grid = learning_curves(curves)
    out = Path(out)
    grid.savefig(out, dpi=110)
    plt.close(grid.figure)
    return out

"""Sweeps: train every task x action space x robot x seed of a grid; resumable, fault-tolerant.

    python -m vicesbook sweep --tasks door --action-spaces vices ee_medium --seeds 0 1 2 \\
        --steps 1000000 --name door_grid [--backend ray --ray-address auto]

Layout, under the data root (:func:`vicesbook.paths.data_root`: ``--data DIR``,
``VICESBOOK_DATA``, else the checkout's ``data/``), nested as the campaign's runs are
(``<phase>/<task>/<action_space>/s<seed>``, with the sweep's name for the phase and a robot
level, since a sweep trains on several arms)::

    <data root>/sweeps/<name>.csv                     one row per run: status, final metrics,
                                                      code version
    <data root>/sweeps/<name>_curves.csv              every iteration of every run, tidy
    <data root>/sweeps/<name>/<task>/<action_space>/<robot>/s<seed>/
                                                      one run (see vicesbook.experiments.train)

``runs_dir`` (``--runs-dir``) moves the runs: ``<runs_dir>/<task>/<action_space>/<robot>/s<seed>``
(default ``<data root>/sweeps/<name>``); ``out_dir`` (``--out``) moves the two tables. Both are
resolved when the sweep starts. A run with ``done.json`` is skipped; an unfinished one is
resumed; a failing one is reported (status ``failed`` and its error) without stopping the others.

Backends: ``local`` runs each training as its own ``python -m vicesbook train`` process,
``parallel`` at a time; ``ray`` sends the same function to a Ray cluster (``ray_address=None``
starts a local Ray instance), no code change.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from tqdm.auto import tqdm

from vicesbook.experiments.provenance import code_version
from vicesbook.paths import data_root

FINAL_WINDOW = 5  # iterations averaged for a run's final metrics
GRID_KEYS = ("tasks", "action_spaces", "robots", "seeds", "steps", "name", "runs_dir",
             "backend", "parallel", "workers", "ray_address", "task_options", "ppo", "profile",
             "out")


@dataclass
class Grid:
    """A sweep: the cross product of ``tasks x action_spaces x robots x seeds``."""

    tasks: list[str]
    action_spaces: list[str] = field(default_factory=lambda: ["vices"])
    robots: list[str] = field(default_factory=lambda: ["panda"])
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int = 1_000_000
    name: str = "sweep"
    runs_dir: str | None = None  # None: <data root>/sweeps/<name>, resolved by sweep()
    task_options: dict = field(default_factory=dict)
    ppo: dict = field(default_factory=dict)
    workers: int | None = None
    profile: str = "paper"  # controller profile of every run (a task option)

    def runs(self) -> list[dict]:
        return [{"task": t, "action_space": a, "robot": r, "seed": s}
                for t, a, r, s in itertools.product(self.tasks, self.action_spaces, self.robots,
                                                    self.seeds)]

    def runs_root(self) -> Path:
        """``runs_dir``, or ``<data root>/sweeps/<name>`` when it is None."""
        return Path(self.runs_dir) if self.runs_dir else sweeps_dir() / self.name

    def run_dir(self, run: dict) -> Path:
        """``<runs root>/<task>/<action_space>/<robot>/s<seed>``; a run that an older sweep
        wrote as ``.../seed<seed>`` (the name before the campaign's layout) keeps its folder, so
        that it is still skipped or resumed."""
        folder = self.runs_root() / run["task"] / run["action_space"] / run["robot"]
        old = folder / f"seed{run['seed']}"
        return old if old.is_dir() and not (folder / f"s{run['seed']}").exists() \
            else folder / f"s{run['seed']}"


def sweeps_dir() -> Path:
    """``<data root>/sweeps``: the sweeps' tables, and their runs by default."""
    return data_root() / "sweeps"


def run_one(grid: Grid, run: dict) -> dict:
    """Train one run in a subprocess (resuming it if unfinished); never raises."""
    out = grid.run_dir(run)
    row = {**run, "run_dir": str(out)}
    if (out / "done.json").exists():
        return {**row, "status": "skipped (finished)", "error": ""}
    cmd = [sys.executable, "-m", "vicesbook", "train", "--task", run["task"], "--robot",
           run["robot"], "--action-space", run["action_space"], "--seed", str(run["seed"]),
           "--steps", str(grid.steps), "--out", str(out),
           "--task-options", json.dumps(grid.task_options), "--ppo", json.dumps(grid.ppo),
           "--profile", grid.profile]
    if grid.workers is not None:
        cmd += ["--workers", str(grid.workers)]
    if (out / "checkpoint.pt").exists():
        cmd.append("--resume")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        return {**row, "status": "failed", "error": lines[-1] if lines else f"exit {proc.returncode}"}
    return {**row, "status": "ok", "error": ""}


def _summarise(grid: Grid, results: list[dict]) -> tuple[pd.DataFrame, pd.DataFrame]:
    from vicesbook.experiments.rundir import read_metrics  # old tables under today's names

    rows, curves = [], []
    for res in results:
        metrics = Path(res["run_dir"]) / "metrics.csv"
        row = dict(res)
        if metrics.exists():
            table = read_metrics(metrics)
            curves.append(table)
            tail = table.tail(FINAL_WINDOW)
            row["env_steps"] = int(table["env_steps"].iloc[-1])
            for key in ("return", "success", "energy", "force_mean_all", "force_max",
                        "force_mean_contact", "force_p95", "contact_fraction",
                        "energy_above_gravity", "joint_limit_hits", "diverged"):
                if f"episode/{key}" in tail:
                    row[f"final_{key}"] = float(tail[f"episode/{key}"].mean())
        rows.append(row)
    summary = pd.DataFrame(rows)
    summary["sweep"] = grid.name
    summary["profile"] = grid.profile
    summary["code_version"] = code_version()
    return summary, (pd.concat(curves, ignore_index=True) if curves else pd.DataFrame())


def import_ray():
    """Ray, or a clear error saying how to install it (it is an optional extra)."""
    try:
        import ray
    except ImportError:
        raise ValueError("the ray backend needs Ray: pip install 'vicesbook[ray]' (or "
                         "pip install ray); the local backend needs nothing more") from None
    return ray


def sweep(grid: Grid, backend: str = "local", parallel: int | None = None,
          ray_address: str | None = None, out_dir: str | Path | None = None,
          show_progress: bool = True) -> pd.DataFrame:
    """Run the grid; returns the summary table (also written to ``out_dir``, default
    ``<data root>/sweeps``, as ``<name>.csv``)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; choose one of local, ray")
    from vicesbook.experiments.rundir import ensure_writable
    out_dir = ensure_writable(Path(out_dir) if out_dir else sweeps_dir())
    # the runs' folder is fixed once, here, at call time: every run of every backend gets it
    grid = dataclasses.replace(grid, runs_dir=str(ensure_writable(grid.runs_root())))
    runs = grid.runs()
    bar = tqdm(total=len(runs), unit="run", desc=f"sweep {grid.name}", disable=not show_progress)
    results: list[dict] = []
    if backend == "local":
        with ThreadPoolExecutor(max_workers=parallel or 1) as pool:
            for res in pool.map(lambda r: run_one(grid, r), runs):
                results.append(res)
                bar.update(1)
    else:
        ray = import_ray()
        ray.init(address=ray_address, ignore_reinit_error=True, include_dashboard=False,
                 log_to_driver=False)
        remote = ray.remote(num_cpus=1)(run_one)
        pending = [remote.remote(grid, r) for r in runs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            results.append(ray.get(done[0]))
            bar.update(1)
    bar.close()
    order = {tuple(r.values()): i for i, r in enumerate(runs)}
    results.sort(key=lambda r: order[(r["task"], r["action_space"], r["robot"], r["seed"])])
    summary, curves = _summarise(grid, results)
    summary.to_csv(out_dir / f"{grid.name}.csv", index=False)
    if not curves.empty:
        curves.to_csv(out_dir / f"{grid.name}_curves.csv", index=False)
    failed = summary[summary["status"] == "failed"]
    for _, row in failed.iterrows():
        print(f"FAILED {row['task']}/{row['action_space']}/{row['robot']}/seed{row['seed']}: "
              f"{row['error']}", file=sys.stderr)
    return summary


def sweep_from_args(args) -> pd.DataFrame:
    """The ``python -m vicesbook sweep`` entry point: a JSON config file and/or flags."""
    values: dict = {}
    if args.config:
        try:
            values = json.loads(Path(args.config).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"sweep config {args.config} is not valid JSON: {e}") from None
        if not isinstance(values, dict):
            raise ValueError(f"sweep config {args.config} must hold a JSON object with the keys "
                             f"{', '.join(GRID_KEYS)}")
        unknown = sorted(set(values) - set(GRID_KEYS))
        if unknown:
            raise ValueError(f"unknown sweep key(s) {', '.join(unknown)} in {args.config}; "
                             f"valid: {', '.join(GRID_KEYS)}")
    for key in ("tasks", "action_spaces", "robots", "seeds", "steps", "name", "runs_dir",
                "workers", "profile"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    backend = values.pop("backend", args.backend)
    parallel = values.pop("parallel", args.parallel)
    ray_address = values.pop("ray_address", args.ray_address)
    if "tasks" not in values:
        raise ValueError("a sweep needs --tasks (or 'tasks' in --config)")
    out_dir = values.pop("out", None) or getattr(args, "out", None)
    summary = sweep(Grid(**values), backend, parallel, ray_address, out_dir=out_dir)
    print(summary[["task", "action_space", "robot", "seed", "status"]].to_string(index=False))
    return summary


def add_arguments(sub) -> None:
    """The ``sweep`` command's parser (``python -m vicesbook sweep``)."""
    from vicesbook.cli_args import _non_negative, _positive, add_command
    from vicesbook.control.action_spaces import ACTION_SPACES
    from vicesbook.control.profile import PROFILES
    from vicesbook.robots.specs import ARMS
    from vicesbook.tasks import TASKS

    s = add_command(sub, "sweep", "run a grid of trainings; skips finished runs")
    s.add_argument("--config", default=None, help="JSON file with the grid (keys as below)")
    s.add_argument("--tasks", nargs="+", default=None, choices=list(TASKS), help="required")
    s.add_argument("--action-spaces", nargs="+", default=None, choices=list(ACTION_SPACES),
                   help="default: vices")
    s.add_argument("--robots", nargs="+", default=None, choices=list(ARMS),
                   help="default: panda")
    s.add_argument("--seeds", nargs="+", type=_non_negative, default=None, help="default: 0")
    s.add_argument("--steps", type=_positive, default=None, help="default: 1000000")
    s.add_argument("--name", default=None, help="sweep name: <out>/<name>.csv")
    s.add_argument("--runs-dir", default=None,
                   help="where the runs go, as <dir>/<task>/<action_space>/<robot>/s<seed> "
                        "(default <data root>/sweeps/<name>)")
    s.add_argument("--out", default=None,
                   help="where the tables go (default <data root>/sweeps)")
    s.add_argument("--backend", choices=["local", "ray"], default="local")
    s.add_argument("--parallel", type=_positive, default=None,
                   help="runs at once (local backend)")
    s.add_argument("--workers", type=_non_negative, default=None,
                   help="env worker processes per run")
    s.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    s.add_argument("--profile", choices=list(PROFILES), default=None,
                   help="controller profile of every run (default paper)")


def main(args) -> int:
    """Run the ``sweep`` command; exit status 1 when a run failed (each is named on stderr)."""
    summary = sweep_from_args(args)
    failed = int((summary["status"] == "failed").sum())
    if failed:
        print(f"error: {failed} of {len(summary)} runs failed (see above)", file=sys.stderr)
        return 1
    return 0

"""What is done and what is left: measured rates, the time estimates of the items, the status
table (``campaign status``), its summary and the wall-clock ETA."""

from __future__ import annotations

import numpy as np
import pandas as pd

from vicesbook.campaign.plan import Item, Plan, _phase_steps, load_plan, training_items, work_items
from vicesbook.campaign.rules import _prerequisite, new_pass
from vicesbook.campaign.state import _env_steps_done, item_state

STATES = ("done", "running", "partial", "pending", "blocked", "skipped", "failed")
EPISODE_STEPS = {"path_following": 200, "door": 200, "wiping": 300, "toy": 50,
                 "toy_early_end": 300}  # estimates only (the real value is read from the task)
RECENT_RUNS = 3  # a task's rate: the median over its last runs in the plan's order


def measured_rates(plan: Plan) -> dict[str, float]:
    """Samples/s per task, else the plan's estimate: the median ``charts/fps`` (over its last 20
    iterations) of the task's last ``RECENT_RUNS`` runs with metrics, in the plan's round-robin
    order, which is the order they ran in. The code gets faster while the campaign runs (door
    runs went from ~390 to ~1,300 samples/s), so the first runs' rates would overstate the ETA."""
    rates = {k: float(v) for k, v in
             plan.data.get("estimates", {}).get("samples_per_second", {}).items()}
    measured: dict[str, list[float]] = {}
    for item in training_items(plan):
        metrics = item.run_dir(plan) / "metrics.csv"
        if not metrics.exists():
            continue
        try:
            fps = pd.read_csv(metrics, usecols=["charts/fps"])["charts/fps"].dropna()
        except (ValueError, pd.errors.EmptyDataError):
            continue
        if len(fps):
            measured.setdefault(item.task, []).append(float(fps.tail(20).median()))
    for task, values in measured.items():
        rates[task] = float(np.median(values[-RECENT_RUNS:]))
    return rates


def _rate(rates: dict, task: str) -> float:
    return rates.get(task, 300.0)


def _item_seconds(plan: Plan, item: Item, rates: dict, remaining_steps: int | None = None) -> float:
    """Estimated seconds for the rest of an item."""
    startup = float(plan.data.get("estimates", {}).get("startup_seconds", 20))
    rate = _rate(rates, item.task)
    if item.kind == "eval":
        episodes = int(plan.data.get("transfer", {}).get("episodes", 20))
        # evaluation runs one environment in-process: about half the 2-worker training rate
        return startup + episodes * EPISODE_STEPS.get(item.task, 300) / (0.5 * rate)
    if remaining_steps is None:
        remaining_steps = _phase_steps(plan, item) - _env_steps_done(plan, item)
    return startup + max(0, remaining_steps) / rate


def _iteration_seconds(plan: Plan, item: Item, rates: dict) -> float:
    """One iteration's seconds: the run's own last measured rate if it has one (what
    :func:`vicesbook.experiments.train.train` itself checks against the deadline, so that the
    scheduler does not start a run that would stop at once), else the task's rate."""
    ppo = plan.data["ppo"]
    batch = int(ppo.get("num_envs", 4)) * (ppo.get("rollout_steps")
                                            or 5 * EPISODE_STEPS.get(item.task, 300))
    metrics = item.run_dir(plan) / "metrics.csv"
    if item.kind != "eval" and metrics.exists():
        try:
            fps = pd.read_csv(metrics, usecols=["charts/fps"])["charts/fps"].dropna()
        except (ValueError, pd.errors.EmptyDataError):
            fps = pd.Series(dtype=float)
        if len(fps) and fps.iloc[-1] > 0:
            return batch / float(fps.iloc[-1])
    return batch / _rate(rates, item.task)


def status_table(plan: Plan | None = None) -> pd.DataFrame:
    """One row per work item: state, env steps done / planned, estimated remaining time, the
    item it waits for (``after``, see :func:`_prerequisite`) and a note."""
    plan = plan or load_plan()
    new_pass(plan)
    rates = measured_rates(plan)
    rows = []
    for item in work_items(plan):
        state, note = item_state(plan, item)
        done = _env_steps_done(plan, item)
        total = _phase_steps(plan, item) if item.kind != "eval" else 0
        eta = 0.0 if state in ("done", "skipped", "failed") else _item_seconds(
            plan, item, rates, total - done if item.kind != "eval" else None)
        rows.append({"item": item.id, "kind": item.kind, "phase": item.phase, "task": item.task,
                     "action_space": item.action_space, "seed": item.seed, "robot": item.robot,
                     "state": state, "env_steps": done, "env_steps_planned": total,
                     "eta_h": eta / 3600, "after": _prerequisite(plan, item), "note": note})
    return pd.DataFrame(rows)


def wall_clock_hours(table: pd.DataFrame, parallel: int = 1,
                     evaluations_first: bool = True) -> float:
    """Hours until the remaining items of a :func:`status_table` are done, ``parallel`` at a
    time, scheduled as :func:`run_campaign` does: the items running now first, then, whenever
    a slot is free, an evaluation whose run is finished before the next training in plan order
    whose prerequisite (``after``) is done (``evaluations_first``, the plan's
    ``order.evaluations_first``; else trainings first). Longer than ``eta_h.sum() / parallel``
    when one long run outlasts the others. A phase-2 run counts as if it will not be skipped;
    an item whose prerequisite failed, or that is blocked although its prerequisite is done (a
    gate whose conditions failed), as never starting."""
    # an item waiting for a skipped one is not held by it
    finished = set(table.loc[table["state"].isin(("done", "skipped")), "item"])
    left = table[~table["state"].isin(("done", "skipped", "failed"))
                 & ~((table["state"] == "blocked") & table["after"].isin(finished))]
    hours = dict(zip(left["item"], left["eta_h"]))
    after = dict(zip(left["item"], left["after"].fillna("")))
    # plan order, evaluations first (a stable sort) unless told otherwise, as next_items
    pending = sorted(left["item"],
                     key=lambda i: i.startswith("eval:") != bool(evaluations_first))
    now_running = set(left.loc[left["state"] == "running", "item"])
    running = [(hours[i], i) for i in pending if i in now_running][:max(1, parallel)]
    pending = [i for i in pending if i not in {i for _, i in running}]
    now = 0.0
    while pending or running:
        ready = [i for i in pending if not after[i] or after[i] in finished]
        for i in ready[:max(1, parallel) - len(running)]:
            pending.remove(i)
            running.append((now + hours[i], i))
        if not running:
            break  # the rest waits for an item that will not run
        running.sort()
        now, item = running.pop(0)
        finished.add(item)
    return now


def status_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per phase and task (plan order): runs and evaluations done of those to do, and those
    skipped (runs: never learned; evaluations: of a skipped run, or not applicable), which
    need no work and are left out of the counts to do and of the env steps planned; runs in
    progress (running or partial), failed items, env steps done of planned (millions) and the
    remaining hours at one run at a time."""
    rows = []
    for (phase, task), g in table.groupby(["phase", "task"], sort=False):
        done, skipped = g["state"] == "done", g["state"] == "skipped"
        train = g["kind"] != "eval"
        todo = train & ~skipped
        rows.append({"phase": phase, "task": task,
                     "runs": f"{int((done & train).sum())}/{int(todo.sum())}",
                     "evaluations": f"{int((done & ~train).sum())}/"
                                    f"{int((~skipped & ~train).sum())}",
                     "skipped_runs": int((skipped & train).sum()),
                     "skipped_evaluations": int((skipped & ~train).sum()),
                     "in_progress": int((g["state"].isin(["running", "partial"]) & train).sum()),
                     "failed": int((g["state"] == "failed").sum()),
                     "env_steps_M": f"{g.loc[train, 'env_steps'].sum() / 1e6:.2f}/"
                                    f"{g.loc[todo, 'env_steps_planned'].sum() / 1e6:.2f}",
                     "hours_at_1_run": f"{g['eta_h'].sum():.1f}"})
    return pd.DataFrame(rows)


def format_status(table: pd.DataFrame, parallel: int = 1, evaluations_first: bool = True) -> str:
    counts = table["state"].value_counts()
    train = table[table["kind"] != "eval"]
    lines = [f"{len(table)} items: " + ", ".join(f"{counts.get(s, 0)} {s}" for s in STATES),
             f"env steps: {int(train['env_steps'].sum()):,} of {int(train['env_steps_planned'].sum()):,}"
             f" planned (phase-2 runs not yet skipped as never learned, and arm-C runs waiting "
             f"for the verdicts that decide whether they run, count as planned)",
             f"ETA: {wall_clock_hours(table, parallel, evaluations_first):.1f} h of wall clock "
             f"at {parallel} "
             f"run(s) at a time, {table['eta_h'].sum():.1f} h of remaining work (measured "
             "samples/s, plan estimates where unmeasured)",
             "", status_summary(table).to_string(index=False), ""]
    show = table.drop(columns=["kind", "after"]).copy()
    show["eta_h"] = show["eta_h"].map(lambda x: f"{x:.2f}")
    lines.append(show.to_string(index=False))
    return "\n".join(lines)

"""Working through the plan: the items that may start now (:func:`next_items`), each run in its
own process, at most ``parallel`` at once, locally or on a Ray cluster
(:mod:`vicesbook.campaign.cluster`), until the time budget is spent (:func:`run_campaign`),
under a progress bar of the plan's env steps. The tables are not regenerated here:
``campaign run`` regenerates them after :func:`run_campaign`."""

from __future__ import annotations

import json
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

import pandas as pd

from vicesbook.campaign.cluster import SNAPSHOT_SECONDS, RayItems
from vicesbook.campaign.execute import _item_command, _item_log, _run_subprocess
from vicesbook.campaign.plan import Item, Plan, _phase_steps, load_plan, training_items, work_items
from vicesbook.campaign.rules import new_pass
from vicesbook.campaign.state import _env_steps_done, item_state
from vicesbook.campaign.status import (_item_seconds, _iteration_seconds, measured_rates,
                                       status_table)
from vicesbook.experiments.provenance import code_version
from vicesbook.experiments.rundir import atomic_write_text, ensure_writable


def _record_failure(plan: Plan, item: Item, rc: int, error: str) -> None:
    name = f"failed_eval_{item.robot}.json" if item.kind == "eval" else "failed.json"
    atomic_write_text(item.run_dir(plan) / name, json.dumps(
        {"item": item.id, "exit_code": rc, "error": error, "code_version": code_version(),
         "time": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))


def next_items(plan: Plan, busy: set[str], deadline: float, retry_failed: bool = False,
               rates: dict | None = None) -> list[Item]:
    """Items that may start now, best first: evaluations of finished runs, then trainings in
    round-robin order; an item whose next step (an iteration, or a whole evaluation) cannot end
    before ``deadline`` is left out."""
    rates = rates if rates is not None else measured_rates(plan)
    new_pass(plan)  # gates that read the run directories read them afresh
    startup = float(plan.data.get("estimates", {}).get("startup_seconds", 20))
    evals, trains = [], []
    now = time.time()
    for item in work_items(plan):
        if item.id in busy or (item.kind != "eval" and item.run_id in busy):
            continue
        state, _ = item_state(plan, item)
        if state == "failed" and retry_failed:
            for name in ("failed.json", f"failed_eval_{item.robot}.json"):
                (item.run_dir(plan) / name).unlink(missing_ok=True)
            state, _ = item_state(plan, item)
        if state not in ("pending", "partial"):
            continue
        if item.kind == "eval":
            if now + _item_seconds(plan, item, rates) < deadline:
                evals.append(item)
        elif now + startup + 1.25 * _iteration_seconds(plan, item, rates) < deadline:
            trains.append(item)
    first = plan.data.get("order", {}).get("evaluations_first", True)
    return evals + trains if first else trains + evals


def run_campaign(hours: float, parallel: int = 1, backend: str = "local",
                 plan: Plan | None = None, retry_failed: bool = False,
                 ray_address: str | None = None, verbose: bool = True,
                 ray_prefer: str | None = None,
                 snapshot_seconds: float | None = None) -> pd.DataFrame:
    """Work through the plan for ``hours``; returns the status table afterwards.

    Each item runs in its own process; at most ``parallel`` at once (``backend="ray"``: as Ray
    tasks of 1 CPU, on ``ray_address`` or a local instance, on nodes that need not share a disk
    with this one: see :mod:`vicesbook.campaign.cluster`, which also explains ``ray_prefer``
    and ``snapshot_seconds``). Stops when the budget is spent or nothing more can start. It
    runs items only: ``campaign run`` regenerates the tables after it
    (:func:`vicesbook.campaign.regenerate.regenerate_tables`). ``verbose``: prints each item
    as it starts and ends, under a tqdm bar of the plan's env steps (those of ``campaign
    status``, read from the running items every ``PROGRESS_SECONDS``).
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; choose one of local, ray")
    if hours <= 0:
        raise ValueError(f"hours must be > 0, got {hours}")
    plan = plan or load_plan()
    ensure_writable(plan.runs_dir)  # a clear error now, not at the first checkpoint
    deadline = time.time() + hours * 3600.0
    kill_at = deadline + 120.0
    progress = _Progress(plan, enabled=verbose)  # a tqdm bar; says what starts and ends
    say = progress.write if verbose else (lambda m: None)
    if backend == "ray":
        items = RayItems(plan, deadline, kill_at, ray_address, ray_prefer,
                         snapshot_seconds or SNAPSHOT_SECONDS, say=say)
    else:
        items = _LocalItems(plan, deadline, kill_at, parallel)
    try:
        _work_through(plan, items, parallel, deadline, retry_failed, progress, say)
    finally:
        items.close()
        progress.close()
    return status_table(plan)


def _work_through(plan: Plan, items, parallel: int, deadline: float, retry_failed: bool,
                  progress: "_Progress", say) -> None:
    """:func:`run_campaign`'s loop: start what may start (again whenever an item ends) on
    ``items`` (:class:`_LocalItems` or :class:`~vicesbook.campaign.cluster.RayItems`), until
    nothing runs."""
    running: dict = {}  # handle -> item
    refill = True  # what may start changes only when an item ends
    while True:
        if refill and time.time() < deadline:
            _start_ready(plan, items, running, parallel, deadline, retry_failed, say)
        if not running:
            break
        progress.update(running.values())
        finished = items.poll(running, PROGRESS_SECONDS)
        refill = bool(finished)
        for handle, (rc, error) in finished:
            item = running.pop(handle)
            progress.finished(item)
            _report_end(plan, item, rc, error, say)


def _start_ready(plan: Plan, items, running: dict, parallel: int, deadline: float,
                 retry_failed: bool, say) -> None:
    """Fill the free slots with :func:`next_items`, whose ``busy`` are the running item ids
    and the run directories being trained."""
    busy = {it.id for it in running.values()}
    slots = max(1, parallel) - len(running)
    if slots <= 0:
        return
    for item in next_items(plan, busy, deadline, retry_failed)[:slots]:
        say(f"start {item.id}")
        running[items.submit(item)] = item


def _report_end(plan: Plan, item: Item, rc: int | None, error: str, say) -> None:
    """Say how an item ended; record a failure (``failed.json``)."""
    if rc is None:  # its node was lost: it starts again from its last checkpoint
        say(f"lost     {item.id} ({error}); it resumes from its last checkpoint")
    elif rc != 0:
        say(f"FAILED {item.id}: {error}")
        _record_failure(plan, item, rc, error)
    else:
        say(f"{item_state(plan, item)[0]:8s} {item.id}")


class _LocalItems:
    """The local backend: each item a subprocess (:func:`_run_subprocess`, its output appended
    to :func:`_item_log`), at most ``parallel`` at once; the interface of
    :class:`~vicesbook.campaign.cluster.RayItems` (``submit``, ``poll``, ``close``)."""

    def __init__(self, plan: Plan, deadline: float, kill_at: float, parallel: int) -> None:
        self.plan, self.deadline, self.kill_at = plan, deadline, kill_at
        self.pool = ThreadPoolExecutor(max_workers=max(1, parallel))

    def submit(self, item: Item):
        return self.pool.submit(_run_subprocess, _item_command(self.plan, item, self.deadline),
                                str(_item_log(self.plan, item)), self.kill_at)

    def poll(self, running: dict, timeout: float) -> list:
        """``(handle, (exit code, last error line))`` of the items that ended within
        ``timeout`` s."""
        done, _ = wait(list(running), timeout=timeout, return_when=FIRST_COMPLETED)
        return [(h, h.result()) for h in done]

    def close(self) -> None:
        self.pool.shutdown(wait=True)


PROGRESS_SECONDS = 30.0  # how often run_campaign's bar reads the running items' step counts


class _Progress:
    """:func:`run_campaign`'s tqdm bar: the env steps of every training item of the plan (the
    total and the count of ``campaign status``), refreshed from the running items' metrics every
    ``PROGRESS_SECONDS`` and when an item ends, the running items in its postfix. Only the
    running items' files are read again; the others' steps are read once, at the start."""

    def __init__(self, plan: Plan, enabled: bool = True) -> None:
        from tqdm.auto import tqdm

        self.plan, self.enabled = plan, enabled
        items = training_items(plan)
        self.steps = {it.id: _env_steps_done(plan, it) for it in items} if enabled else {}
        total = sum(_phase_steps(plan, it) for it in items) if enabled else 0
        self.bar = tqdm(total=total, initial=sum(self.steps.values()), unit="step",
                        desc="campaign env steps", disable=not enabled, mininterval=1.0,
                        smoothing=0.05, dynamic_ncols=True)

    def _read(self, items) -> None:
        for item in items:
            if item.kind != "eval":
                self.steps[item.id] = _env_steps_done(self.plan, item)
        self.bar.update(sum(self.steps.values()) - self.bar.n)

    def update(self, running) -> None:
        if self.enabled:
            running = list(running)
            self._read(running)
            self.bar.set_postfix_str(" ".join(sorted(it.id for it in running)), refresh=True)

    def finished(self, item) -> None:
        if self.enabled:
            self._read([item])

    def write(self, message: str) -> None:
        self.bar.write(message)

    def close(self) -> None:
        self.update([])
        self.bar.close()

"""One work item: what its own process does (:func:`execute_item`, the body of ``python -m
vicesbook campaign item``) and how the scheduler starts that process (:func:`_item_command`,
:func:`_run_subprocess`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from vicesbook.campaign.plan import Item, Plan, _eval_path, _source_item, work_items
from vicesbook.campaign.rules import eligibility, transfer_not_applicable
from vicesbook.campaign.status import _iteration_seconds, measured_rates
from vicesbook.experiments.provenance import portable_path
from vicesbook.experiments.rundir import atomic_write_text
from vicesbook.glstate import agent_render_environment


def execute_item(plan: Plan, item_id: str, deadline: float | None = None) -> str:
    """Run one work item to completion or until ``deadline`` (``time.time()``); returns its
    state afterwards. Raises on failure (the scheduler records it)."""
    from vicesbook.experiments.train import branch, train
    items = {it.id: it for it in work_items(plan)}
    if item_id not in items:
        raise ValueError(f"unknown work item {item_id!r}")
    item = items[item_id]
    run_dir = item.run_dir(plan)
    defaults = plan.data["defaults"]
    rates = measured_rates(plan)
    if item.kind == "eval":
        return _execute_eval(plan, item)
    if item.kind == "continue" and not (run_dir / "checkpoint.pt").exists():
        ok, why = eligibility(plan, item)
        if ok is False:
            atomic_write_text(run_dir / "skipped.json", json.dumps({"reason": why}))
            return "skipped"
        if ok is None:
            raise RuntimeError(f"{item.id} is not ready: {why}")
        src = _source_item(plan, item)
        branch(src.run_dir(plan) / "checkpoint.pt", run_dir, task_options=item.task_options,
               steps=item.steps)
    train(item.task, defaults.get("robot", "panda"), item.action_space, item.seed, item.steps,
          run_dir, resume=True, workers=defaults.get("workers"),
          task_options=item.task_options, ppo_options=dict(plan.data["ppo"]),
          profile=item.profile, show_progress=False, deadline=deadline,
          iteration_seconds=_iteration_seconds(plan, item, rates))
    return "done" if (run_dir / "done.json").exists() else "partial"


def _execute_eval(plan: Plan, item: Item) -> str:
    """An evaluation item: the run's checkpoint on ``item.robot`` (``[transfer]`` episodes and
    seed), written to ``eval_<robot>.csv``; "skipped" (nothing written) where not applicable."""
    from vicesbook.experiments.evaluate import evaluate
    run_dir = item.run_dir(plan)
    why = transfer_not_applicable(plan, item)
    if why:
        return "skipped"  # nothing to write: the state is derived from the plan
    tr = plan.data.get("transfer", {})
    # vices on path following: also the per-step trace, for claim 10 (paper Fig. 4)
    traced = item.task == "path_following" and item.action_space == "vices"
    result = evaluate(run_dir / "checkpoint.pt", robot=item.robot,
                      episodes=int(tr.get("episodes", 20)), seed=int(tr.get("seed", 10_000)),
                      trace=traced)
    table = result[0] if traced else result
    if traced:
        _write_trace(plan, item, result[1])
    table.insert(0, "phase", item.phase)
    table.insert(1, "run", item.run_id)
    table["train_seed"] = item.seed
    table["profile"] = item.profile
    table["plan_digest"] = plan.digest
    atomic_write_text(_eval_path(plan, item), table.to_csv(index=False))
    return "done"


def _write_trace(plan: Plan, item: Item, steps) -> None:
    """An evaluation's per-step trace (``trace_<robot>.csv``) and, on the Panda, claim 10's
    statistic (``stiffness_rise.json``)."""
    from vicesbook.experiments.evaluate import stiffness_rise
    from vicesbook.tasks.path_following import VIA_OFFSETS
    run_dir = item.run_dir(plan)
    atomic_write_text(run_dir / f"trace_{item.robot}.csv", steps.to_csv(index=False))
    if item.robot == "panda":
        value = stiffness_rise(steps, VIA_OFFSETS)
        atomic_write_text(run_dir / "stiffness_rise.json", json.dumps(
            {"value": value if np.isfinite(value) else None, "unit": "1/s^2",
             "window_steps": 10, "episodes": int(steps["episode"].nunique()),
             "plan_digest": plan.digest}))


def _item_command(plan: Plan, item: Item, deadline: float) -> list[str]:
    return [sys.executable, "-m", "vicesbook", "campaign", "item", item.id, "--plan",
            str(plan.path), "--root", str(plan.root), "--deadline", repr(deadline)]


def _portable(cmd: list[str]) -> list[str]:
    """``cmd`` as a log records it: ``python`` for the interpreter and every absolute path
    relative to its checkout (``portable_path``), so that logs in ``data/`` name no machine's
    folders."""
    return ["python", *(portable_path(a) if os.path.isabs(a) else a for a in cmd[1:])]


def _item_log(plan: Plan, item: Item) -> Path:
    """Where an item's process output goes: ``<root>/logs/<item id>.log``."""
    return plan.root / "logs" / (item.id.replace("/", "_").replace(":", "_") + ".log")


def _die_with_parent() -> None:
    """In the child, before exec: ask Linux to SIGKILL it when the campaign process dies (a
    ``kill -9`` of ``campaign run`` then stops its items too, instead of leaving them training
    and holding their runs' locks; their last checkpoint is whole, so the next run resumes)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: items then run on to their deadline
        pass


def _run_subprocess(cmd: list[str], log: str, kill_at: float,
                    env: dict | None = None) -> tuple[int, str]:
    """Run ``cmd`` (its output appended to ``log``, ``env`` added to its environment); SIGTERM
    at ``kill_at`` as a last resort (trainings stop themselves before their deadline). Returns
    (exit code, last stderr line)."""
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as out:
        out.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(_portable(cmd))}\n")
        out.flush()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, text=True,
                                env={**agent_render_environment(),
                                     "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                                     **(env or {})},
                                preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        try:
            _, err = proc.communicate(timeout=max(1.0, kill_at - time.time()))
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate()
        out.write(err)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return proc.returncode, (lines[-1] if lines else f"exit {proc.returncode}")

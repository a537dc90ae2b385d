"""The plan (``plan.toml``) and the work items it expands into.

:func:`load_plan` reads a plan; :func:`work_items` lists its items in the order they run:
:func:`training_items` (round-robin over seeds, ``order.first`` before all others, then each
``[[tranche2.arms]]``), each run followed by its evaluations (:func:`eval_items`). Nothing here
reads a run directory.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from vicesbook.paths import campaign_dir


def plan_path() -> Path:
    """The campaign's plan, ``<data root>/campaign/plan.toml`` (see :mod:`vicesbook.paths`)."""
    return campaign_dir() / "plan.toml"


@dataclass
class Plan:
    """A parsed ``plan.toml`` and the directory its results live in."""

    data: dict
    path: Path
    root: Path

    @property
    def runs_dir(self) -> Path:
        return self.root / self.data.get("runs_dir", "runs")

    @property
    def seeds(self) -> list[int]:
        return list(self.data["defaults"]["seeds"])

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.path.read_bytes()).hexdigest()[:12]


def load_plan(path: str | Path | None = None, root: str | Path | None = None) -> Plan:
    """Read a plan (default :func:`plan_path`, ``data/campaign/plan.toml``); results go to
    ``root`` (default: the plan's folder)."""
    path = Path(path) if path else plan_path()
    with open(path, "rb") as f:
        data = tomllib.load(f)
    for key in ("defaults", "ppo", "phase1"):
        if key not in data:
            raise ValueError(f"plan {path} has no [{key}] table")
    return Plan(data, path, Path(root) if root else path.parent)


@dataclass
class Item:
    """One unit of work: ``kind`` train / continue / eval of one run (and robot)."""

    kind: str
    phase: str
    task: str
    action_space: str
    seed: int
    robot: str = "panda"          # eval: the robot evaluated on
    steps: int = 0                # total env steps of the run (train / continue)
    profile: str = "paper"
    task_options: dict = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        return f"{self.phase}/{self.task}/{self.action_space}/s{self.seed}"

    @property
    def id(self) -> str:
        return f"eval:{self.run_id}:{self.robot}" if self.kind == "eval" else self.run_id

    def run_dir(self, plan: Plan) -> Path:
        return plan.runs_dir / self.phase / self.task / self.action_space / f"s{self.seed}"


def _phase_items(plan: Plan, phase: str, seed: int, tasks=None, spaces=None) -> list[Item]:
    """The training items of one phase table and seed (``tasks`` / ``spaces``: only those). A
    phase with ``from`` continues the runs of the phase it names (phase 2: the energy penalty
    on top of phase 1's checkpoint); any other phase trains from scratch."""
    spec = plan.data.get(phase)
    if not spec:
        return []
    items = []
    for task in spec["tasks"]:
        if tasks is not None and task not in tasks:
            continue
        for space in spec["action_spaces"]:
            if spaces is not None and space not in spaces:
                continue
            if "from" in spec:
                source = plan.data[spec["from"]]
                options = {**source.get("task_options", {}).get(task, {}),
                           **spec.get("task_options", {}).get(task, {}),
                           "energy_penalty": float(spec.get("energy_penalty", 0.0))}
                items.append(Item("continue", phase, task, space, seed,
                                  steps=int(source["steps"]) + int(spec["steps"]),
                                  profile=source.get("profile", "paper"), task_options=options))
            else:
                items.append(Item("train", phase, task, space, seed, steps=int(spec["steps"]),
                                  profile=spec.get("profile", "paper"),
                                  task_options=dict(spec.get("task_options", {}).get(task, {}))))
    return items


def arms(plan: Plan) -> list[dict]:
    """The plan's later arms (``[[tranche2.arms]]``): each names its phases, tasks, optional
    action spaces and seeds; their runs go after tranche 1's, arm by arm in plan order."""
    out = list(plan.data.get("tranche2", {}).get("arms", []))
    for arm in out:
        missing = [k for k in ("name", "phases", "tasks", "seeds") if k not in arm]
        if missing:
            raise ValueError(f"plan tranche2 arm {arm.get('name', '?')!r} lacks "
                             f"{', '.join(missing)}")
        unknown = [p for p in arm["phases"] if p not in plan.data]
        if unknown:
            raise ValueError(f"plan tranche2 arm {arm['name']!r} names unknown phase(s) "
                             f"{', '.join(unknown)}; the plan's phase tables: "
                             + ", ".join(k for k, v in plan.data.items()
                                         if isinstance(v, dict) and "tasks" in v))
    return out


def _memo(plan: Plan, key: str, build):
    """``build()``, kept on ``plan`` while ``plan.data`` stays the same (the work lists are
    asked for once per item by the gates and the state of every item; rebuilding them each time
    made a status table of the 2,178-item plan take ~7 s instead of ~1 s)."""
    fingerprint = json.dumps(plan.data, sort_keys=True, default=str)
    memo = plan.__dict__.setdefault("_memo", {})
    if key not in memo or memo[key][0] != fingerprint:
        memo[key] = (fingerprint, build())
    return list(memo[key][1])


def training_items(plan: Plan) -> list[Item]:
    """Training work in round-robin order: every cell of seed 0, then of seed 1, ...; the runs
    named in ``order.first`` (e.g. a task's first proof) go before all others. Then each
    ``[[tranche2.arms]]`` in plan order, round-robin over its own seeds."""
    return _memo(plan, "training_items", lambda: _training_items(plan))


def _training_items(plan: Plan) -> list[Item]:
    order = plan.data.get("order", {})
    phases = order.get("phases", ["phase1", "ablation", "phase2"])
    items = [it for seed in plan.seeds for phase in phases for it in _phase_items(plan, phase, seed)]
    first = list(order.get("first", []))
    unknown = set(first) - {it.id for it in items}
    if unknown:
        raise ValueError(f"plan order.first names unknown runs: {', '.join(sorted(unknown))}")
    items = sorted(items, key=lambda it: first.index(it.id) if it.id in first else len(first))
    seen = {it.id for it in items}
    for arm in arms(plan):
        for seed in arm["seeds"]:
            for phase in arm["phases"]:
                for it in _phase_items(plan, phase, int(seed), arm["tasks"],
                                       arm.get("action_spaces")):
                    if it.id not in seen:
                        seen.add(it.id)
                        items.append(it)
    return items


def eval_items(plan: Plan, run: Item) -> list[Item]:
    """The evaluations of a run: ``[transfer]`` robots (Panda and Sawyer), then the
    ``[transfer_matrix]`` robots (the other arms, beyond the paper) for its phases."""
    robots: list[str] = []
    for section, default_phases in (("transfer", ["phase1", "phase2", "ablation"]),
                                    ("transfer_matrix", [])):
        tr = plan.data.get(section, {})
        if run.phase in tr.get("phases", default_phases):
            robots += [r for r in tr.get("robots", []) if r not in robots]
    if "transfer" not in plan.data and run.phase in ("phase1", "phase2", "ablation"):
        robots = ["panda", "sawyer"] + robots
    return [Item("eval", run.phase, run.task, run.action_space, run.seed, robot=robot,
                 profile=run.profile) for robot in robots]


def work_items(plan: Plan) -> list[Item]:
    """Every work item of the plan, in plan order (each run followed by its evaluations)."""
    return _memo(plan, "work_items", lambda: [
        x for run in training_items(plan) for x in (run, *eval_items(plan, run))])


def _eval_path(plan: Plan, item: Item) -> Path:
    return item.run_dir(plan) / f"eval_{item.robot}.csv"


def _source_item(plan: Plan, item: Item) -> Item:
    spec = plan.data[item.phase]
    src = _phase_items(plan, spec["from"], item.seed)
    return next(x for x in src if x.task == item.task and x.action_space == item.action_space)


def _run_item(plan: Plan, item: Item) -> Item:
    """The training item whose run an evaluation item evaluates."""
    return next(x for x in _phase_items(plan, item.phase, item.seed)
                if x.task == item.task and x.action_space == item.action_space)


def _phase_steps(plan: Plan, item: Item) -> int:
    if item.kind == "continue":
        return int(plan.data[item.phase]["steps"])
    return item.steps

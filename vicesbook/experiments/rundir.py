"""A run directory on disk: its lock, atomic writes, and checkpoint loading.

Everything that writes into a run directory (training, the campaign, evaluations) goes through
these helpers, so that a process killed at any moment leaves each file either whole and old or
whole and new (temporary file, fsync, rename), and two processes never train one directory at
once (``out/.lock``, held with ``flock`` while a run trains; the kernel drops it when the
process dies).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

import pandas as pd
import torch

from vicesbook.paths import writable


class RunLocked(RuntimeError):
    """Another process is training this run directory."""


def lock_run(out: Path):
    """Hold ``out/.lock`` exclusively (released when the file is closed or the process dies)."""
    f = open(out / ".lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RunLocked(f"{out} is being trained by another process") from None
    return f


def run_is_locked(out: str | Path) -> bool:
    """Whether some process holds ``out/.lock`` now."""
    path = Path(out) / ".lock"
    if not path.exists():
        return False
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


def ensure_writable(folder: str | Path, need_bytes: int = 50_000_000) -> Path:
    """Create ``folder`` if needed and check that files can be written there and that the disk
    has ``need_bytes`` free (a run's checkpoints, tables and logs): a clear error *before* any
    training starts, instead of a crash at the first checkpoint."""
    folder = writable(folder)
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise ValueError(f"only {free / 1e6:.0f} MB free on the disk of {folder}; a run needs "
                         f"about {need_bytes / 1e6:.0f} MB")
    return folder


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint written by :func:`train`, with a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"{path} is not a readable vicesbook checkpoint ({e})") from None
    if not isinstance(ckpt, dict) or "env_spec" not in ckpt or "learner" not in ckpt:
        raise ValueError(f"{path} is not a vicesbook checkpoint (missing env_spec / learner)")
    return upgrade_checkpoint(ckpt)


# Task options whose default changed: what a checkpoint written before the option existed, and
# not naming it, was trained with (its resume, branch and evaluation then keep that meaning).
LEGACY_TASK_DEFAULTS = {"wiping": {"force_penalty": "excess"}}  # the default before the option existed
# The checkpoint format :func:`vicesbook.experiments.train.train` writes (``ckpt["format"]``).
# Format 1 (no ``format`` key) is every checkpoint written before 2026-12-25; from format 2 on, a
# checkpoint's options mean what today's defaults make of them, and LEGACY_TASK_DEFAULTS no
# longer apply. A format-1 checkpoint whose options name task ``settings`` is not legacy either:
# settings came after the last legacy default's option (2026-12-19 against 2026-12-14).
CHECKPOINT_FORMAT = 2


# metrics.csv columns renamed since: the old name -> the name written now, for the same numbers
# (``episode/force_mean`` was the mean force over every substep, free motion included, under a
# name that read as the paper's mean force in contact, ``episode/force_mean_contact``)
RENAMED_METRICS = {"episode/force_mean": "episode/force_mean_all"}
# eval_<robot>.csv columns likewise: ``force_mean`` was the episode summary's alias of
# ``force_mean_all`` (the same number, written beside it until the alias was removed)
RENAMED_EVALUATION_COLUMNS = {"force_mean": "force_mean_all"}


def upgrade_checkpoint(ckpt: dict) -> dict:
    """Fill in the options a checkpoint written before they existed left to defaults that have
    changed since (``LEGACY_TASK_DEFAULTS``; see ``CHECKPOINT_FORMAT`` for which checkpoints
    those are), so that it keeps the task it was trained on; and give its metrics rows today's
    column names (``RENAMED_METRICS``), so that a resumed run's table has one column per meter.
    A checkpoint written by today's code comes back with the options it was saved with: its
    resume compares them with the run's own, unchanged."""
    spec = ckpt["env_spec"]
    legacy = LEGACY_TASK_DEFAULTS.get(spec.get("task"), {}) if is_legacy_checkpoint(ckpt) else {}
    missing = {k: v for k, v in legacy.items() if k not in spec.get("options", {})}
    if missing:
        ckpt["env_spec"] = {**spec, "options": {**spec.get("options", {}), **missing}}
    if ckpt.get("rows"):
        ckpt["rows"] = [upgrade_metrics_row(row) for row in ckpt["rows"]]
    return ckpt


def is_legacy_checkpoint(ckpt: dict) -> bool:
    """Whether ``ckpt`` was written before the options of ``LEGACY_TASK_DEFAULTS`` existed."""
    if ckpt.get("format", 1) >= CHECKPOINT_FORMAT:
        return False
    return "settings" not in ckpt["env_spec"].get("options", {})


def upgrade_metrics_row(row: dict) -> dict:
    """A metrics row with today's column names (``RENAMED_METRICS``), in the same order."""
    if not any(old in row for old in RENAMED_METRICS):
        return row
    return {RENAMED_METRICS.get(k, k): v for k, v in row.items()}


def read_metrics(path: str | Path) -> pd.DataFrame:
    """A run's ``metrics.csv`` with today's column names (``RENAMED_METRICS``): tables written
    before a rename read as new ones (a table with both names keeps the new one, filled in from
    the old where empty)."""
    return _renamed(pd.read_csv(path), RENAMED_METRICS)


def read_evaluation(path: str | Path) -> pd.DataFrame:
    """An ``eval_<robot>.csv`` with today's column names (``RENAMED_EVALUATION_COLUMNS``), as
    :func:`read_metrics` reads a ``metrics.csv``."""
    return _renamed(pd.read_csv(path), RENAMED_EVALUATION_COLUMNS)


def _renamed(table: pd.DataFrame, renames: dict[str, str]) -> pd.DataFrame:
    for old, new in renames.items():
        if old not in table:
            continue
        if new in table:
            table[new] = table[new].fillna(table[old])
            table = table.drop(columns=old)
        else:
            table = table.rename(columns={old: new})
    return table


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically, creating its folder if needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, text.encode())


def read_json(path: Path):
    """The JSON value in ``path``, or None if it is missing or not (yet) valid JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None

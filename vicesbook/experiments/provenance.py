"""What made a number: the code version and the software it ran on, recorded beside results."""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import vicesbook

_ROOT = Path(vicesbook.__file__).resolve().parent.parent


def portable_path(path: str | Path) -> str:
    """``path`` relative to the repository it lies in (results must not record one machine's
    folders), else unchanged. That repository is this code's checkout or, failing that, the
    nearest enclosing vicesbook checkout (a ``.git`` beside a ``vicesbook/`` package): the
    campaign runs its code from a fixed worktree and writes into the main checkout's
    ``data/``, and its records name the file inside that checkout."""
    resolved = Path(path).resolve()
    for root in (_ROOT, *resolved.parents):
        if root == _ROOT or ((root / ".git").exists()
                             and (root / "vicesbook" / "__init__.py").is_file()):
            try:
                return resolved.relative_to(root).as_posix()
            except ValueError:
                continue
    return str(path)


def code_version() -> str:
    """``git`` commit of the vicesbook checkout (``+dirty`` with uncommitted changes outside
    ``data/``), or the package version when not run from a git checkout. A copy of the code
    shipped without its git history (a Ray worker node's, :mod:`vicesbook.campaign.cluster`)
    gets the driver's version through ``VICESBOOK_CODE_VERSION``. An installed package that
    happens to lie inside some other git repository (a virtual environment in a project folder)
    gets the package version, not that repository's commit."""
    if os.environ.get("VICESBOOK_CODE_VERSION"):
        return os.environ["VICESBOOK_CODE_VERSION"]
    installed = f"vicesbook-{vicesbook.__version__}"
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=_ROOT,
                             capture_output=True, text=True, check=True).stdout.strip()
        if Path(top).resolve() != _ROOT:
            return installed
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=_ROOT,
                                capture_output=True, text=True, check=True).stdout.strip()
        # results under data/ change while runs write them: only code makes a version dirty
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":(exclude)data"], cwd=_ROOT, capture_output=True,
                               text=True, check=True).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return installed


def software() -> dict[str, str]:
    """Versions of the packages that shape the numbers."""
    out = {"python": platform.python_version(), "machine": platform.machine()}
    for pkg in ("mujoco", "dm-control", "numpy", "torch"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def write_stamped_csv(table, path, **config) -> Path:
    """Write a results table with its provenance: ``config`` values, the code version and the
    software versions as columns. Returns the path."""
    table = table.copy()
    for key, value in {**config, "code_version": code_version(), **software()}.items():
        table[key] = value
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(path, index=False)
    return path

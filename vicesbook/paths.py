"""Where vicesbook reads and writes its data: one data root.

The data root holds ``campaign/`` (the reproduction campaign's plan, runs and tables),
``sweeps/``, ``studies/`` and ``benchmarks/``. It is, in order:

1. ``VICESBOOK_DATA`` if set (the CLI's ``--data DIR`` sets it for its command);
2. the repository's ``data/`` when vicesbook runs from a checkout (the package's parent folder
   holds ``pyproject.toml`` and ``data/``);
3. otherwise, for an installed package, nothing: :func:`data_root` raises and says how to choose
   one.

A folder that cannot be written gets a clear error from :func:`writable` (before any work starts,
not at the first checkpoint).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "VICESBOOK_DATA"
PACKAGE = Path(__file__).resolve().parent


def checkout_root() -> Path | None:
    """The repository that holds this package, or None for an installed package."""
    root = PACKAGE.parent
    if (root / "pyproject.toml").is_file() and (root / "data").is_dir():
        return root
    return None


def data_root() -> Path:
    """The data root (see the module docstring)."""
    value = os.environ.get(ENV_VAR)
    if value:
        return Path(value).expanduser()
    root = checkout_root()
    if root is None:
        raise ValueError(f"no data folder: vicesbook is installed outside a checkout; set "
                         f"{ENV_VAR}=DIR or pass --data DIR")
    return root / "data"


def campaign_dir() -> Path:
    """``<data root>/campaign``: the campaign's plan, runs and tables."""
    return data_root() / "campaign"


def writable(folder: str | Path) -> Path:
    """Create ``folder`` if needed and check that a file can be written there; a ``ValueError``
    that names the folder and the cause otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"cannot write to {folder}: {e.strerror or e}; choose another folder "
                         f"(--data DIR or {ENV_VAR}=DIR)") from None
    return folder

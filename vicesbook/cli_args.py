"""Argparse pieces shared by the commands of ``python -m vicesbook`` (:mod:`vicesbook.__main__`):
the value types, the help formatter and the examples shown under every command's help.

The type functions keep their underscore names: argparse quotes a type's ``__name__`` when the
conversion itself fails (``argument --steps: invalid _positive value: 'ten'``), and those messages
stay as they were.
"""

from __future__ import annotations

import argparse
import json

EPILOG = """examples:
  python -m vicesbook train --task door --action-space vices --steps 1000000 --out runs/door_vices
  python -m vicesbook evaluate --checkpoint runs/door_vices/checkpoint.pt --robot sawyer --video door.mp4
  python -m vicesbook sweep --tasks path_following --action-spaces ee_medium vices --seeds 0 1 2 --parallel 2
  python -m vicesbook campaign status"""


class Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows each option's default and keeps the examples' line breaks."""


def _json(text: str) -> dict:
    """A JSON object (``--task-options``, ``--ppo``)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def _non_negative(text: str) -> int:
    """An integer >= 0 (seeds, worker counts)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive(text: str) -> int:
    """An integer >= 1 (step budgets, episode counts); ``1_000_000`` is accepted."""
    value = int(text.replace("_", ""))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_command(sub, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand parser with the shared formatter and examples."""
    return sub.add_parser(name, help=help, formatter_class=Formatter, epilog=EPILOG)

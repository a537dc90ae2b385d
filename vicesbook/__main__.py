"""vicesbook: train, evaluate and sweep PPO policies in the VICES paper's eight action spaces,
and run the reproduction campaign. Each command has its own --help."""

from __future__ import annotations

import argparse
import os
import sys

from vicesbook.cli_args import EPILOG, Formatter
from vicesbook.paths import ENV_VAR


def main(argv: list[str] | None = None) -> int:
    from vicesbook.experiments import evaluate, sweep, train

    parser = argparse.ArgumentParser(prog="python -m vicesbook", description=__doc__,
                                     epilog=EPILOG, formatter_class=Formatter)
    parser.add_argument("--data", default=argparse.SUPPRESS, metavar="DIR",
                        help=f"data root of this command (sets {ENV_VAR}; default: "
                             f"${ENV_VAR}, else the checkout's data/)")
    sub = parser.add_subparsers(dest="command", required=True)
    commands = {"train": train, "evaluate": evaluate, "sweep": sweep}
    for module in commands.values():
        module.add_arguments(sub)

    from vicesbook.campaign.cli import add_arguments as add_campaign
    add_campaign(sub)

    args = parser.parse_args(argv)
    data, before = getattr(args, "data", None), os.environ.get(ENV_VAR)
    if data is not None:
        os.environ[ENV_VAR] = os.path.abspath(os.path.expanduser(data))
    try:
        if args.command == "campaign":
            from vicesbook.campaign.cli import main as campaign_main
            return campaign_main(args)
        return commands[args.command].main(args)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        if data is not None:  # for this command only (main() may be called in-process)
            if before is None:
                os.environ.pop(ENV_VAR, None)
            else:
                os.environ[ENV_VAR] = before


def _entry() -> int:
    """:func:`main` for ``python -m vicesbook``. A reader that stops early (``campaign status |
    head``) closes our stdout: stop quietly with status 1, as Unix tools do, and send what is
    still buffered to /dev/null so that the interpreter's own flush at exit cannot fail too."""
    try:
        code = main()
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(_entry())

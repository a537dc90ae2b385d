"""vicesbook: train, evaluate and sweep PPO policies in the VICES paper's eight action spaces,
and run the reproduction campaign. Each command has its own --help."""

from __future__ import annotations

import argparse
import json
import os
import sys


def _json(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


EPILOG = """examples:
  python -m vicesbook train --task door --action-space vices --steps 1000000 --out runs/door_vices
  python -m vicesbook evaluate --checkpoint runs/door_vices/checkpoint.pt --robot sawyer --video door.mp4
  python -m vicesbook sweep --tasks path_following --action-spaces ee_medium vices --seeds 0 1 2 --parallel 2
  python -m vicesbook campaign status"""


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows each option's default and keeps the examples' line breaks."""


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive(text: str) -> int:
    value = int(text.replace("_", ""))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    from vicesbook.control.action_spaces import ACTION_SPACES
    from vicesbook.control.profile import PROFILES
    from vicesbook.rl.toy import TOYS
    from vicesbook.robots.specs import ARMS, PROXY_ARMS
    from vicesbook.tasks import TASKS
    from vicesbook.tasks.settings import PRESETS_NAMES as SETTINGS_PRESETS

    tasks, spaces, robots, profiles = list(TASKS), list(ACTION_SPACES), list(ARMS), list(PROFILES)
    parser = argparse.ArgumentParser(prog="python -m vicesbook", description=__doc__,
                                     epilog=EPILOG, formatter_class=_Formatter)
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train PPO on one task x robot x action space",
                       formatter_class=_Formatter, epilog=EPILOG)
    t.add_argument("--task", required=True, choices=tasks + list(TOYS),
                   help="one of the paper's three tasks (toy tasks: for tests)")
    t.add_argument("--robot", default="panda", choices=robots, help="arm to train on")
    t.add_argument("--action-space", default="vices", choices=spaces, help="one of the eight")
    t.add_argument("--seed", type=_non_negative, default=0, help="seeds everything random")
    t.add_argument("--steps", type=_positive, default=1_000_000, help="total env steps")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--resume", action="store_true", help="continue the run in --out")
    t.add_argument("--extend", action="store_true",
                   help="with --resume: change the run's total to --steps (without it a "
                        "different total is refused)")
    t.add_argument("--workers", type=_non_negative, default=None,
                   help="worker processes (0: in-process; default: one process per core, "
                        "the learner's included)")
    t.add_argument("--task-options", type=_json, default={},
                   help='JSON object of task options, e.g. \'{"observation": "lowdim"}\'')
    t.add_argument("--ppo", type=_json, default={}, help="JSON object of PPOConfig overrides")
    t.add_argument("--profile", choices=profiles, default="paper", help="controller profile")
    t.add_argument("--settings", choices=SETTINGS_PRESETS, default=None,
                   help="task settings preset (default paper_text; lineage: the authors' task "
                        "code; see vicesbook.tasks.settings)")

    e = sub.add_parser("evaluate", help="evaluate a checkpoint on any robot",
                       formatter_class=_Formatter, epilog=EPILOG)
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--robot", default=None, choices=robots + list(PROXY_ARMS),
                   help="default: the robot it was trained on (panda_real: the sim-to-real "
                        "proxy)")
    e.add_argument("--episodes", type=_positive, default=20)
    e.add_argument("--seed", type=_non_negative, default=10_000,
                   help="seed of the first episode (then +1 per episode)")
    e.add_argument("--video", default=None, help="write the first episode as mp4")
    e.add_argument("--csv", default=None, help="write per-episode results")
    e.add_argument("--settings", choices=SETTINGS_PRESETS, default=None,
                   help="evaluate under these task settings (default: the checkpoint's)")

    s = sub.add_parser("sweep", help="run a grid of trainings; skips finished runs",
                       formatter_class=_Formatter, epilog=EPILOG)
    s.add_argument("--config", default=None, help="JSON file with the grid (keys as below)")
    s.add_argument("--tasks", nargs="+", default=None, choices=tasks, help="required")
    s.add_argument("--action-spaces", nargs="+", default=None, choices=spaces,
                   help="default: vices")
    s.add_argument("--robots", nargs="+", default=None, choices=robots, help="default: panda")
    s.add_argument("--seeds", nargs="+", type=_non_negative, default=None, help="default: 0")
    s.add_argument("--steps", type=_positive, default=None, help="default: 1000000")
    s.add_argument("--name", default=None, help="sweep name: <out>/<name>.csv")
    s.add_argument("--runs-dir", default=None, help="where the runs go (default data/runs)")
    s.add_argument("--out", default=None, help="where the tables go (default data/sweeps)")
    s.add_argument("--backend", choices=["local", "ray"], default="local")
    s.add_argument("--parallel", type=_positive, default=None, help="runs at once (local backend)")
    s.add_argument("--workers", type=_non_negative, default=None,
                   help="env worker processes per run")
    s.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    s.add_argument("--profile", choices=profiles, default=None,
                   help="controller profile of every run (default paper)")

    from vicesbook.campaign.cli import add_arguments as add_campaign
    add_campaign(sub)

    args = parser.parse_args(argv)
    try:
        if args.command == "train":
            from vicesbook.experiments.train import train
            options = dict(args.task_options)
            if args.settings is not None:
                if options.get("settings", args.settings) != args.settings:
                    raise ValueError(f"--settings {args.settings} contradicts --task-options "
                                     f"settings={options['settings']!r}")
                options["settings"] = args.settings
            table = train(args.task, args.robot, args.action_space, args.seed, args.steps,
                          args.out, resume=args.resume, workers=args.workers,
                          task_options=options, ppo_options=args.ppo,
                          profile=args.profile, extend=args.extend)
            last = table.iloc[-1]
            print(f"trained {int(last['env_steps'])} steps: return {last['episode/return']:.2f}, "
                  f"success {last['episode/success']:.3f}; table: {args.out}/metrics.csv")
        elif args.command == "evaluate":
            from vicesbook.experiments.evaluate import evaluate
            table = evaluate(args.checkpoint, args.robot, args.episodes, args.seed, args.video,
                             task_options=({"settings": args.settings} if args.settings
                                           else None))
            cols = [c for c in ("success", "return", "energy", "force_mean_contact", "force_max",
                                "joint_limit_hits") if c in table]
            print(table[cols].describe().loc[["mean", "std", "min", "max"]].to_string())
            if args.csv:
                table.to_csv(args.csv, index=False)
        elif args.command == "campaign":
            from vicesbook.campaign.cli import main as campaign_main
            return campaign_main(args)
        else:
            from vicesbook.experiments.sweep import sweep_from_args
            summary = sweep_from_args(args)
            failed = int((summary["status"] == "failed").sum())
            if failed:
                print(f"error: {failed} of {len(summary)} runs failed (see above)",
                      file=sys.stderr)
                return 1
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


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

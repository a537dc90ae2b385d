"""Command line: ``python -m vicesbook {train, evaluate, sweep, campaign} ...`` (``--help`` on
each)."""

from __future__ import annotations

import argparse
import json
import sys


def _json(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vicesbook", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train PPO on one task x robot x action space")
    t.add_argument("--task", required=True)
    t.add_argument("--robot", default="panda")
    t.add_argument("--action-space", default="vices")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--steps", type=int, default=1_000_000)
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--resume", action="store_true", help="continue the run in --out")
    t.add_argument("--workers", type=int, default=None, help="worker processes (0: in-process)")
    t.add_argument("--task-options", type=_json, default={}, help="JSON object")
    t.add_argument("--ppo", type=_json, default={}, help="JSON object of PPOConfig overrides")
    t.add_argument("--profile", choices=["paper", "vicesbook"], default="paper",
                   help="controller profile (a task option; default paper)")

    e = sub.add_parser("evaluate", help="evaluate a checkpoint on any robot")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--robot", default=None, help="default: the robot it was trained on")
    e.add_argument("--episodes", type=int, default=20)
    e.add_argument("--seed", type=int, default=10_000)
    e.add_argument("--video", default=None, help="write the first episode as mp4")
    e.add_argument("--csv", default=None, help="write per-episode results")

    s = sub.add_parser("sweep", help="run a grid of trainings; skips finished runs")
    s.add_argument("--config", default=None, help="JSON file with the grid (keys as below)")
    s.add_argument("--tasks", nargs="+", default=None)
    s.add_argument("--action-spaces", nargs="+", default=None)
    s.add_argument("--robots", nargs="+", default=None)
    s.add_argument("--seeds", nargs="+", type=int, default=None)
    s.add_argument("--steps", type=int, default=None)
    s.add_argument("--name", default=None, help="sweep name: data/sweeps/<name>.csv")
    s.add_argument("--runs-dir", default=None)
    s.add_argument("--backend", choices=["local", "ray"], default="local")
    s.add_argument("--parallel", type=int, default=None, help="runs at once (local backend)")
    s.add_argument("--workers", type=int, default=None, help="env worker processes per run")
    s.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    s.add_argument("--profile", choices=["paper", "vicesbook"], default=None,
                   help="controller profile of every run (default paper)")

    from vicesbook.experiments.campaign import add_arguments as add_campaign
    add_campaign(sub)

    args = parser.parse_args(argv)
    try:
        if args.command == "train":
            from vicesbook.experiments.train import train
            table = train(args.task, args.robot, args.action_space, args.seed, args.steps,
                          args.out, resume=args.resume, workers=args.workers,
                          task_options=args.task_options, ppo_options=args.ppo,
                          profile=args.profile)
            last = table.iloc[-1]
            print(f"trained {int(last['env_steps'])} steps: return {last['episode/return']:.2f}, "
                  f"success {last['episode/success']:.3f}; table: {args.out}/metrics.csv")
        elif args.command == "evaluate":
            from vicesbook.experiments.evaluate import evaluate
            table = evaluate(args.checkpoint, args.robot, args.episodes, args.seed, args.video)
            cols = ["success", "return", "energy", "force_mean", "force_max", "joint_limit_hits"]
            print(table[cols].describe().loc[["mean", "std", "min", "max"]].to_string())
            if args.csv:
                table.to_csv(args.csv, index=False)
        elif args.command == "campaign":
            from vicesbook.experiments.campaign import main as campaign_main
            return campaign_main(args)
        else:
            from vicesbook.experiments.sweep import sweep_from_args
            sweep_from_args(args)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

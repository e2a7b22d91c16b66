"""`gap collect {blocks,door}`: random-policy episodes into a Minari dataset."""

from __future__ import annotations

import argparse

from gap.commands import config_from_args
from gap.data.collect import CollectConfig, collect
from gap.env_ids import ENV_IDS


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = CollectConfig()
    parser.add_argument(
        "env",
        help=f"scene to collect in: blocks ({ENV_IDS['blocks']}) or door ({ENV_IDS['door']}),"
        " or a registered env id such as gap/Door-v2 (an older version)",
    )
    parser.add_argument("--episodes", type=int, default=defaults.episodes)
    parser.add_argument("--steps", type=int, default=defaults.steps, help="actions per episode")
    parser.add_argument("--workers", type=int, default=defaults.workers, help="processes")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--out", required=True, help="dataset folder to create")
    parser.add_argument("--force", action="store_true", help="replace an existing dataset")
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the episodes on a Ray cluster: auto, local (an in-process cluster) or"
        " host:port (instead of --workers processes)",
    )


def run(args: argparse.Namespace) -> int:
    config = config_from_args(CollectConfig, args)
    path = collect(config, args.out, force=args.force, ray=args.ray)
    print(f"wrote {config.episodes} episodes x {config.steps} steps to {path}")
    return 0

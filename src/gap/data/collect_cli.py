"""`gap collect {blocks,door}`: random-policy (or planned) episodes into a Minari dataset."""

from __future__ import annotations

import argparse

from gap.data.collect import CollectConfig, collect
from gap.errors import GapError


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = CollectConfig()
    parser.add_argument(
        "env",
        help="scene to collect in: blocks or door (gap/Door-v2), or a registered env id such"
        " as gap/Door-v1 (the first door scene)",
    )
    parser.add_argument("--episodes", type=int, default=defaults.episodes)
    parser.add_argument("--steps", type=int, default=defaults.steps, help="actions per episode")
    parser.add_argument("--workers", type=int, default=defaults.workers, help="processes")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--layout",
        default=defaults.layout,
        help="reset: paper (the authors') or wide (the hand anywhere clear of the blocks and,"
        " in the door scene, of the door at any start angle; docs/models.md)",
    )
    parser.add_argument(
        "--branches",
        type=int,
        default=defaults.branches,
        help="episodes per reset, each with its own random actions (1: the paper's; K > 1"
        " gives `gap train --sibling-goals` its siblings; docs/models.md)",
    )
    parser.add_argument(
        "--planner",
        metavar="RUN_DIR",
        help="plan the episodes with this trained model toward frames the random policy"
        " reached from each start (data aggregation, beyond the paper; docs/models.md)",
    )
    parser.add_argument(
        "--replan-every",
        type=int,
        help="with --planner: execute this many actions of each plan (as gap eval;"
        f" default {defaults.replan_every})",
    )
    parser.add_argument(
        "--cost", help=f"with --planner: the planning cost (as gap eval; default {defaults.cost})"
    )
    parser.add_argument("--out", required=True, help="dataset folder to create")
    parser.add_argument("--force", action="store_true", help="replace an existing dataset")
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the episodes on a Ray cluster: auto, local (an in-process cluster) or"
        " host:port (instead of --workers processes)",
    )


def run(args: argparse.Namespace) -> int:
    planning = {"replan_every": args.replan_every, "cost": args.cost}
    planning = {k: v for k, v in planning.items() if v is not None}
    if planning and args.planner is None:
        raise GapError("--replan-every and --cost set how --planner plans; give --planner too")
    config = CollectConfig(
        env=args.env,
        episodes=args.episodes,
        steps=args.steps,
        workers=args.workers,
        seed=args.seed,
        layout=args.layout,
        planner=args.planner,
        branches=args.branches,
        **planning,
    )
    path = collect(config, args.out, force=args.force, ray=args.ray)
    print(f"wrote {config.episodes} episodes x {config.steps} steps to {path}")
    return 0

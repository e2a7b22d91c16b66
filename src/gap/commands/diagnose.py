"""`gap diagnose`: which link of a model's planning loop is weakest, its cost or its dynamics."""

from __future__ import annotations

import argparse
from pathlib import Path

from gap.commands import config_from_args
from gap.commands.eval import add_planning_options
from gap.env_ids import KNOWN_ENV_IDS
from gap.experiments.diagnose import DiagnoseConfig, diagnose


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = DiagnoseConfig()
    parser.add_argument(
        "--run",
        nargs="+",
        default=[],
        help="run directories of models (none: the simulator rows and the scene check only)",
    )
    parser.add_argument(
        "--env",
        choices=KNOWN_ENV_IDS,
        help="the scene version (default: the runs', else the current one)",
    )
    parser.add_argument("--task", type=int, required=True, choices=(1, 2, 3, 4))
    parser.add_argument("--trials", type=int, default=defaults.trials)
    parser.add_argument("--sequences", type=int, default=defaults.sequences)
    parser.add_argument("--starts", type=int, default=defaults.starts)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--workers", type=int, default=defaults.workers, help="simulator processes")
    add_planning_options(
        parser, defaults.samples, defaults.precision, defaults.cost, defaults.replan_every
    )
    parser.add_argument("--out", help="output folder (default: RUN/diagnose/taskN)")


def run(args: argparse.Namespace) -> int:
    config = config_from_args(DiagnoseConfig, args, env_id=args.env)
    default = Path(args.run[0]) if args.run else Path("out")
    out = Path(args.out) if args.out else default / "diagnose" / f"task{args.task}"
    for line in diagnose(args.run, config, out, args.device):
        print(line)
    print(f"wrote {out}/diagnose.csv, diagnose.png and verdict.txt")
    return 0

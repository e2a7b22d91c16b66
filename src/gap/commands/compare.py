"""`gap compare`: the success of `gap eval` runs, paired on the same trials or over runs."""

from __future__ import annotations

import argparse
from pathlib import Path

from gap.errors import GapError
from gap.experiments.compare import comparison_table, load_evaluation, runs_table


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "evaluations",
        nargs="+",
        type=Path,
        metavar="EVAL",
        help="`gap eval --out` folders of one task, run with the same --trials and --seed; "
        "each is compared with the first",
    )
    parser.add_argument(
        "--against",
        nargs="+",
        type=Path,
        metavar="EVAL",
        help="evaluations of a second configuration's training runs (other seeds); EVAL "
        "are then the first configuration's runs, and the two are compared over the runs (the "
        "evaluations of one run's snapshots, `gap eval --iteration`, averaged into one)",
    )


def run(args: argparse.Namespace) -> int:
    if args.against is None and len(args.evaluations) < 2:
        raise GapError("give at least two `gap eval` output folders to compare")
    first = [load_evaluation(folder) for folder in args.evaluations]
    if args.against is None:
        print("\n".join(comparison_table(first)))
    else:
        print("\n".join(runs_table(first, [load_evaluation(f) for f in args.against])))
    return 0

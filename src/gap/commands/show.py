"""`gap show`: a picture of Tasks 1-4, their start, goal and random-policy frames."""

from __future__ import annotations

import argparse

from gap.viz.tasks_figure import draw_tasks


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="tasks.png", help="PNG file to write")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of every task")


def run(args: argparse.Namespace) -> int:
    print(f"wrote {draw_tasks(args.out, args.seed)}")
    return 0

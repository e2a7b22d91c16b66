"""`gap theorem`: the Theorem 1 study on 2-D navigation (Fig. 2)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gap.commands import config_from_args
from gap.errors import GapError
from gap.experiments.theorem import (
    DEFAULT_EPS,
    NavigationTask,
    StudyConfig,
    plot_study,
    run_study,
    summary,
    write_csv,
)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=500, help="goals per setting (500)")
    parser.add_argument("--out", type=Path, required=True, help="folder for theorem.csv/.png")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument(
        "--eps",
        type=float,
        nargs="+",
        default=list(DEFAULT_EPS),
        help=f"noise magnitudes ({' '.join(f'{e:g}' for e in DEFAULT_EPS)})",
    )
    parser.add_argument("--candidates", type=int, default=100, help="sequences per trial (100)")
    parser.add_argument("--horizon", type=int, default=10, help="steps per sequence (10)")
    parser.add_argument(
        "--max-action", type=float, default=0.2, help="action box [-m, m]^2 per step (0.2)"
    )


def run(args: argparse.Namespace) -> int:
    try:
        task = config_from_args(NavigationTask, args)
        config = config_from_args(StudyConfig, args, eps=tuple(args.eps), task=task)
    except ValueError as error:
        raise GapError(str(error)) from None
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise GapError(f"--out {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise GapError(f"cannot create --out {out}: {error.strerror}") from None
    rows = run_study(config, progress=sys.stderr.isatty(), threads=1)
    write_csv(rows, out / "theorem.csv")
    plot_study(rows, out / "theorem.png")
    print(summary(rows))
    print(f"wrote {out / 'theorem.csv'} and {out / 'theorem.png'}")
    return 0

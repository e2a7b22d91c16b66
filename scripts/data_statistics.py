"""The data statistics of docs/envs.md for collected datasets: hand motion per step, the
share of it each step's own action explains (R^2, and with the 8 previous actions), and in
the door scene the episodes that turn the door and the hindsight pairs whose door angles
differ by more than 0.2, 0.5 and 1 rad.

    .venv/bin/python scripts/data_statistics.py DATASET [DATASET ...]
"""

from __future__ import annotations

import argparse
import sys

from gap.data import load
from gap.data.statistics import data_statistics, statistics_table
from gap.errors import GapError


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("datasets", nargs="+", help="dataset folders written by `gap collect`")
    args = parser.parse_args()
    try:
        rows = [data_statistics(load(path)) for path in args.datasets]
    except GapError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(statistics_table(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The `gap` command line: one subcommand per job, each parsed by its module in `gap.commands`."""

from __future__ import annotations

import argparse
import importlib
import sys

from gap.errors import GapError

# subcommand -> its help; its module, gap.commands.<subcommand> with "-" as "_", exposes
# `configure_parser(parser)` and `run(args) -> int`.
COMMANDS: dict[str, str] = {
    "collect": "collect random-policy episodes in a scene",
    "show": "write a picture of Tasks 1-4 (start, goal, random frames)",
    "theorem": "the Theorem 1 study on 2-D navigation (Fig. 2)",
    "train": "train a latent dynamics model (GAP or a baseline)",
    "eval": "success rate of latent MPC or the oracle on a task",
    "compare": (
        "success of `gap eval` runs: paired on the same trials (McNemar), or over training runs"
    ),
    "model-error": "Experiment 1: model error by true-cost group",
    "diagnose": "which link of a model's planning loop is weakest: its cost or its dynamics",
    "video": "Experiment 3: train SVG-LP / GAP video models and score them",
    "reproduce": "the whole pipeline, resumable, ending in report.md",
}


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the selected subcommand's module is imported (fast start-up)."""
    parser = argparse.ArgumentParser(prog="gap", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            module = importlib.import_module(f"gap.commands.{name.replace('-', '_')}")
            module.configure_parser(command_parser)
            command_parser.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    selected = next((arg for arg in argv if not arg.startswith("-")), None)
    args = build_parser(selected).parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except GapError as error:
        print(f"gap {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

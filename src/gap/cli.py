"""The `gap` command line: one subcommand per job, each parsed by its module in `gap.commands`."""

from __future__ import annotations

import argparse
import importlib
import sys

from gap.errors import GapError

# subcommand -> module exposing `configure_parser(parser)` and `run(args) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "collect": ("gap.commands.collect", "collect random-policy episodes in a scene"),
    "show": ("gap.commands.show", "write a picture of Tasks 1-4 (start, goal, random frames)"),
    "theorem": ("gap.commands.theorem", "the Theorem 1 study on 2-D navigation (Fig. 2)"),
    "train": ("gap.commands.train", "train a latent dynamics model (GAP or a baseline)"),
    "eval": ("gap.commands.eval", "success rate of latent MPC or the oracle on a task"),
    "compare": (
        "gap.commands.compare",
        "success of `gap eval` runs: paired on the same trials (McNemar), or over training runs",
    ),
    "model-error": ("gap.commands.model_error", "Experiment 1: model error by true-cost group"),
    "diagnose": (
        "gap.commands.diagnose",
        "which link of a model's planning loop is weakest: its cost or its dynamics",
    ),
    "video": ("gap.commands.video", "Experiment 3: train SVG-LP / GAP video models and score them"),
    "reproduce": ("gap.commands.reproduce", "the whole pipeline, resumable, ending in report.md"),
}


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the selected subcommand's module is imported (fast start-up)."""
    parser = argparse.ArgumentParser(prog="gap", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            module = importlib.import_module(module_name)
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

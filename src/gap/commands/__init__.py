"""The argument parsing of every `gap` command: each module has ``configure_parser(parser)``
and ``run(args) -> int`` over the library below."""

from __future__ import annotations

import argparse
from dataclasses import fields
from typing import Any, TypeVar

from gap.planning.latent_mpc import COSTS, PRECISIONS
from gap.training.config import DEVICES

Config = TypeVar("Config")


def config_from_args(cls: type[Config], args: argparse.Namespace, **values: Any) -> Config:
    """A ``cls`` config from ``values`` and the parsed flags named as its other fields."""
    names = {field.name for field in fields(cls)} - values.keys()
    return cls(**{name: getattr(args, name) for name in names if hasattr(args, name)}, **values)


def add_planning_options(
    parser: argparse.ArgumentParser, samples: int, precision: str, cost: str, replan_every: int
) -> None:
    """The latent planner's flags that `gap eval` and `gap diagnose` share, with defaults."""
    parser.add_argument("--samples", type=int, default=samples, help="CEM samples")
    parser.add_argument("--device", default="auto", choices=DEVICES)
    parser.add_argument(
        "--precision",
        default=precision,
        choices=PRECISIONS,
        help="latent rollout precision: bf16 runs a compiled bfloat16 copy of the dynamics "
        "(about 3x faster planning on a CPU with AMX; needs a C++ compiler)",
    )
    parser.add_argument(
        "--cost",
        default=cost,
        choices=COSTS,
        help="planning cost: latent (the paper's, mean over steps), latent-final (last step),"
        " latent-ramp (step h of H weighted by h), image-final (decoded last frame to the"
        " goal image) or image-blur (the same after a Gaussian blur of both)",
    )
    parser.add_argument(
        "--replan-every",
        type=int,
        default=replan_every,
        help="execute this many actions of each plan before replanning (the paper's 15: "
        "replan once per 30-step episode; smaller is receding-horizon MPC)",
    )

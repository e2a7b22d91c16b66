"""The argument parsing of every `gap` command: each module has ``configure_parser(parser)``
and ``run(args) -> int`` over the library below."""

from __future__ import annotations

import argparse
from dataclasses import fields
from typing import Any, TypeVar

Config = TypeVar("Config")


def config_from_args(cls: type[Config], args: argparse.Namespace, **values: Any) -> Config:
    """A ``cls`` config from ``values`` and the parsed flags named as its other fields."""
    names = {field.name for field in fields(cls)} - values.keys()
    return cls(**{name: getattr(args, name) for name in names if hasattr(args, name)}, **values)

"""Atomic writes: a figure or table appears under its final name only when complete."""

from __future__ import annotations

import os
from pathlib import Path


def temporary_twin(path: str | Path) -> Path:
    """A sibling name to write to before ``os.replace`` onto ``path`` (same suffix)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def save_figure(figure, path: str | Path, **kwargs) -> Path:
    """Save a matplotlib figure atomically, creating the parent folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_twin(path)
    figure.savefig(temporary, **kwargs)
    os.replace(temporary, path)
    return path

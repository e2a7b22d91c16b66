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


def save_gif(frames, path: str | Path, scale: int = 3, frame_seconds: float = 0.12) -> Path:
    """Save uint8 (H, W, 3) frames atomically as a looping GIF, each pixel ``scale`` wide.

    Each frame takes its own 256-colour palette (fast octree: a tenth of the time of the
    median cut, which was most of a short evaluation's) at its stored size, then is enlarged.
    """
    from PIL import Image

    path = Path(path)
    images = []
    for frame in frames:
        small = Image.fromarray(frame).quantize(256, Image.Quantize.FASTOCTREE)
        images.append(
            small.resize((small.width * scale, small.height * scale), Image.Resampling.NEAREST)
        )
    temporary = temporary_twin(path)
    images[0].save(
        temporary,
        save_all=True,
        append_images=images[1:],
        duration=round(frame_seconds * 1000),
        loop=0,
    )
    os.replace(temporary, path)
    return path

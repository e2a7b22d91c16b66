"""Figures and episode GIFs, written atomically (`gap.files`)."""

from __future__ import annotations

from pathlib import Path

from gap.files import atomic_open


def save_figure(figure, path: str | Path, **kwargs) -> Path:
    """Save a matplotlib figure atomically (its format from the suffix), creating the folder."""
    path = Path(path)
    with atomic_open(path, binary=True) as file:
        figure.savefig(file, format=path.suffix.lstrip("."), **kwargs)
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
    with atomic_open(path, binary=True) as file:
        images[0].save(
            file,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=round(frame_seconds * 1000),
            loop=0,
        )
    return path

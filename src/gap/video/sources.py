"""Video sequences by data format, split into training and held-out goal-reaching windows.

Splits: ``gap`` (a `gap collect` dataset) by episode 80/20 with a fixed seed, ``bair`` the
folder's own train / test, ``robonet`` random 80/20 (``ROBONET_TRAIN_FRACTION``,
``ROBONET_SPLIT_SEED``). Sequences are split whole, then cut back to back into windows of the
model's length; a window's goal is its own last frame, as the models take it.
"""

from __future__ import annotations

from pathlib import Path

from gap.data import load
from gap.errors import GapError
from gap.video.datasets import (
    BAIR_WINDOW,
    ROBONET_SPLIT_SEED,
    ROBONET_TRAIN_FRACTION,
    ROBONET_WINDOW,
    VideoSequences,
    WindowSpec,
    read_bair,
    read_robonet,
)

GAP_TRAIN_FRACTION = 0.8
GAP_SPLIT_SEED = 0
# The windows of each format; `gap` episodes take BAIR's (2 context frames, 10 predicted).
FORMAT_WINDOWS = {"gap": BAIR_WINDOW, "bair": BAIR_WINDOW, "robonet": ROBONET_WINDOW}
FORMATS = tuple(FORMAT_WINDOWS)


def gap_sequences(path: str | Path) -> VideoSequences:
    """Every episode of a `gap collect` dataset as one sequence; ids ``episode_{e}``."""
    dataset = load(path)
    ids = tuple(f"episode_{e}" for e in range(dataset.num_episodes))
    return VideoSequences(dataset.frames, dataset.actions, f"gap/{dataset.env_id}", ids)


def _split(path: Path, format: str) -> tuple[VideoSequences, VideoSequences]:
    if format == "gap":
        return gap_sequences(path).split(GAP_TRAIN_FRACTION, GAP_SPLIT_SEED)
    if format == "bair":
        return read_bair(path, "train"), read_bair(path, "test")
    return read_robonet(path).split(ROBONET_TRAIN_FRACTION, ROBONET_SPLIT_SEED)


def _checked(path: str | Path, format: str, window: WindowSpec | None) -> tuple[Path, WindowSpec]:
    if format not in FORMAT_WINDOWS:
        raise GapError(f"unknown video data format {format!r}; choose from {', '.join(FORMATS)}")
    path = Path(path)
    if not path.exists():
        raise GapError(f"video data path {path} does not exist")
    return path, FORMAT_WINDOWS[format] if window is None else window


def _windows(sequences: VideoSequences, window: WindowSpec, name: str) -> VideoSequences:
    windows = sequences.windows(window)
    if len(windows) == 0:
        raise GapError(f"{sequences.source} leaves no {name} window of {window.length} frames")
    return windows


def load_sequences(
    path: str | Path, format: str, window: WindowSpec | None = None
) -> tuple[VideoSequences, VideoSequences]:
    """(train, test) windows of ``window`` (default: the format's) from the data at ``path``."""
    path, window = _checked(path, format, window)
    train, test = _split(path, format)
    return _windows(train, window, "training"), _windows(test, window, "held-out")


def load_held_out(
    path: str | Path, format: str, window: WindowSpec | None = None
) -> VideoSequences:
    """The test windows of ``load_sequences`` alone (BAIR's training folder is not read)."""
    path, window = _checked(path, format, window)
    test = read_bair(path, "test") if format == "bair" else _split(path, format)[1]
    return _windows(test, window, "held-out")

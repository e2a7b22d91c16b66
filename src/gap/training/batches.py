"""Hindsight-relabelled sub-trajectory batches from an in-memory dataset.

A sample is an episode e, a chunk of `chunk_length` consecutive frames starting at frame c
(the paper's 30-step sub-trajectory), and a start offset t drawn uniformly among those whose
window fits in the chunk (the authors' code used every offset: 30 times the compute). Its goal
is the chunk's last frame s_{c + chunk_length - 1} (hindsight relabelling), its start image
s_c, and its window the frames s_{c+t .. c+t+W} with actions a_{c+t .. c+t+W-1}, where W is
the number of actions the model needs at the current horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gap.data.dataset import Dataset
from gap.errors import GapError
from gap.models.base import images_to_tensor
from gap.models.config import IMAGE_CHANNELS, IMAGE_SIZE


@dataclass(frozen=True)
class Batch:
    """Host-side uint8 batch, straight from the dataset arrays."""

    frames: np.ndarray  # (B, W + 1, 64, 64, 3) uint8: s_{c+t .. c+t+W}
    actions: np.ndarray  # (B, W, 4) float32
    goal: np.ndarray  # (B, 64, 64, 3) uint8: s_{c + chunk_length - 1}
    start: np.ndarray  # (B, 64, 64, 3) uint8: s_c
    episode: np.ndarray  # (B,) int
    chunk_start: np.ndarray  # (B,) int: c
    offset: np.ndarray  # (B,) int: t
    history: np.ndarray  # (B, K, 4) float32: a_{c+t-K .. c+t-1}, zeros before the episode


@dataclass(frozen=True)
class TensorBatch:
    """The same batch on a device: images NCHW with channels-last strides, float in [0, 1]
    (``frames`` may stay uint8: see `to_device`)."""

    frames: torch.Tensor  # (B, W + 1, 3, 64, 64)
    actions: torch.Tensor  # (B, W, 4)
    goal: torch.Tensor  # (B, 3, 64, 64)
    start: torch.Tensor  # (B, 3, 64, 64)
    history: torch.Tensor  # (B, K, 4)


def validate_dataset(dataset: Dataset, chunk_length: int) -> None:
    """Refuse, with one clear line, data whose arrays cannot feed the models or the chunks."""
    frames, actions = dataset.frames, dataset.actions
    expected = (IMAGE_SIZE, IMAGE_SIZE, IMAGE_CHANNELS)
    if frames.ndim != 5 or tuple(frames.shape[2:]) != expected:
        raise GapError(
            f"dataset frames must be (episodes, steps + 1, {IMAGE_SIZE}, {IMAGE_SIZE},"
            f" {IMAGE_CHANNELS}), got {tuple(frames.shape)}"
        )
    if frames.dtype != np.uint8:
        raise GapError(f"dataset frames must be uint8, got {frames.dtype}")
    if actions.ndim != 3 or actions.shape[:2] != (frames.shape[0], frames.shape[1] - 1):
        raise GapError(
            f"dataset actions {tuple(actions.shape)} do not match frames {tuple(frames.shape)}:"
            " expected (episodes, steps, action_dim) with one frame more than actions"
        )
    if not np.issubdtype(actions.dtype, np.floating):
        raise GapError(f"dataset actions must be floats, got {actions.dtype}")
    if frames.shape[1] < chunk_length:
        raise GapError(
            f"episodes have {frames.shape[1]} frames, fewer than the chunk length {chunk_length}:"
            f" collect episodes of at least {chunk_length - 1} steps"
        )
    if frames.shape[0] < 1:
        raise GapError("dataset has no episodes")


class SubTrajectorySampler:
    """Draws relabelled sub-trajectory batches; all randomness comes from the given generator."""

    def __init__(self, dataset: Dataset, chunk_length: int, history: int = 0) -> None:
        validate_dataset(dataset, chunk_length)
        self.chunk_length = chunk_length
        self.history = history  # actions before the window that each sample also carries
        self.episodes = dataset.num_episodes
        self.frames_per_episode = dataset.steps + 1
        # Flat views (no copy for contiguous arrays): frame index e * (steps + 1) + i.
        self._frames = dataset.frames.reshape(-1, *dataset.frames.shape[2:])
        self._actions = dataset.actions.reshape(-1, dataset.actions.shape[-1])
        self._action_stride = dataset.steps

    @property
    def chunks_per_episode(self) -> int:
        return self.frames_per_episode - self.chunk_length + 1

    def sample(self, batch_size: int, window: int, rng: np.random.Generator) -> Batch:
        """``batch_size`` samples whose window holds ``window`` actions (window + 1 frames)."""
        return self.gather(*self.indices(batch_size, window, rng), window)

    def indices(
        self, batch_size: int, window: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (episode, chunk start, offset, goal frame) of each sample that `sample` draws."""
        if not 0 <= window <= self.chunk_length - 1:
            raise GapError(f"window {window} does not fit a chunk of {self.chunk_length} frames")
        episode = rng.integers(0, self.episodes, size=batch_size)
        chunk_start = rng.integers(0, self.chunks_per_episode, size=batch_size)
        offset = rng.integers(0, self.chunk_length - window, size=batch_size)
        return episode, chunk_start, offset, chunk_start + self.chunk_length - 1

    def gather(
        self,
        episode: np.ndarray,
        chunk_start: np.ndarray,
        offset: np.ndarray,
        goal_frame: np.ndarray,
        window: int,
    ) -> Batch:
        """The batch for explicit (episode, chunk start, offset, goal frame)."""
        first = chunk_start + offset
        steps = np.arange(window + 1)
        frame_index = (episode * self.frames_per_episode + first)[:, None] + steps
        action_index = (episode * self._action_stride + first)[:, None] + steps[:-1]
        before = first[:, None] + np.arange(-self.history, 0)  # episode-relative indices
        history = self._actions[episode[:, None] * self._action_stride + np.maximum(before, 0)]
        history = np.where((before >= 0)[..., None], history, 0.0).astype(np.float32)
        return Batch(
            frames=self._frames[frame_index],
            actions=self._actions[action_index].astype(np.float32, copy=False),
            goal=self._frames[episode * self.frames_per_episode + goal_frame],
            start=self._frames[episode * self.frames_per_episode + chunk_start],
            episode=episode,
            chunk_start=chunk_start,
            offset=offset,
            history=history,
        )


def to_device(batch: Batch, device: torch.device, float_frames: bool = True) -> TensorBatch:
    """Move a batch to ``device`` as uint8 and convert there (4x less to copy than floats);
    ``float_frames=False`` leaves the frames uint8 for a loss that reads only some of them."""
    return TensorBatch(
        frames=images_to_tensor(torch.from_numpy(batch.frames), device, float_frames),
        actions=torch.from_numpy(batch.actions).to(device, non_blocking=True),
        goal=images_to_tensor(torch.from_numpy(batch.goal), device),
        start=images_to_tensor(torch.from_numpy(batch.start), device),
        history=torch.from_numpy(batch.history).to(device, non_blocking=True),
    )

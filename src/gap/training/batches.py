"""Hindsight-relabelled sub-trajectory batches from an in-memory dataset.

A sample is an episode e, a chunk of `chunk_length` consecutive frames starting at frame c
(the paper's 30-step sub-trajectory), and a start offset t inside the chunk. Its goal is the
chunk's last frame s_{c + chunk_length - 1} (hindsight relabelling), its start image the
chunk's first frame s_c, and its window the frames s_{c+t .. c+t+W} with actions
a_{c+t .. c+t+W-1}, where W is the number of actions the model needs at the current horizon.
Start offsets are sampled uniformly from those whose window fits in the chunk (the authors'
code used every offset of every chunk, 30 times the compute per iteration).

Beyond the paper, a fraction of the samples (`episode_goal_fraction`, 0 in the paper) take
as goal a frame drawn uniformly from their whole episode, before or after the window
(`goals_from="episode"`), or from the frames at or before the window's first (`"past"`):
a past goal shows where the blocks were, so a residual to it shrinks only if the window's
actions push a block back, never by itself. Under
the chunk-end goal alone a block that moves inside the window nearly always moves toward
its goal (96 % of the moves on the quick preset's block data), so a goal-conditioned model
can learn "contact shrinks the residual" without learning the direction of the push
(docs/models.md, "Hindsight goals let GAP learn that any push helps").

On data whose episodes share resets (`gap collect --branches K`), a further fraction
(`sibling_goal_fraction`) takes its window from the start of such an episode and its goal
from a sibling: the frame at the chunk's end in another episode of the same reset. That goal
was reached from the window's start, by other actions than the window's, which is the case
a planner meets with all but its best candidates.

A fraction `start_window_fraction` of the samples is the relabelled sample of an episode's
first frame: chunk 0, offset 0, the chunk-end goal (whatever goal the sample had drawn). The
uniform sampler starts one window in 330 there at horizon 15 (22 chunks x 15 offsets), yet
every trial of a task starts from a reset (docs/models.md, "Windows at the episode's start").

A fraction `push_window_fraction` of the samples takes its window from the push windows of
training/push_windows.py, the four directions of a push equally often, with an offset drawn
uniformly among those that place the window in a chunk; its goal is drawn as any sample's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gap.data.dataset import Dataset
from gap.errors import GapError
from gap.models.base import images_to_tensor
from gap.models.config import IMAGE_CHANNELS, IMAGE_SIZE
from gap.training.config import GOAL_SOURCES
from gap.training.push_windows import PushWindows


@dataclass(frozen=True)
class Batch:
    """Host-side uint8 batch, straight from the dataset arrays."""

    frames: np.ndarray  # (B, W + 1, 64, 64, 3) uint8: s_{c+t .. c+t+W}
    actions: np.ndarray  # (B, W, 4) float32
    goal: np.ndarray  # (B, 64, 64, 3) uint8: s_{c + chunk_length - 1} (or an episode frame)
    start: np.ndarray  # (B, 64, 64, 3) uint8: s_c
    episode: np.ndarray  # (B,) int
    goal_episode: np.ndarray  # (B,) int: the episode the goal frame is from (a sibling's)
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

    def __init__(
        self,
        dataset: Dataset,
        chunk_length: int,
        history: int = 0,
        episode_goal_fraction: float = 0.0,
        goals_from: str = "episode",
        sibling_goal_fraction: float = 0.0,
        start_window_fraction: float = 0.0,
        push_window_fraction: float = 0.0,
        push_threshold: float = 0.1,
    ) -> None:
        validate_dataset(dataset, chunk_length)
        if not 0.0 <= episode_goal_fraction <= 1.0:
            raise GapError(f"episode_goal_fraction must be in [0, 1], got {episode_goal_fraction}")
        if goals_from not in GOAL_SOURCES:
            choices = ", ".join(GOAL_SOURCES)
            raise GapError(f"goals_from must be one of {choices}, not {goals_from!r}")
        if not 0.0 <= sibling_goal_fraction <= 1.0:
            raise GapError(f"sibling_goal_fraction must be in [0, 1], got {sibling_goal_fraction}")
        if not 0.0 <= start_window_fraction <= 1.0:
            raise GapError(f"start_window_fraction must be in [0, 1], got {start_window_fraction}")
        if not 0.0 <= push_window_fraction <= 1.0:
            raise GapError(f"push_window_fraction must be in [0, 1], got {push_window_fraction}")
        self.push_windows = None
        if push_window_fraction > 0:
            self.push_windows = PushWindows(dataset.states, push_threshold)
        self.push_window_fraction = push_window_fraction
        self.siblings = None
        if sibling_goal_fraction > 0:
            self.siblings = SiblingEpisodes(dataset.reset_seeds, dataset.num_episodes)
        if self.siblings is not None and self.siblings.eligible.size == 0:
            raise GapError(
                "sibling goals need episodes that share a reset: collect the data with"
                " `gap collect --branches 2` or more"
            )
        self.sibling_goal_fraction = sibling_goal_fraction
        self.start_window_fraction = start_window_fraction
        self.chunk_length = chunk_length
        self.history = history  # actions before the window that each sample also carries
        self.episode_goal_fraction = episode_goal_fraction
        self.goals_from = goals_from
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
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (episode, chunk start, offset, goal frame, goal episode) of each sample that
        `sample` draws; goal frames are relative to the goal's episode."""
        if not 0 <= window <= self.chunk_length - 1:
            raise GapError(f"window {window} does not fit a chunk of {self.chunk_length} frames")
        episode = rng.integers(0, self.episodes, size=batch_size)
        chunk_start = rng.integers(0, self.chunks_per_episode, size=batch_size)
        offset = rng.integers(0, self.chunk_length - window, size=batch_size)
        if self.push_windows is not None:  # no extra draws otherwise: the paper's stream
            self._place_push_windows(episode, chunk_start, offset, window, rng)
        goal_frame = chunk_start + self.chunk_length - 1
        if self.episode_goal_fraction > 0:  # no extra draws otherwise: the paper's stream
            anywhere = rng.random(batch_size) < self.episode_goal_fraction
            last = self.frames_per_episode - 1
            if self.goals_from == "past":
                last = chunk_start + offset
            drawn = rng.integers(0, last + 1, size=batch_size)
            goal_frame = np.where(anywhere, drawn, goal_frame)
        if self.start_window_fraction > 0:  # no extra draws otherwise, as above
            at_start = rng.random(batch_size) < self.start_window_fraction
            chunk_start = np.where(at_start, 0, chunk_start)
            offset = np.where(at_start, 0, offset)
            goal_frame = np.where(at_start, self.chunk_length - 1, goal_frame)
        goal_episode = episode
        if self.sibling_goal_fraction > 0:  # no extra draws otherwise, as above
            from_sibling = rng.random(batch_size) < self.sibling_goal_fraction
            own, other = self.siblings.draw(batch_size, rng)
            episode = np.where(from_sibling, own, episode)
            goal_episode = np.where(from_sibling, other, episode)
            chunk_start = np.where(from_sibling, 0, chunk_start)
            offset = np.where(from_sibling, 0, offset)
            goal_frame = np.where(from_sibling, self.chunk_length - 1, goal_frame)
        return episode, chunk_start, offset, goal_frame, goal_episode

    def _place_push_windows(
        self,
        episode: np.ndarray,
        chunk_start: np.ndarray,
        offset: np.ndarray,
        window: int,
        rng: np.random.Generator,
    ) -> None:
        """Overwrite, in place, the push fraction of the samples with push windows."""
        pushed = np.flatnonzero(rng.random(episode.size) < self.push_window_fraction)
        drawn = self.push_windows.draw(pushed.size, window, rng)
        if drawn is None:  # no window this short moves a block that far: uniform samples
            return
        episode[pushed], first = drawn
        lowest = np.maximum(0, first - (self.chunks_per_episode - 1))
        highest = np.minimum(first, self.chunk_length - 1 - window)
        offset[pushed] = rng.integers(lowest, highest + 1)
        chunk_start[pushed] = first - offset[pushed]

    def gather(
        self,
        episode: np.ndarray,
        chunk_start: np.ndarray,
        offset: np.ndarray,
        goal_frame: np.ndarray,
        goal_episode: np.ndarray,
        window: int,
    ) -> Batch:
        """The batch for explicit (episode, chunk start, offset, goal frame, goal episode)."""
        first = chunk_start + offset
        steps = np.arange(window + 1)
        frame_index = (episode * self.frames_per_episode + first)[:, None] + steps
        action_index = (episode * self._action_stride + first)[:, None] + steps[:-1]
        base = episode * self.frames_per_episode + chunk_start
        before = first[:, None] + np.arange(-self.history, 0)  # episode-relative indices
        history = self._actions[episode[:, None] * self._action_stride + np.maximum(before, 0)]
        history = np.where((before >= 0)[..., None], history, 0.0).astype(np.float32)
        return Batch(
            frames=self._frames[frame_index],
            actions=self._actions[action_index].astype(np.float32, copy=False),
            goal=self._frames[goal_episode * self.frames_per_episode + goal_frame],
            start=self._frames[base],
            episode=episode,
            goal_episode=goal_episode,
            chunk_start=chunk_start,
            offset=offset,
            history=history,
        )


class SiblingEpisodes:
    """The episodes that share a reset with another one, and draws of (episode, sibling)."""

    def __init__(self, reset_seeds: np.ndarray | None, episodes: int) -> None:
        seeds = np.arange(episodes) if reset_seeds is None else np.asarray(reset_seeds)
        _, group, size = np.unique(seeds, return_inverse=True, return_counts=True)
        self.order = np.argsort(group, kind="stable")  # the episodes, group by group
        self.group_start = np.concatenate([[0], np.cumsum(size)[:-1]])[group]
        self.group_size = size[group]
        self.rank = np.empty(episodes, np.int64)  # each episode's place in its group
        self.rank[self.order] = np.arange(episodes) - self.group_start[self.order]
        self.eligible = np.flatnonzero(self.group_size > 1)

    def draw(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``count`` episodes that have siblings, uniformly, and one other member of each's
        group, uniformly."""
        own = self.eligible[rng.integers(0, self.eligible.size, size=count)]
        pick = rng.integers(0, self.group_size[own] - 1)  # one of the size - 1 others
        pick = pick + (pick >= self.rank[own])
        return own, self.order[self.group_start[own] + pick]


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

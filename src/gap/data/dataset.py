"""The in-memory form of a dataset: contiguous arrays ready for sub-trajectory sampling."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np


def fingerprint(name: str, frames: np.ndarray, actions: np.ndarray) -> str:
    """A cheap identity of episodes: their source's name, the shapes, the actions and the
    first frames."""
    digest = hashlib.sha1()
    digest.update(name.encode())
    digest.update(repr((frames.shape, actions.shape)).encode())
    digest.update(np.ascontiguousarray(actions).tobytes())
    digest.update(np.ascontiguousarray(frames[:, 0]).tobytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class Dataset:
    """Fixed-length random-policy episodes held as contiguous arrays.

    Episode ``e`` has ``steps + 1`` frames ``frames[e, 0..steps]`` and ``steps`` actions
    ``actions[e, 0..steps-1]``; action ``t`` takes frame ``t`` to frame ``t + 1``.
    Goals are not stored: they are relabelled from later frames at training time.
    """

    env_id: str
    frames: np.ndarray  # (episodes, steps + 1, 64, 64, 3) uint8
    actions: np.ndarray  # (episodes, steps, 4) float32 in [-1, 1]
    states: dict[str, np.ndarray] = field(default_factory=dict)  # each (episodes, steps + 1, ...)
    reset_seeds: np.ndarray | None = None  # (episodes,) int64: each episode's reset seed

    @property
    def num_episodes(self) -> int:
        return self.frames.shape[0]

    @property
    def steps(self) -> int:
        """Actions per episode (frames per episode is one more)."""
        return self.actions.shape[1]

    def split(self, held_out_fraction: float, seed: int = 0) -> tuple[Dataset, Dataset]:
        """Split by episode into (train, held_out); the held-out set gets at least one episode."""
        order = np.random.default_rng(seed).permutation(self.num_episodes)
        n_held = max(1, round(self.num_episodes * held_out_fraction))
        return self.subset(np.sort(order[n_held:])), self.subset(np.sort(order[:n_held]))

    def subset(self, episodes: np.ndarray) -> Dataset:
        """The dataset restricted to the given episode indices."""
        return Dataset(
            env_id=self.env_id,
            frames=np.ascontiguousarray(self.frames[episodes]),
            actions=np.ascontiguousarray(self.actions[episodes]),
            states={k: np.ascontiguousarray(v[episodes]) for k, v in self.states.items()},
            reset_seeds=None if self.reset_seeds is None else self.reset_seeds[episodes],
        )

"""Windows in which a block is pushed along a given direction, from the data's block positions.

A random policy pushes the blocks forward (+y) from the authors' reset far more often than
sideways or back: over 15 steps a block moves more than 0.1 in +y in 17 % of the quick
preset's windows, in +x in 10 % and in -y in 3 % (docs/models.md, "Push windows"). A push
window of direction d (one of +x, -x, +y, -y) is a window of the current length in which
some block's net displacement along d exceeds a threshold; `SubTrajectorySampler` draws a
fraction of its samples from these, the four directions equally often, so that the rare
pushes are seen as often as the common one.
"""

from __future__ import annotations

import numpy as np

from gap.errors import GapError

BLOCK_POSITIONS = "block_pos"  # the states key `gap collect blocks` stores, (E, F, blocks, 2)
DIRECTIONS = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))  # (axis, sign): +x, -x, +y, -y


class PushWindows:
    """The (episode, first frame) of every push window, per direction and window length."""

    def __init__(self, states: dict[str, np.ndarray], threshold: float) -> None:
        if BLOCK_POSITIONS not in states:
            raise GapError(
                f"push windows need the blocks' positions (states {BLOCK_POSITIONS!r}), which"
                " this dataset does not store: use them with data from `gap collect blocks`"
            )
        if threshold <= 0:
            raise GapError(f"push_threshold must be positive, got {threshold}")
        self.positions = np.asarray(states[BLOCK_POSITIONS], np.float32)
        self.threshold = threshold
        self._by_length: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def windows(self, length: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per direction, the (episodes, first frames) of the push windows of ``length``
        actions (computed once per length)."""
        if length not in self._by_length:
            moved = (
                self.positions[:, length:] - self.positions[:, : self.positions.shape[1] - length]
            )
            found = []
            for axis, sign in DIRECTIONS:
                pushed = (sign * moved[..., axis] > self.threshold).any(axis=-1)
                found.append(np.nonzero(pushed))
            self._by_length[length] = found
        return self._by_length[length]

    def draw(
        self, count: int, length: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``count`` push windows of ``length`` actions: a direction uniformly among those
        that have any, then one of its windows uniformly; None where no direction has one
        (a window too short for any block to move that far)."""
        found = [pair for pair in self.windows(length) if pair[0].size > 0]
        if not found:
            return None
        direction = rng.integers(0, len(found), size=count)
        episode = np.empty(count, np.int64)
        first = np.empty(count, np.int64)
        for index, (episodes, firsts) in enumerate(found):
            mine = np.flatnonzero(direction == index)
            pick = rng.integers(0, episodes.size, size=mine.size)
            episode[mine], first[mine] = episodes[pick], firsts[pick]
        return episode, first

"""What a random-policy dataset holds, from its stored true states: how far the hand moves
per step, how much of that step its own action explains, and (door scene) how often the
door turns and how far hindsight pairs differ in door angle (docs/envs.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gap.data.dataset import Dataset
from gap.errors import GapError

EPISODE_TURNS = (0.2, 0.5)  # rad: an episode "turns the door" by more than these
PAIR_DIFFERENCES = (0.2, 0.5, 1.0)  # rad: door difference of a (frame, chunk-end) pair


@dataclass(frozen=True)
class DataStatistics:
    env_id: str
    episodes: int
    hand_step_cm: float  # mean |x| and |y| displacement of the hand per step
    own_action_r2: tuple[float, float]  # R^2 of the step's x, y on its own action's x, y
    history_r2: tuple[float, float]  # ... on its own and the `history` previous actions
    # door scene only (empty elsewhere): threshold -> share of episodes / of pairs
    door_episodes: dict[float, float]
    door_pairs: dict[float, float]


def r_squared(inputs: np.ndarray, target: np.ndarray) -> float:
    """The R^2 of an ordinary least-squares fit of ``target`` (N,) on ``inputs`` (N, K)
    with an intercept."""
    design = np.c_[inputs, np.ones(len(target))]
    coefficients = np.linalg.lstsq(design, target, rcond=None)[0]
    return float(1.0 - (target - design @ coefficients).var() / target.var())


def data_statistics(dataset: Dataset, chunk_length: int = 30, history: int = 8) -> DataStatistics:
    """The statistics of ``dataset`` (it must store ``hand_pos``; ``door_angle`` for the
    door's). Pairs are every (frame, chunk-end frame) of every chunk start, as the hindsight
    relabelling draws them."""
    if "hand_pos" not in dataset.states:
        raise GapError("the dataset stores no hand positions (collect it with `gap collect`)")
    if dataset.steps <= history or dataset.steps + 1 < chunk_length:
        raise GapError(f"episodes of {dataset.steps} steps are too short for these statistics")
    hand = dataset.states["hand_pos"][..., :2].astype(np.float64)
    steps = np.diff(hand, axis=1)  # (E, T, 2)
    actions = dataset.actions[..., :2].astype(np.float64)
    own, lagged = [], []
    for axis in (0, 1):
        target = steps[:, history:, axis].reshape(-1)
        own.append(r_squared(actions[:, history:, axis].reshape(-1, 1), target))
        window = [actions[:, history - k : dataset.steps - k, axis] for k in range(history + 1)]
        lagged.append(r_squared(np.stack(window, -1).reshape(len(target), -1), target))
    door_episodes, door_pairs = {}, {}
    if "door_angle" in dataset.states:
        angle = dataset.states["door_angle"].astype(np.float64).reshape(dataset.num_episodes, -1)
        turned = np.abs(angle - angle[:, :1]).max(axis=1)
        door_episodes = {t: float((turned > t).mean()) for t in EPISODE_TURNS}
        ends = np.arange(chunk_length - 1, angle.shape[1])
        starts = ends - chunk_length + 1
        frames = starts[:, None] + np.arange(chunk_length)  # (chunks, chunk_length)
        difference = np.abs(angle[:, frames] - angle[:, ends][:, :, None])
        door_pairs = {t: float((difference > t).mean()) for t in PAIR_DIFFERENCES}
    return DataStatistics(
        env_id=dataset.env_id,
        episodes=dataset.num_episodes,
        hand_step_cm=float(np.abs(steps).mean() * 100),
        own_action_r2=(own[0], own[1]),
        history_r2=(lagged[0], lagged[1]),
        door_episodes=door_episodes,
        door_pairs=door_pairs,
    )


def statistics_table(rows: list[DataStatistics]) -> str:
    """A Markdown table of statistics, one row each."""
    header = (
        "| env | episodes | hand step / step | own-action R^2 (x / y) | with 8 previous |"
        " episodes: door > 0.2 / 0.5 rad | pairs: door diff > 0.2 / 0.5 / 1.0 rad |"
    )
    lines = [header, "|---|---|---|---|---|---|---|"]
    for row in rows:
        episodes = " / ".join(f"{100 * v:.1f} %" for v in row.door_episodes.values())
        pairs = " / ".join(f"{100 * v:.2f} %" for v in row.door_pairs.values())
        lines.append(
            f"| {row.env_id} | {row.episodes} | {row.hand_step_cm:.2f} cm |"
            f" {row.own_action_r2[0]:.3f} / {row.own_action_r2[1]:.3f} |"
            f" {row.history_r2[0]:.2f} / {row.history_r2[1]:.2f} | {episodes} | {pairs} |"
        )
    return "\n".join(lines) + "\n"

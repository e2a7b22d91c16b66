"""RIG's relabelling replay buffer: SB3's HER buffer with goals resampled from the prior."""

from __future__ import annotations

import numpy as np
from stable_baselines3 import HerReplayBuffer


class ImaginedGoalBuffer(HerReplayBuffer):
    """HerReplayBuffer ("future" strategy) whose relabelled goals are partly fresh samples
    of the VAE's N(0, I) prior, as in RIG.

    Of a sampled batch, ``rollout_goals`` keep their episode's goal; of the rest a share
    ``prior_goals / (1 - rollout_goals)`` get a prior sample, the others a latent the
    episode reached at or after that step. Rewards of relabelled samples are recomputed
    in latent space by the env's ``compute_reward``.
    """

    def __init__(self, *args, rollout_goals: float = 0.2, prior_goals: float = 0.5, **kwargs):
        super().__init__(*args, goal_selection_strategy="future", **kwargs)
        self.her_ratio = 1.0 - rollout_goals  # SB3 keeps the first (1 - her_ratio) real
        self.prior_share = prior_goals / self.her_ratio

    def _sample_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        goals = super()._sample_goals(batch_indices, env_indices).copy()
        imagined = np.random.random(len(goals)) < self.prior_share  # SB3 seeds np.random
        goals[imagined] = np.random.standard_normal((int(imagined.sum()), goals.shape[1]))
        return goals.astype(np.float32)

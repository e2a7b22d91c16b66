"""GAP (-Goal Cond): condition on the chunk's first frame s_0, decode s_0 - s_t."""

from __future__ import annotations

import torch

from gap.models.image_model import ImageModel


class GAPNoGoal(ImageModel):
    """The ablation without goal conditioning (residuals to the start, as in Nagabandi et al.).

    enc(s_t, s_0) -> z_t; dec(z_t) -> s_0 - s_t. Training's s_0 is the first frame of the
    30-frame chunk; at planning time pass the frame the episode (or the current plan) started
    from. The goal to plan toward is enc(s_g, s_0): the latent whose decoding is the residual
    s_0 - s_g, i.e. "the change from the start that the goal image shows". This stays inside
    the training distribution as long as the goal is reachable from s_0 within a chunk.
    Without a start image it falls back to s_0 = s_g (a zero residual, as GAP's goal latent).
    """

    name = "gap-no-goal"
    conditioning = "start"
    predicts = "start residual s_0 - s_t"
    residual_target = True

    def goal_latent(self, goal: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
        return self.encode(goal, goal, goal if start is None else start).mean

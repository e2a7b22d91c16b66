"""GAP: encode (s_t, s_g), decode the goal-state residual s_g - s_t."""

from __future__ import annotations

import torch

from gap.models.image_model import ImageModel, align


class GAP(ImageModel):
    """Goal-Aware Prediction (the paper's method).

    enc(s_t, s_g) -> z_t; dec(z_t) -> s_g - s_t in [-1, 1]. The goal to plan toward is
    enc(s_g, s_g), the latent of a zero residual.
    """

    name = "gap"
    conditioning = "goal"
    predicts = "goal residual s_g - s_t"
    residual_target = True

    def target(
        self, frames: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        return align(frames, goal) - frames

    def undo_target(
        self, decoded: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        return align(decoded, goal) - decoded

    def goal_latent(self, goal: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
        return self.encode(goal, goal, start).mean

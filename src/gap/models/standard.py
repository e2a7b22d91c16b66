"""Standard: a PlaNet-style latent dynamics model without reward; enc(s_t) decodes s_t."""

from __future__ import annotations

import torch

from gap.models.image_model import ImageModel


class Standard(ImageModel):
    """enc(s_t) (3 channels) -> z_t; dec(z_t) -> s_t (sigmoid). Goal latent: enc(s_g)."""

    name = "standard"
    conditioning = "none"
    predicts = "image s_t"

    def goal_latent(self, goal: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
        return self.encode(goal).mean

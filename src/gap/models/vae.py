"""The image VAE that the RIG baseline plans (or acts) in: enc(s_t) decodes s_t, no dynamics."""

from __future__ import annotations

import torch

from gap.models.image_model import ImageModel


class VAE(ImageModel):
    """enc(s_t) -> z_t; dec(z_t) -> s_t (sigmoid); no latent dynamics (horizon is always 0).

    RIG trains a goal-conditioned policy in this latent space with goals drawn from the
    prior (`sample_prior`); the goal latent of an image is enc(s_g). `step` raises.
    """

    name = "vae"
    conditioning = "none"
    predicts = "image s_t"
    has_dynamics = False

    def actions_needed(self, horizon: int) -> int:
        return 0

    def sample_prior(
        self,
        count: int,
        generator: torch.Generator | None = None,
        device: torch.device | None = None,
    ) -> torch.Tensor:
        """``count`` latents from the N(0, I) prior, (count, L)."""
        if device is None:
            device = next(self.parameters()).device
        return torch.randn((count, self.latent_dim), generator=generator, device=device)

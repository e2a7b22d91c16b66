"""RIG's latent space: VAE posterior means of frames, prior goals, and the latent reward."""

from __future__ import annotations

import numpy as np
import torch

from gap.models.base import images_to_tensor
from gap.models.vae import VAE


def latent_reward(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Minus the Euclidean distance between latents (..., L): RIG's reward."""
    return -np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1).astype(np.float32)


class LatentCoder:
    """Encodes uint8 frames (B, 64, 64, 3) to posterior means (B, L) in one batch, draws
    imagined goals from the VAE's N(0, I) prior, and decodes latents to frames."""

    def __init__(self, vae: VAE, device: torch.device | str = "cpu") -> None:
        self.vae = vae.eval().to(device)
        self.device = torch.device(device)
        self.latent_dim = vae.latent_dim

    @torch.inference_mode()
    def encode(self, frames: np.ndarray) -> np.ndarray:
        images = images_to_tensor(np.asarray(frames), self.device)
        return self.vae.encode(images).mean.float().cpu().numpy()

    @torch.inference_mode()
    def sample_prior(self, count: int, generator: torch.Generator) -> np.ndarray:
        return self.vae.sample_prior(count, generator, self.device).cpu().numpy()

    @torch.inference_mode()
    def decode(self, latents: np.ndarray) -> np.ndarray:
        """Latents (B, L) -> frames (B, 64, 64, 3) uint8."""
        z = torch.as_tensor(np.asarray(latents, np.float32), device=self.device)
        images = self.vae.decode(z).clamp(0, 1)
        return (images * 255).round().byte().permute(0, 2, 3, 1).cpu().numpy()

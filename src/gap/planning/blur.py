"""Gaussian blur of image batches, for the blurred pixel costs (``image-blur``).

A pixel distance to the goal image changes only where an object's current and goal
footprints overlap, so a block pushed halfway to its goal scores like one left in place, and
one pushed out of its start footprint the wrong way scores like half a success. Blurring
both images first spreads each object over a few pixels, so the distance falls smoothly as
the object nears its goal position (docs/history.md, "A blurred pixel cost").
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

BLUR_SIGMA = 2.0  # pixels of a 64x64 frame (the one width measured)


def gaussian_kernel(sigma: float, device: torch.device | str | None = None) -> torch.Tensor:
    """The normalised 1-D Gaussian of standard deviation ``sigma``, cut at 3 sigma."""
    if sigma <= 0:
        raise ValueError(f"the blur's sigma must be positive, got {sigma}")
    radius = max(1, math.ceil(3 * sigma))
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float32, device=device)
    kernel = torch.exp(-0.5 * (offsets / sigma) ** 2)
    return kernel / kernel.sum()


def gaussian_blur(images: torch.Tensor, sigma: float = BLUR_SIGMA) -> torch.Tensor:
    """Blur float images (N, C, H, W) channel by channel: a separable Gaussian with
    reflected edges, so a constant image stays constant."""
    kernel = gaussian_kernel(sigma, images.device).to(images.dtype)
    radius, channels = kernel.numel() // 2, images.shape[1]
    padded = F.pad(images, (radius, radius, radius, radius), mode="reflect")
    across = kernel.view(1, 1, 1, -1).expand(channels, 1, 1, -1)
    down = kernel.view(1, 1, -1, 1).expand(channels, 1, -1, 1)
    return F.conv2d(F.conv2d(padded, across, groups=channels), down, groups=channels)


def blurred_pixel_frame_cost(
    frames: np.ndarray, goals: np.ndarray, starts: np.ndarray, sigma: float = BLUR_SIGMA
) -> np.ndarray:
    """A `gap.planning.oracle.FrameCost`: the squared pixel distance (images in [0, 1]) of
    each final frame (B, N, 64, 64, 3) to its goal image (B, 64, 64, 3) after blurring both."""
    costs = np.empty(frames.shape[:2], np.float32)
    with torch.no_grad():
        for b in range(frames.shape[0]):  # one problem at a time bounds the memory
            pictures = np.concatenate([goals[b : b + 1], frames[b]])
            blurred = gaussian_blur(torch.from_numpy(pictures).permute(0, 3, 1, 2) / 255.0, sigma)
            costs[b] = (blurred[1:] - blurred[:1]).square().sum(dim=(1, 2, 3)).numpy()
    return costs

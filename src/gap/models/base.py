"""The interface every model exposes, so that planners and experiments never branch on a name.

Images enter every method as float tensors in [0, 1], shape (B, 3, 64, 64) (NCHW; any memory
format); `images_to_tensor` converts uint8 frames (..., 64, 64, 3) as stored in a dataset.
Latents are (B, L) float32 and actions (B, 4) in [-1, 1].

Three frames can matter to a model: the image being encoded, the goal image and the start
image (the first frame of the training chunk, or of the episode at planning time). Each
model says which one it conditions on (`conditioning`); the others are ignored, so a caller
always passes all it has.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from gap.errors import GapError
from gap.models.blocks import DiagonalGaussian, Dynamics
from gap.models.config import IMAGE_CHANNELS, IMAGE_SIZE, ModelConfig


@dataclass(frozen=True)
class LossOutput:
    """The scalar to minimise and its named terms (detached, for logging)."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor]


@dataclass(frozen=True)
class LossInputs:
    """One training batch of sub-trajectories, and how a loss reads it.

    frames (B, W + 1, 3, 64, 64) hold s_t..s_{t+W} with W = `actions_needed(horizon)`
    (float in [0, 1], or uint8: then only the frames the loss reads are converted), actions
    (B, W, A) hold a_t..a_{t+W-1}; goal and start are the chunk's last and first frames,
    (B, 3, 64, 64); ``history`` (B, K, A) holds the K actions before a_t (see `rollout`).
    The latent is a reparameterised sample drawn with ``generator`` (``sample=False``: the
    posterior mean, for noise-free comparisons); ``kl_scale`` multiplies the KL weight (the
    trainer's KL warm-up). ``every_offset`` (the authors' objective): frames and actions are
    whole chunks, and every start offset whose H steps fit in the chunk is a rollout (models
    with an image decoder only).
    """

    frames: torch.Tensor
    actions: torch.Tensor
    goal: torch.Tensor
    start: torch.Tensor
    horizon: int
    generator: torch.Generator | None = None
    sample: bool = True
    kl_scale: float = 1.0
    history: torch.Tensor | None = None
    every_offset: bool = False


def images_to_tensor(
    frames: np.ndarray | torch.Tensor, device: torch.device | str = "cpu", as_float: bool = True
) -> torch.Tensor:
    """uint8 frames (..., 64, 64, 3) -> float (..., 3, 64, 64) in [0, 1] on ``device``
    (``as_float=False``: still uint8, for `float_images` to convert only what is read).

    The result has channels-last strides (a permuted view of the stored layout), which is the
    fast layout for the convolutions on CPU and GPU alike.
    """
    tensor = torch.as_tensor(frames)
    expected = (IMAGE_SIZE, IMAGE_SIZE, IMAGE_CHANNELS)
    if tensor.dtype != torch.uint8 or tuple(tensor.shape[-3:]) != expected:
        raise GapError(
            f"expected uint8 frames of shape (..., {IMAGE_SIZE}, {IMAGE_SIZE}, {IMAGE_CHANNELS}),"
            f" got {tensor.dtype} {tuple(tensor.shape)}"
        )
    tensor = tensor.to(device, non_blocking=True)
    lead = tensor.dim() - 3  # the batch dimensions before (H, W, C)
    tensor = tensor.permute(*range(lead), lead + 2, lead, lead + 1)
    return float_images(tensor) if as_float else tensor


def float_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 images from `images_to_tensor` -> float in [0, 1]; float images pass through."""
    return images.float().div_(255.0) if images.dtype == torch.uint8 else images


def repeat_rows(image: torch.Tensor | None, times: int) -> torch.Tensor | None:
    """Each row of ``image`` (B, ...) repeated ``times`` times in place: (B * times, ...).

    Pairs per-sample conditioning images with the frames of that sample flattened to rows.
    """
    return None if image is None else image.repeat_interleave(times, dim=0)


class LatentModel(nn.Module):
    """Encoder + latent dynamics (+ decoder): the planner-facing interface.

    Subclasses set the class attributes and implement `loss`. A planner uses only
    `encode`, `goal_latent`, `step` / `rollout`, and where `has_decoder`, `decode` and
    `prediction_to_image`.
    """

    name: ClassVar[str]
    conditioning: ClassVar[str]  # "goal", "start" or "none": the second image the encoder sees
    predicts: ClassVar[str]  # what the decoder (or head) reconstructs, in words
    has_decoder: ClassVar[bool] = True
    has_dynamics: ClassVar[bool] = True

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.dynamics: Dynamics | None = None
        if self.has_dynamics:
            self.dynamics = Dynamics(
                config.latent_dim,
                config.action_dim,
                config.residual_dynamics,
                config.action_history,
                config.dynamics_init_scale,
                config.dynamics_init,
            )

    # ---- the interface --------------------------------------------------------------------

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    @property
    def in_channels(self) -> int:
        return 2 * IMAGE_CHANNELS if self.conditioning != "none" else IMAGE_CHANNELS

    def encode(
        self,
        image: torch.Tensor,
        goal: torch.Tensor | None = None,
        start: torch.Tensor | None = None,
    ) -> DiagonalGaussian:
        """q(z | image, conditioning image): a diagonal Gaussian over the latent, float32."""
        return self.encoder(self._encoder_input(image, goal, start))

    def posterior_means(
        self, frames: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        """The encoder's means of frames (B, S, 3, 64, 64) -> (B, S, L), every frame with its
        sample's conditioning images (B, 3, 64, 64)."""
        batch, steps = frames.shape[:2]
        posterior = self.encode(
            frames.flatten(0, 1), repeat_rows(goal, steps), repeat_rows(start, steps)
        )
        return posterior.mean.reshape(batch, steps, -1)

    def goal_latent(self, goal: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
        """The latent a planner drives toward, shape (B, L): the mean of enc(s_g [, c]), with
        the goal itself as a goal-conditioned model's conditioning image."""
        return self.encode(goal, goal, start).mean

    def step(
        self, z: torch.Tensor, action: torch.Tensor, history: torch.Tensor | None = None
    ) -> torch.Tensor:
        """One latent dynamics step on a batch: (B, L), (B, A) -> (B, L). ``history``
        (B, K, A): the K actions before ``action`` where the model takes them (None: zeros,
        the arm at rest)."""
        return self.rollout(z, action.unsqueeze(1), history)[:, 0]

    @property
    def rollout_cost(self):
        """The planning cost ``rollout_cost(z, actions, target, weighting="mean",
        history=None)`` -> (B,): see `Dynamics.rollout_cost`."""
        if self.dynamics is None:
            raise GapError(f"model {self.name!r} has no latent dynamics")
        return self.dynamics.rollout_cost

    def rollout(
        self, z: torch.Tensor, actions: torch.Tensor, history: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Step the dynamics along actions (B, H, A): latents z_{t+1..t+H}, shape (B, H, L).

        ``history`` (B, K, A) holds the K actions before ``actions`` for a model with
        ``action_history`` K > 0 (None: zeros, as at an episode's start); others ignore it.
        """
        if self.dynamics is None:
            raise GapError(f"model {self.name!r} has no latent dynamics")
        windows = self.dynamics.action_windows(actions, history)
        latents = []
        for h in range(actions.shape[1]):
            z = self.dynamics(z, windows[:, h])
            latents.append(z)
        if not latents:
            return z.new_zeros((z.shape[0], 0, z.shape[1]))
        return torch.stack(latents, dim=1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """The decoder's output for latents (B, L): what `predicts` says, (B, 3, 64, 64)."""
        if not self.has_decoder:
            raise GapError(f"model {self.name!r} has no image decoder")
        return self.decoder(z)

    def prediction_to_image(
        self,
        decoded: torch.Tensor,
        goal: torch.Tensor | None = None,
        start: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Turn a decoded prediction into an image estimate in [0, 1] (undoing a residual)."""
        return decoded.clamp(0.0, 1.0)

    def actions_needed(self, horizon: int) -> int:
        """Actions (and frames - 1) a training sample needs at prediction horizon ``horizon``."""
        return horizon

    def max_horizon(self, chunk_length: int) -> int:
        """The largest trainable horizon inside a chunk of ``chunk_length`` frames."""
        horizon = chunk_length - 1
        while horizon > 0 and self.actions_needed(horizon) > chunk_length - 1:
            horizon -= 1
        return horizon if self.has_dynamics else 0

    def loss(self, inputs: LossInputs) -> LossOutput:
        """Training loss on a batch of sub-trajectories (`LossInputs`)."""
        raise NotImplementedError

    # ---- helpers ---------------------------------------------------------------------------

    def _encoder_input(
        self, image: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        if self.conditioning == "none":
            return image
        condition = goal if self.conditioning == "goal" else start
        if condition is None:
            raise GapError(f"model {self.name!r} needs the {self.conditioning} image")
        if condition.shape[0] != image.shape[0]:
            condition = condition.expand(image.shape[0], *condition.shape[1:])
        return torch.cat([image, condition], dim=1)

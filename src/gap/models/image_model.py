"""The multi-step latent dynamics model with an image-space target, shared by GAP, its two
ablations, Standard and the VAE. Subclasses only say what the encoder conditions on and what
the decoder reconstructs.
"""

from __future__ import annotations

import torch

from gap.errors import GapError
from gap.models.base import LatentModel, LossInputs, LossOutput, float_images, repeat_rows
from gap.models.blocks import Decoder, Encoder
from gap.models.config import ModelConfig


class ImageModel(LatentModel):
    """enc(s_t [, c]) -> z_t; z_{t+h+1} = f(z_{t+h}, a_{t+h}); dec(z_{t+h}) -> target_{t+h}.

    Loss (per sample, averaged over the batch):
    ``mean_h SSE(dec(z_{t+h}), target_{t+h}) + beta * KL(q(z_t) || N(0, I))`` for
    h = 0..H, where z_t is a reparameterised sample and z_{t+h} its dynamics rollout.
    """

    # True where the target is the conditioning image minus the frame, a difference in [-1, 1]
    residual_target: bool = False

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.encoder = Encoder(self.in_channels, config.latent_dim, config.init_log_var)
        output = "linear" if self.residual_target else "sigmoid"  # residuals: the authors' code
        self.decoder = Decoder(config.latent_dim, output)

    def target(
        self, frames: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        """The decoder target for frames (B, S, 3, 64, 64): the frames, or for a residual
        model the conditioning image minus them; goal, start are (B, 3, 64, 64)."""
        return self._residual(frames, goal, start) if self.residual_target else frames

    def prediction_to_image(
        self,
        decoded: torch.Tensor,
        goal: torch.Tensor | None = None,
        start: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Decoded (B, [S,] 3, 64, 64) -> image estimate in [0, 1]; goal, start (B, 3, 64, 64).

        `target` is its own inverse: c - (c - s) = s for a residual from the conditioning image.
        """
        return self.target(decoded, goal, start).clamp(0.0, 1.0)

    def _residual(
        self, images: torch.Tensor, goal: torch.Tensor | None, start: torch.Tensor | None
    ) -> torch.Tensor:
        """The conditioning image minus ``images`` (B, [S,] 3, 64, 64)."""
        return align(images, goal if self.conditioning == "goal" else start) - images

    def predict(
        self,
        image: torch.Tensor,
        actions: torch.Tensor,
        goal: torch.Tensor | None = None,
        start: torch.Tensor | None = None,
        history: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Decoded predictions for h = 0..H from the mean latent: (B, H + 1, 3, 64, 64)."""
        z = self.encode(image, goal, start).mean
        latents = z.unsqueeze(1)
        if actions.shape[1] > 0:  # a model without dynamics (the VAE) predicts h = 0 only
            latents = torch.cat([latents, self.rollout(z, actions, history)], dim=1)
        batch, steps = latents.shape[:2]
        decoded = self.decode(latents.reshape(batch * steps, -1))
        return decoded.reshape(batch, steps, *decoded.shape[1:])

    def loss(self, inputs: LossInputs) -> LossOutput:
        horizon = inputs.horizon if self.has_dynamics else 0
        if inputs.every_offset:
            return self.every_offset_loss(inputs, horizon)
        frames, actions, goal, start = inputs.frames, inputs.actions, inputs.goal, inputs.start
        generator, batch = inputs.generator, frames.shape[0]
        steps = horizon + 1
        posterior = self.encode(float_images(frames[:, 0]), goal, start)
        z = posterior.rsample(generator) if inputs.sample else posterior.mean
        if horizon > 0:
            rolled = self.rollout(z, actions[:, :horizon], inputs.history)
            latents = torch.cat([z.unsqueeze(1), rolled], dim=1)
        else:
            latents = z.unsqueeze(1)
        weight = self.config.prediction_weight
        decoded_steps = steps if weight > 0 else 1
        decoded = self.decode(latents[:, :decoded_steps].reshape(batch * decoded_steps, -1))
        decoded = decoded.float().reshape(batch, decoded_steps, *decoded.shape[1:])
        targets = self.target(float_images(frames[:, :decoded_steps]), goal, start)
        sse = (decoded - targets).square().sum(dim=(2, 3, 4))
        kl = posterior.kl_to_standard_normal().mean()
        if weight == 1.0:
            image_loss = sse.mean()  # the paper's: the mean over h = 0..H
        else:
            image_loss = (sse[:, 0] + weight * sse[:, 1:].sum(1)).mean() / (1 + weight * horizon)
        total = image_loss + inputs.kl_scale * self.config.beta * kl
        terms = {"recon": sse[:, 0].mean().detach(), "kl": kl.detach()}
        if horizon > 0 and decoded_steps > 1:
            terms["pred"] = sse[:, 1:].mean().detach()
        if horizon > 0 and self.config.consistency_weight > 0:
            rolled, future = latents[:, 1:], frames[:, 1:steps]
            scored = self.config.consistency_steps
            if 0 < scored < horizon:
                index = random_steps(batch, horizon, scored, generator, rolled.device)
                rolled, future = take_steps(rolled, index), take_steps(future, index)
            consistency = self.consistency(rolled, float_images(future), goal, start)
            total = total + self.config.consistency_weight * consistency
            terms["consistency"] = consistency.detach()
        return LossOutput(total, terms)

    def every_offset_loss(self, inputs: LossInputs, horizon: int) -> LossOutput:
        """The authors' objective (train_gap.py L135-159), batched: frames (B, C, 3, 64, 64)
        and actions (B, C - 1, A) are whole chunks. Every frame is encoded with its sample's
        conditioning image; from each of the C - H start offsets a reparameterised sample is
        rolled H steps by the dynamics alone, and every rolled latent is decoded against its
        frame's target. Loss: the mean SSE over samples, offsets and h = 0..H, plus beta
        times the KL averaged over all C frames.
        """
        if self.config.action_history or self.config.consistency_weight:
            raise GapError(
                "every start offset trains the authors' objective alone: no action"
                " history and no consistency term"
            )
        frames, actions, goal, start = inputs.frames, inputs.actions, inputs.goal, inputs.start
        batch, length = frames.shape[:2]
        offsets = length - horizon
        images = float_images(frames)
        posterior = self.encode(
            images.flatten(0, 1), repeat_rows(goal, length), repeat_rows(start, length)
        )
        z = posterior.rsample(inputs.generator) if inputs.sample else posterior.mean
        starts = z.reshape(batch, length, -1)[:, :offsets].flatten(0, 1)
        latents = starts.unsqueeze(1)
        if horizon > 0:
            windows = actions.unfold(1, horizon, 1)[:, :offsets]  # (B, offsets, A, H)
            windows = windows.transpose(2, 3).flatten(0, 1)  # (B offsets, H, A)
            latents = torch.cat([latents, self.rollout(starts, windows)], dim=1)
        decoded = self.decode(latents.flatten(0, 1)).float()
        decoded = decoded.reshape(batch, offsets * (horizon + 1), *decoded.shape[1:])
        index = (torch.arange(offsets)[:, None] + torch.arange(horizon + 1)).flatten()
        targets = self.target(images[:, index.to(images.device)], goal, start)
        sse = (decoded - targets).square().sum(dim=(2, 3, 4)).reshape(batch, offsets, -1)
        kl = posterior.kl_to_standard_normal().mean()
        total = sse.mean() + inputs.kl_scale * self.config.beta * kl
        terms = {"recon": sse[..., 0].mean().detach(), "kl": kl.detach()}
        if horizon > 0:
            terms["pred"] = sse[..., 1:].mean().detach()
        return LossOutput(total, terms)

    def consistency(
        self,
        rolled: torch.Tensor,
        frames: torch.Tensor,
        goal: torch.Tensor | None,
        start: torch.Tensor | None,
    ) -> torch.Tensor:
        """Latent consistency: mean over samples and steps of sum_d (z_h - sg(mu_h))^2.

        ``rolled`` (B, H, L) are rolled-out latents and ``frames`` (B, H, 3, 64, 64) the true
        frames they stand for; mu_h, the encoder's posterior mean of frame h (with the same
        conditioning image), has no gradient: a target that does not move toward the rollout,
        so the encoder cannot collapse to make the term small.
        """
        with torch.no_grad():
            target = self.posterior_means(frames, goal, start)
        return (rolled.float() - target).square().sum(-1).mean()


def random_steps(
    batch: int, steps: int, count: int, generator: torch.Generator | None, device
) -> torch.Tensor:
    """``count`` random steps of each of ``batch`` samples, without replacement: (B, count)."""
    order = torch.rand(batch, steps, generator=generator, device=device).argsort(dim=1)
    return order[:, :count]


def take_steps(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The steps ``index`` (B, count) of ``values`` (B, S, ...): (B, count, ...)."""
    rows = torch.arange(values.shape[0], device=values.device).unsqueeze(1)
    return values[rows, index]


def align(reference: torch.Tensor, image: torch.Tensor | None) -> torch.Tensor:
    """``image`` (B, 3, 64, 64) shaped to broadcast against ``reference`` (B, [S,] 3, 64, 64)."""
    if image is None:
        raise ValueError("a residual model needs its conditioning image here")
    while image.dim() < reference.dim():
        image = image.unsqueeze(1)
    return image

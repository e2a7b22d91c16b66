"""Inverse model: the latent is learned by predicting a_t from (z_t, z_{t+1}), not from images."""

from __future__ import annotations

import torch

from gap.errors import GapError
from gap.models.base import LatentModel, LossInputs, LossOutput, float_images
from gap.models.blocks import INVERSE_FC, Encoder, he_init, mlp
from gap.models.config import ModelConfig


class Inverse(LatentModel):
    """enc(s_t) -> z_t; head(z_t, z_{t+1}) -> a_t (MLP 128, 128, 4); z_{t+1} = f(z_t, a_t).

    Loss, for h = 0..H (H + 1 transitions, so H = 0 already trains the head and one dynamics
    step)::

        mean_h |head(z_{t+h}, z_{t+h+1}) - a_{t+h}|^2                (action prediction)
        + w_dyn * mean_h |f^(h+1)(sg(mu_t), a_{t:t+h+1}) - sg(mu_{t+h+1})|^2   (latent dynamics)
        + inverse_beta * KL(q(z | s) || N(0, I))

    with z sampled from q and mu its mean. Keeping the latent from collapsing: a latent-space
    dynamics loss alone is minimised by a constant encoder, so its gradient is stopped at the
    encoder (`sg`, as in ICM, Pathak et al. 2017): only the action loss and the KL shape the
    latent. The action loss sees *sampled* latents, and the KL pulls the posterior noise
    toward unit scale, so action information must stand above that noise: the KL fixes the
    latent's scale (an information bottleneck), which the planner's squared distance needs.
    The goal latent is enc(s_g).
    """

    name = "inverse"
    conditioning = "none"
    predicts = "action a_t from (z_t, z_{t+1}) (no image decoder)"
    has_decoder = False

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.encoder = Encoder(self.in_channels, config.latent_dim, config.init_log_var)
        self.inverse_head = mlp((2 * config.latent_dim, *INVERSE_FC, config.action_dim))
        he_init(self.inverse_head)

    def actions_needed(self, horizon: int) -> int:
        return horizon + 1

    def predict_action(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        """The inverse head: the action that takes z to z_next, (B, A)."""
        return self.inverse_head(torch.cat([z, z_next], dim=-1)).float()

    def loss(self, inputs: LossInputs) -> LossOutput:
        if inputs.every_offset:
            raise GapError("the inverse model trains on one start offset per sample")
        frames, actions, horizon = inputs.frames, inputs.actions, inputs.horizon
        batch = frames.shape[0]
        transitions = horizon + 1
        posterior = self.encode(float_images(frames[:, : transitions + 1]).flatten(0, 1))
        z = posterior.mean.reshape(batch, transitions + 1, -1)  # the action head sees means
        mean = posterior.mean.reshape(batch, transitions + 1, -1).detach()
        taken = actions[:, :transitions]
        predicted = self.predict_action(z[:, :-1], z[:, 1:])
        action_sse = (predicted - taken).square().sum(-1).mean()
        rolled = self.rollout(mean[:, 0], taken, inputs.history)
        dyn_sse = (rolled - mean[:, 1:]).square().sum(-1)
        kl = posterior.kl_to_standard_normal().mean()
        config = self.config
        total = action_sse + config.inverse_dynamics_weight * dyn_sse.mean()
        total = total + inputs.kl_scale * config.inverse_beta * kl
        spread = (mean - mean.mean(dim=(0, 1))).square().sum(-1).mean().clamp_min(1e-8)
        terms = {
            "action": action_sse.detach(),
            "latent_dyn": dyn_sse.mean().detach(),
            "latent_dyn_rel": (dyn_sse.mean() / spread).detach(),
            "kl": kl.detach(),
        }
        return LossOutput(total, terms)

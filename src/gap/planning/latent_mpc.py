"""Latent MPC: plan action sequences with CEM through a model's latent dynamics.

Works with every model through the common interface (`encode`, `goal_latent`, `step`, and
for predictions `decode` / `prediction_to_image`), so it never branches on a model's name.
The cost of a candidate is the mean over steps and latent dimensions of
``(z_{t+h} - z_g)^2`` (the authors' code; the same ranking as the paper's sum).
"""

from __future__ import annotations

import numpy as np
import torch

from gap.models.base import LatentModel, images_to_tensor
from gap.planning.cem import CEMConfig, cem


def latent_cost_fn(rollout_cost, z: torch.Tensor, z_goal: torch.Tensor, chunk_rows: int = 4096):
    """The planning cost over candidates (B, N, H, A) from latents z, z_goal (B, L).

    ``rollout_cost(z, actions, target)`` is a model's `rollout_cost`. Candidates are scored in
    chunks of ``chunk_rows`` so that a chunk's latents stay in cache, whatever B and N are.
    """
    batch, latent = z.shape

    def cost(actions: torch.Tensor) -> torch.Tensor:
        _, samples, horizon, action_dim = actions.shape
        flat = actions.reshape(-1, horizon, action_dim)
        starts = z[:, None].expand(batch, samples, latent).reshape(-1, latent)
        targets = z_goal[:, None].expand(batch, samples, latent).reshape(-1, latent)
        total = torch.empty(flat.shape[0], device=z.device, dtype=z.dtype)
        for first in range(0, flat.shape[0], chunk_rows):
            rows = slice(first, first + chunk_rows)
            total[rows] = rollout_cost(starts[rows], flat[rows], targets[rows])
        return total.reshape(batch, samples)

    return cost


class LatentPlanner:
    """Plans B problems at once: one CEM call over the model's latent dynamics."""

    def __init__(self, model: LatentModel, config: CEMConfig, device: torch.device | str = "cpu"):
        if not model.has_dynamics:
            raise ValueError(f"model {model.name!r} has no latent dynamics to plan with")
        self.model = model.eval()
        self.config = config
        self.device = torch.device(device)

    @torch.no_grad()
    def latents(self, images: np.ndarray, goals: np.ndarray, starts: np.ndarray):
        """(z_t, z_g) for uint8 images, goals and episode-start images (B, 64, 64, 3)."""
        image, goal, start = (images_to_tensor(x, self.device) for x in (images, goals, starts))
        z = self.model.encode(image, goal, start).mean
        return z, self.model.goal_latent(goal, start)

    @torch.no_grad()
    def plan(self, envs, observations, starts: np.ndarray, generator: torch.Generator):
        """The best action sequence (B, H, 4) per environment, and its predicted cost."""
        images = np.stack([o["observation"] for o in observations])
        goals = np.stack([o["desired_goal"] for o in observations])
        z, z_goal = self.latents(images, goals, starts)
        cost = latent_cost_fn(self.model.rollout_cost, z, z_goal)
        low = torch.full((4,), -1.0, device=self.device)
        result = cem(cost, low, -low, self.config, batch=z.shape[0], generator=generator)
        return result.actions.cpu().numpy(), result.cost.cpu().numpy()

    @torch.no_grad()
    def predict_images(self, observation, start: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The model's predicted frames (H, 64, 64, 3) uint8 along a plan from one state.

        Decoders that predict a residual are turned back into images with the goal (and
        start) image; a model without a decoder returns an empty array.
        """
        if not self.model.has_decoder:
            return np.zeros((0, 64, 64, 3), np.uint8)
        image, goal, first = (
            images_to_tensor(x[None], self.device)
            for x in (observation["observation"], observation["desired_goal"], start)
        )
        z = self.model.encode(image, goal, first).mean
        actions_t = torch.as_tensor(actions[None], dtype=torch.float32, device=self.device)
        latents = self.model.rollout(z, actions_t)[0]
        decoded = self.model.decode(latents)
        pictures = self.model.prediction_to_image(
            decoded, goal.expand_as(decoded), first.expand_as(decoded)
        )
        return (pictures.clamp(0, 1) * 255).round().byte().permute(0, 2, 3, 1).cpu().numpy()

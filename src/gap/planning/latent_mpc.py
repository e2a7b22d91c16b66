"""Latent MPC: plan action sequences with CEM through a model's latent dynamics.

Works with every model through the common interface (`encode`, `goal_latent`, `step`, and
for predictions `decode` / `prediction_to_image`), so it never branches on a model's name.
The cost of a candidate is the mean over steps and latent dimensions of
``(z_{t+h} - z_g)^2`` (the authors' code; the same ranking as the paper's sum).

Planning precision: ``fp32`` (the default) rolls the dynamics out in float32; ``bf16`` rolls
out a bfloat16 copy of the dynamics network, compiled with ``torch.compile`` (weights frozen,
so most layers run matmul, bias and ReLU as one oneDNN call), and returns float32 costs. On
a CPU with AMX it plans about 3x faster; the README's benchmark section measures its effect
on success rates.
"""

from __future__ import annotations

import copy
import os
import shutil

import numpy as np
import torch

from gap.errors import GapError
from gap.models.base import LatentModel, images_to_tensor
from gap.planning.cem import CEMConfig, cem

PRECISIONS = ("fp32", "bf16")


def latent_cost_fn(
    rollout_cost,
    z: torch.Tensor,
    z_goal: torch.Tensor,
    chunk_rows: int = 4096,
    pad_chunks: bool = False,
):
    """The planning cost over candidates (B, N, H, A) from latents z, z_goal (B, L).

    ``rollout_cost(z, actions, target)`` is a model's `rollout_cost`. Candidates are scored in
    chunks of ``chunk_rows`` so that a chunk's latents stay in cache, whatever B and N are.
    With ``pad_chunks`` every chunk has the same number of rows (the last one is padded), so a
    compiled ``rollout_cost`` sees one shape.
    """
    batch = z.shape[0]

    def cost(actions: torch.Tensor) -> torch.Tensor:
        _, samples, horizon, action_dim = actions.shape
        flat = actions.reshape(-1, horizon, action_dim)
        count = flat.shape[0]
        chunk = min(chunk_rows, count)
        total = torch.empty(count, device=z.device, dtype=z.dtype)
        for first in range(0, count, chunk):
            size = min(chunk, count - first)
            rows = torch.arange(first, first + chunk, device=z.device).clamp_(max=count - 1)
            if not pad_chunks:
                rows = rows[:size]
            problem = rows // samples  # each chunk gathers only its own rows' latents
            costs = rollout_cost(z[problem], flat[rows], z_goal[problem])
            total[first : first + size] = costs[:size]
        return total.reshape(batch, samples)

    return cost


def planning_rollout_cost(model: LatentModel, precision: str = "fp32"):
    """The model's `rollout_cost` at a planning precision (see the module's docstring)."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown planning precision {precision!r}; use one of {PRECISIONS}")
    if precision == "fp32":
        return model.rollout_cost
    if model.dynamics is None:
        return model.rollout_cost  # raises the model's own error when called
    on_cpu = next(model.dynamics.parameters()).device.type == "cpu"
    if on_cpu and not any(shutil.which(c) for c in (os.environ.get("CXX", "g++"), "clang++")):
        raise GapError(
            "bf16 planning compiles the dynamics with torch.compile, which needs a C++ "
            "compiler (g++ or clang++) on PATH; install one or plan in fp32"
        )
    dynamics = copy.deepcopy(model.dynamics).eval().to(torch.bfloat16)
    for parameter in dynamics.parameters():
        parameter.requires_grad_(False)
    compiled = torch.compile(dynamics.rollout_cost, dynamic=False)

    def rollout_cost(z: torch.Tensor, actions: torch.Tensor, target: torch.Tensor):
        # Freezing folds the weights into the graph: the oneDNN linear+ReLU fusion needs it.
        with torch._inductor.config.patch(freezing=True), torch.no_grad():
            cost = compiled(z.bfloat16(), actions.bfloat16(), target.bfloat16())
        return cost.float()

    return rollout_cost


class LatentPlanner:
    """Plans B problems at once: one CEM call over the model's latent dynamics."""

    def __init__(
        self,
        model: LatentModel,
        config: CEMConfig,
        device: torch.device | str = "cpu",
        precision: str = "fp32",
    ):
        if not model.has_dynamics:
            raise ValueError(f"model {model.name!r} has no latent dynamics to plan with")
        self.model = model.eval()
        self.config = config
        self.device = torch.device(device)
        self.precision = precision
        self.rollout_cost = planning_rollout_cost(self.model, precision)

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
        cost = latent_cost_fn(self.rollout_cost, z, z_goal, pad_chunks=self.precision != "fp32")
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

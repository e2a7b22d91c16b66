"""Latent MPC: plan action sequences with CEM through a model's latent dynamics.

Works with every model through the common interface (`encode`, `goal_latent`, `step`, and
for predictions `decode` / `prediction_to_image`), so it never branches on a model's name.
The cost of a candidate (``cost="latent"``, the paper's) is the mean over steps and latent
dimensions of ``(z_{t+h} - z_g)^2`` (the authors' code; the same ranking as the paper's
sum). Documented alternatives (see `COSTS`): ``latent-final``, the last step's latent
distance only; ``latent-ramp``, step h of H weighted by h; ``image-final``, the pixel
distance of the decoded last frame to the goal image (models with a decoder); and
``image-blur``, the same with both images blurred (`gap.planning.blur`).

Planning precision: ``fp32`` (the default) rolls the dynamics out in float32; ``bf16`` rolls
out a bfloat16 copy of the dynamics network, compiled with ``torch.compile`` (weights frozen,
so most layers run matmul, bias and ReLU as one oneDNN call), and returns float32 costs. On
a CPU with AMX it plans about 3x faster; docs/benchmarks.md measures its effect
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
from gap.planning.blur import BLUR_SIGMA, gaussian_blur
from gap.planning.cem import CEMConfig, cem

PRECISIONS = ("fp32", "bf16")
# The planning costs (see the module's docstring): each latent cost's step weighting
# (gap.models.blocks.step_weights), and each image cost's blur sigma (None: no blur).
LATENT_WEIGHTINGS = {"latent": "mean", "latent-final": "final", "latent-ramp": "ramp"}
IMAGE_COSTS = {"image-final": None, "image-blur": BLUR_SIGMA}
COSTS = (*LATENT_WEIGHTINGS, *IMAGE_COSTS)


def _chunked_cost(row_cost, z: torch.Tensor, chunk_rows: int, pad_chunks: bool, dtype):
    """A cost over candidates (B, N, H, A) from ``row_cost(problem, actions)``: the costs
    (R,) of flattened candidates (R, H, A) of the problems ``problem`` (R,), scored
    ``chunk_rows`` at a time so that a chunk's latents stay in cache, whatever B and N are.
    With ``pad_chunks`` every chunk has the same number of rows (the last one is padded), so
    a compiled cost sees one shape."""
    batch = z.shape[0]

    def cost(actions: torch.Tensor) -> torch.Tensor:
        _, samples, horizon, action_dim = actions.shape
        flat = actions.reshape(-1, horizon, action_dim)
        count = flat.shape[0]
        chunk = min(chunk_rows, count)
        total = torch.empty(count, device=z.device, dtype=dtype)
        for first in range(0, count, chunk):
            size = min(chunk, count - first)
            rows = torch.arange(first, first + chunk, device=z.device).clamp_(max=count - 1)
            if not pad_chunks:
                rows = rows[:size]
            total[first : first + size] = row_cost(rows // samples, flat[rows])[:size]
        return total.reshape(batch, samples)

    return cost


def latent_cost_fn(
    rollout_cost,
    z: torch.Tensor,
    z_goal: torch.Tensor,
    chunk_rows: int = 4096,
    pad_chunks: bool = False,
    history: torch.Tensor | None = None,
):
    """The planning cost over candidates (B, N, H, A) from latents z, z_goal (B, L) and,
    for a model that takes them, the actions executed before, ``history`` (B, K, A).
    ``rollout_cost(z, actions, target, history=...)`` is a model's `rollout_cost`; for
    ``chunk_rows`` and ``pad_chunks`` see `_chunked_cost`."""

    def row_cost(problem: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        past = None if history is None else history[problem]
        return rollout_cost(z[problem], actions, z_goal[problem], history=past)

    return _chunked_cost(row_cost, z, chunk_rows, pad_chunks, z.dtype)


def image_cost_fn(
    model: LatentModel,
    z: torch.Tensor,
    goal: torch.Tensor,
    start: torch.Tensor,
    chunk_rows: int = 512,
    history: torch.Tensor | None = None,
    blur: float | None = None,
):
    """The ``image-final`` cost over candidates (B, N, H, A): the mean squared distance of
    the predicted last frame (decoded, turned back into an image) to the goal image; with
    ``blur`` (a sigma in pixels, the ``image-blur`` cost) the distance of the two after a
    Gaussian blur of both.

    For GAP this is the norm of the predicted goal residual. ``z`` (B, L) are the current
    latents, ``goal`` and ``start`` (B, 3, 64, 64) the images the predictions are undone with.
    """

    def row_cost(problem: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        past = None if history is None else history[problem]
        final = model.rollout(z[problem], actions, past)[:, -1]
        return image_costs(model, final, goal[problem], start[problem], blur)

    return _chunked_cost(row_cost, z, chunk_rows, False, torch.float32)


def image_costs(
    model: LatentModel,
    latents: torch.Tensor,
    goal: torch.Tensor,
    start: torch.Tensor,
    blur: float | None = None,
) -> torch.Tensor:
    """The ``image-final`` (``blur`` None) or ``image-blur`` cost of latents (R, L): the mean
    squared distance of each decoded frame to its goal image (R, 3, 64, 64), float32 (R,)."""
    image = model.prediction_to_image(model.decode(latents), goal, start)
    difference = image.float() - goal
    if blur is not None:  # the blur is linear: blurring the difference blurs both
        difference = gaussian_blur(difference, blur)
    return difference.square().mean(dim=(1, 2, 3))


def planning_rollout_cost(model: LatentModel, precision: str = "fp32", weighting: str = "mean"):
    """The model's `rollout_cost` at a planning precision (see the module's docstring), its
    steps weighted by ``weighting`` (gap.models.blocks.step_weights)."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown planning precision {precision!r}; use one of {PRECISIONS}")
    if precision == "fp32" or model.dynamics is None:  # no dynamics: the model's own error

        def exact(z, actions, target, history=None):
            return model.rollout_cost(z, actions, target, weighting, history)

        return exact
    on_cpu = next(model.dynamics.parameters()).device.type == "cpu"
    if on_cpu and not any(shutil.which(c) for c in (os.environ.get("CXX", "g++"), "clang++")):
        raise GapError(
            "bf16 planning compiles the dynamics with torch.compile, which needs a C++ "
            "compiler (g++ or clang++) on PATH; install one or plan in fp32"
        )
    dynamics = copy.deepcopy(model.dynamics).eval().to(torch.bfloat16)
    for parameter in dynamics.parameters():
        parameter.requires_grad_(False)

    def rolled(z, actions, target, history=None):
        return dynamics.rollout_cost(z, actions, target, weighting, history)

    compiled = torch.compile(rolled, dynamic=False)

    def rollout_cost(z: torch.Tensor, actions: torch.Tensor, target: torch.Tensor, history=None):
        inputs = [z.bfloat16(), actions.bfloat16(), target.bfloat16()]
        if dynamics.history:  # one compiled graph: missing history is passed as zeros
            if history is None:
                history = actions.new_zeros(actions.shape[0], dynamics.history, actions.shape[2])
            inputs.append(history.bfloat16())
        # Freezing folds the weights into the graph: the oneDNN linear+ReLU fusion needs it.
        with torch._inductor.config.patch(freezing=True), torch.no_grad():
            cost = compiled(*inputs)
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
        cost: str = "latent",
    ):
        if not model.has_dynamics:
            raise ValueError(f"model {model.name!r} has no latent dynamics to plan with")
        if cost not in COSTS:
            raise GapError(f"unknown planning cost {cost!r}; choose one of {', '.join(COSTS)}")
        if cost in IMAGE_COSTS and not model.has_decoder:
            raise GapError(f"the {cost} cost needs a decoder, which {model.name!r} lacks")
        self.model = model.eval()
        if cost in IMAGE_COSTS:  # decodes: 1.5x faster on a CPU
            self.model.to(memory_format=torch.channels_last)
        self.config = config
        self.device = torch.device(device)
        self.precision = precision
        self.cost = cost
        weighting = LATENT_WEIGHTINGS.get(cost, "mean")
        self.rollout_cost = planning_rollout_cost(self.model, precision, weighting)

    @torch.no_grad()
    def latents(self, images: np.ndarray, goals: np.ndarray, starts: np.ndarray):
        """(z_t, z_g) for uint8 images, goals and episode-start images (B, 64, 64, 3)."""
        image, goal, start = (images_to_tensor(x, self.device) for x in (images, goals, starts))
        z = self.model.encode(image, goal, start).mean
        return z, self.model.goal_latent(goal, start)

    @torch.no_grad()
    def cost_function(
        self,
        images: np.ndarray,
        goals: np.ndarray,
        starts: np.ndarray,
        history: np.ndarray | None = None,
    ):
        """What CEM minimises: the planning cost over candidates (B, N, H, A), from the
        current images, goals and episode-start images (B, 64, 64, 3) uint8, and the actions
        executed before (B, K, 4) for a model with an action history (None: at rest)."""
        z, z_goal = self.latents(images, goals, starts)
        past = self._history(history)
        if self.cost in IMAGE_COSTS:
            goal, start = (images_to_tensor(x, self.device) for x in (goals, starts))
            blur = IMAGE_COSTS[self.cost]
            return image_cost_fn(self.model, z, goal, start, history=past, blur=blur)
        return latent_cost_fn(
            self.rollout_cost, z, z_goal, pad_chunks=self.precision != "fp32", history=past
        )

    def _history(self, history: np.ndarray | None) -> torch.Tensor | None:
        """The last K executed actions as a tensor (only for a model that takes them)."""
        length = self.model.config.action_history
        if history is None or length == 0:
            return None
        past = torch.as_tensor(history, dtype=torch.float32, device=self.device)
        if past.shape[1] < length:  # before the episode: zeros, the arm at rest
            padding = past.new_zeros(past.shape[0], length - past.shape[1], past.shape[2])
            past = torch.cat([padding, past], dim=1)
        return past[:, past.shape[1] - length :]

    @torch.no_grad()
    def plan(
        self,
        envs,
        observations,
        starts: np.ndarray,
        generator: torch.Generator,
        history: np.ndarray | None = None,
    ):
        """The best action sequence (B, H, 4) per environment, and its predicted cost;
        ``history`` (B, T, 4): the actions each episode has executed so far."""
        images = np.stack([o["observation"] for o in observations])
        goals = np.stack([o["desired_goal"] for o in observations])
        cost = self.cost_function(images, goals, starts, history)
        low = torch.full((4,), -1.0, device=self.device)
        result = cem(cost, low, -low, self.config, batch=len(images), generator=generator)
        return result.actions.cpu().numpy(), result.cost.cpu().numpy()

    @torch.no_grad()
    def predict_images(
        self, observation, start: np.ndarray, actions: np.ndarray, history: np.ndarray | None = None
    ) -> np.ndarray:
        """The model's predicted frames (H, 64, 64, 3) uint8 along a plan from one state
        (``history`` (T, 4): the actions executed before it).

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
        past = None if history is None else self._history(history[None])
        latents = self.model.rollout(z, actions_t, past)[0]
        decoded = self.model.decode(latents)
        pictures = self.model.prediction_to_image(
            decoded, goal.expand_as(decoded), first.expand_as(decoded)
        )
        return (pictures.clamp(0, 1) * 255).round().byte().permute(0, 2, 3, 1).cpu().numpy()

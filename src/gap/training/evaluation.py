"""Held-out multi-step prediction error and the true-vs-predicted image grids.

The held-out batch is drawn once, with a fixed seed, from episodes that training never sees,
so every evaluation (and every model) is scored on the same sub-trajectories. Image models
are scored in image space: the prediction is turned back into a frame (GAP: s_g - residual)
and compared with the true frame s_{t+h}, so the numbers compare across models. The inverse
model has no image decoder: it is scored by its action error and its relative latent error.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import numpy as np
import torch

from gap.data.dataset import Dataset
from gap.models.base import LatentModel
from gap.models.diagnostics import LatentErrors, latent_rollout_errors, shuffled_action_errors
from gap.models.image_model import ImageModel
from gap.models.inverse import Inverse
from gap.training.batches import SubTrajectorySampler, TensorBatch, to_device

EVAL_SEED = 20200713  # fixed: the held-out batch must not depend on the training seed
REPORT_STEPS = (1, 5, 10, 15)
GRID_SAMPLES = 4
GRID_STEPS = 8
COLLAPSE_TOLERANCE = 0.01  # relative: image error vs the goal baseline, and the action gap


class HeldOutEvaluator:
    """Scores a model on a fixed batch of held-out sub-trajectories."""

    def __init__(
        self,
        held_out: Dataset,
        model: LatentModel,
        chunk_length: int,
        horizon: int,
        samples: int,
        device: torch.device,
        autocast: Callable[[], contextlib.AbstractContextManager],
    ) -> None:
        self.horizon = min(horizon, model.max_horizon(chunk_length))
        sampler = SubTrajectorySampler(held_out, chunk_length, model.config.action_history)
        window = model.actions_needed(self.horizon)
        batch = sampler.sample(samples, window, np.random.default_rng(EVAL_SEED))
        self.batch: TensorBatch = to_device(batch, device)
        self.autocast = autocast

    @torch.no_grad()
    def evaluate(self, model: LatentModel) -> dict[str, float]:
        with eval_mode(model), self.autocast():
            if isinstance(model, Inverse):
                return self._evaluate_inverse(model)
            assert isinstance(model, ImageModel)
            return self._evaluate_image(model)

    def _evaluate_image(self, model: ImageModel) -> dict[str, float]:
        b, errors = self.batch, []
        for chunk in _chunks(b.frames.shape[0], 32):
            decoded = model.predict(
                b.frames[chunk, 0],
                b.actions[chunk, : self.horizon],
                b.goal[chunk],
                b.start[chunk],
                b.history[chunk],
            ).float()
            images = model.prediction_to_image(decoded, b.goal[chunk], b.start[chunk])
            truth = b.frames[chunk, : self.horizon + 1]
            errors.append((images - truth).square().mean(dim=(2, 3, 4)))
        per_step = torch.cat(errors).mean(0).cpu()  # (H + 1,)
        metrics = {"heldout/image_mse_h0": float(per_step[0])}
        if self.horizon > 0:
            metrics["heldout/image_mse"] = float(per_step[1:].mean())
            # two trivial predictors over steps 1..H: copy s_t, or output the goal
            future = b.frames[:, 1 : self.horizon + 1]
            copy = (future - b.frames[:, :1]).square().mean()
            goal = (future - b.goal.unsqueeze(1)).square().mean()
            metrics["heldout/baseline_copy_mse"] = float(copy)
            metrics["heldout/baseline_goal_mse"] = float(goal)
            for h in REPORT_STEPS:
                if h <= self.horizon:
                    metrics[f"heldout/image_mse_h{h}"] = float(per_step[h])
            metrics.update(self._dynamics_probes(model))
        return metrics

    def _dynamics_probes(self, model: LatentModel) -> dict[str, float]:
        """Whether the rollout stays on the encoder's latents and uses its actions (over
        steps 1..H): the latent error against copying z_t (and at how many steps it is the
        smaller), and the error with shuffled actions against the true ones
        (`gap.models.diagnostics`)."""
        b = self.batch
        latent, action = [], []
        for chunk in _chunks(b.frames.shape[0], 32):
            args = (
                b.frames[chunk, : self.horizon + 1],
                b.actions[chunk, : self.horizon],
                b.goal[chunk],
                b.start[chunk],
                b.history[chunk],
            )
            latent.append(latent_rollout_errors(model, *args))
            action.append(shuffled_action_errors(model, *args))
        rollout = torch.stack([e.rollout for e in latent]).mean(0)
        copy = torch.stack([e.copy for e in latent]).mean(0)
        true = torch.stack([e.true for e in action]).mean(0)
        shuffled = torch.stack([e.shuffled for e in action]).mean(0)
        metrics = {
            "heldout/latent_mse": float(rollout.mean()),
            "heldout/latent_copy_mse": float(copy.mean()),
            "heldout/latent_steps_closer": float(LatentErrors(rollout, copy).steps_closer),
            f"heldout/shuffled_actions_{action[0].space}_mse": float(shuffled.mean()),
            "heldout/shuffled_actions_gap": float((shuffled.mean() - true.mean()) / true.mean()),
        }
        for h in REPORT_STEPS:
            if h <= self.horizon:
                metrics[f"heldout/latent_mse_h{h}"] = float(rollout[h - 1])
                metrics[f"heldout/latent_copy_mse_h{h}"] = float(copy[h - 1])
        return metrics

    def _evaluate_inverse(self, model: Inverse) -> dict[str, float]:
        b = self.batch
        transitions = self.horizon + 1
        frames, chunks = b.frames[:, : transitions + 1], _chunks(b.frames.shape[0], 32)
        mean = torch.cat([model.posterior_means(frames[chunk], None, None) for chunk in chunks])
        actions = b.actions[:, :transitions]
        predicted = model.predict_action(mean[:, :-1], mean[:, 1:])
        rolled = model.rollout(mean[:, 0], actions, b.history)
        spread = (mean - mean.mean(dim=(0, 1))).square().sum(-1).mean().clamp_min(1e-12)
        latent = (rolled - mean[:, 1:]).square().sum(-1).mean(0) / spread  # (H + 1,)
        metrics = {
            "heldout/action_mse": float((predicted - actions).square().mean()),
            "heldout/latent_rel": float(latent.mean()),
        }
        for h in REPORT_STEPS:
            if h <= transitions:
                metrics[f"heldout/latent_rel_h{h}"] = float(latent[h - 1])
        return metrics

    @torch.no_grad()
    def image_grid(self, model: LatentModel) -> torch.Tensor | None:
        """(3, H, W) in [0, 1]: per sample, rows of true and predicted frames over the horizon,
        plus true and predicted residuals (mapped from [-1, 1]) for residual models."""
        if not isinstance(model, ImageModel):
            return None
        b = self.batch
        n = min(GRID_SAMPLES, b.frames.shape[0])
        steps = min(self.horizon, GRID_STEPS - 1)
        with eval_mode(model), self.autocast():
            decoded = model.predict(
                b.frames[:n, 0], b.actions[:n, :steps], b.goal[:n], b.start[:n], b.history[:n]
            ).float()
        truth = b.frames[:n, : steps + 1]
        rows = [truth, model.prediction_to_image(decoded, b.goal[:n], b.start[:n])]
        if model.residual_target:
            target = model.target(truth, b.goal[:n], b.start[:n])
            rows += [(target + 1) / 2, ((decoded + 1) / 2).clamp(0, 1)]
        grid = torch.stack(rows, dim=1)  # (n, rows, steps + 1, 3, 64, 64)
        return _tile(grid.flatten(0, 1)).cpu()


def on_goal_plateau(metrics: dict[str, float]) -> bool:
    """Whether the held-out predictions are the goal image whatever the frame and the actions
    (a goal-conditioned model whose decoded residual is still zero: the goal-image plateau)."""
    goal, image = metrics.get("heldout/baseline_goal_mse"), metrics.get("heldout/image_mse")
    gap = metrics.get("heldout/shuffled_actions_gap")
    if goal is None or image is None or gap is None:
        return False
    return abs(image - goal) <= COLLAPSE_TOLERANCE * goal and abs(gap) <= COLLAPSE_TOLERANCE


def collapse_warning(metrics: dict[str, float], iteration: int, final: bool) -> str | None:
    """What to tell the user of a model on the goal-image plateau at ``iteration`` (None: it
    is not there). Early in a run that is expected: the quick preset's GAP leaves it at about
    3,000 iterations; only a run that ends there (``final``) will not plan."""
    if not on_goal_plateau(metrics):
        return None
    goal, image = metrics["heldout/baseline_goal_mse"], metrics["heldout/image_mse"]
    gap = metrics["heldout/shuffled_actions_gap"]
    seen = (
        f"the held-out predictions are the goal image (image MSE {image:.5f}, outputting the"
        f" goal {goal:.5f}) and ignore the actions (shuffled-action gap {gap:+.2%})"
    )
    if final:
        return (
            f"warning: at iteration {iteration}, the end of the run, {seen}: the model ended"
            " on the goal-image plateau and will not plan; train longer (docs/history.md)"
        )
    return (
        f"note: at iteration {iteration} {seen}: the model is still on the goal-image plateau,"
        " which the quick preset's models leave at about iteration 3,000; it will not plan"
        " only if it is still there at the end"
    )


@contextlib.contextmanager
def eval_mode(model: torch.nn.Module) -> Iterator[None]:
    """``model`` in eval mode inside, in its former mode after."""
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def _chunks(total: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, total)) for i in range(0, total, size)]


def _tile(images: torch.Tensor, pad: int = 2) -> torch.Tensor:
    """(rows, cols, 3, h, w) -> one (3, H, W) picture with white gaps."""
    rows, cols, channels, h, w = images.shape
    canvas = images.new_ones((channels, rows * (h + pad) - pad, cols * (w + pad) - pad))
    for r in range(rows):
        for c in range(cols):
            y, x = r * (h + pad), c * (w + pad)
            canvas[:, y : y + h, x : x + w] = images[r, c]
    return canvas

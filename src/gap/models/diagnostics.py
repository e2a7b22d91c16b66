"""Probes of a latent dynamics model that say whether a planner can use it.

Both take true sub-trajectories: frames (B, H + 1, 3, 64, 64) in [0, 1] holding s_t..s_{t+H},
actions (B, H, A) holding a_t..a_{t+H-1}, and the goal and start images (B, 3, 64, 64).
`latent_rollout_errors` asks whether the rolled-out z_{t+h} is where the encoder puts s_{t+h}
(against copying z_t, a dynamics that does nothing); `shuffled_action_errors` whether the
model uses its actions (one that ignores them scores the same with another sample's).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gap.models.base import LatentModel, repeat_rows


@dataclass(frozen=True)
class LatentErrors:
    """Per-step mean squared latent errors (per dimension), shape (H,) each."""

    rollout: torch.Tensor  # |z_{t+h} - mu(s_{t+h})|^2: the dynamics' rollout from mu(s_t)
    copy: torch.Tensor  # |mu(s_t) - mu(s_{t+h})|^2: a dynamics that stays put

    @property
    def steps_closer(self) -> int:
        """The steps at which the rollout is nearer the encoder's means than copying z_t."""
        return int((self.rollout < self.copy).sum())


@dataclass(frozen=True)
class ActionErrors:
    """Per-step prediction errors with the true and with shuffled actions, shape (H,) each.

    ``space`` says what is compared: "image" (predicted frames against the true frames, MSE
    per pixel) for models with a decoder, else "latent" (against the encoder's means).
    """

    true: torch.Tensor
    shuffled: torch.Tensor
    space: str

    @property
    def gap(self) -> float:
        """Relative increase of the mean error when the actions are shuffled (0: ignored)."""
        true = float(self.true.mean())
        return (float(self.shuffled.mean()) - true) / max(true, 1e-12)


@torch.no_grad()
def latent_rollout_errors(
    model: LatentModel, frames, actions, goal, start, history=None
) -> LatentErrors:
    """Rolled-out latents against the encoder's posterior means of the true frames;
    ``history`` (B, K, A): the actions before the window (see `LatentModel.rollout`)."""
    means = model.posterior_means(frames, goal, start).float()
    rolled = model.rollout(means[:, 0], actions, history).float()
    target = means[:, 1:]
    return LatentErrors(
        rollout=(rolled - target).square().mean(dim=(0, 2)).cpu(),
        copy=(means[:, :1] - target).square().mean(dim=(0, 2)).cpu(),
    )


def shuffle_actions(actions: torch.Tensor) -> torch.Tensor:
    """Each sample's action sequence replaced by the next sample's (no sample keeps its own)."""
    return torch.roll(actions, shifts=1, dims=0)


@torch.no_grad()
def shuffled_action_errors(
    model: LatentModel, frames, actions, goal, start, history=None
) -> ActionErrors:
    """Prediction errors over h = 1..H with the true actions and with `shuffle_actions`
    (the window's actions only: the ``history`` before it is the past, and stays)."""
    means = model.posterior_means(frames, goal, start).float()
    errors = []
    for sequence in (actions, shuffle_actions(actions)):
        rolled = model.rollout(means[:, 0], sequence, history)
        if model.has_decoder:
            batch, steps = rolled.shape[:2]
            decoded = model.decode(rolled.flatten(0, 1)).float()
            images = model.prediction_to_image(
                decoded, repeat_rows(goal, steps), repeat_rows(start, steps)
            ).reshape(batch, steps, *decoded.shape[1:])
            errors.append((images - frames[:, 1:]).square().mean(dim=(0, 2, 3, 4)).cpu())
        else:
            errors.append((rolled.float() - means[:, 1:]).square().mean(dim=(0, 2)).cpu())
    return ActionErrors(errors[0], errors[1], "image" if model.has_decoder else "latent")

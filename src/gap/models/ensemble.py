"""An ensemble of latent dynamics members whose disagreement marks where a model is unsure.

Beyond the paper. CEM exploits the learned dynamics: its chosen plans drive rollouts about
2.5 times farther from the encoder's latents than random plans do (docs/models.md, "The
goal-image plateau"). As in PETS and MOPO, K members trained from different inits and
bootstrap weights agree where the data cover a rollout and drift apart where they do not;
the planner can add the members' variance to its cost (`gap eval --disagreement`), or
plan through the members instead of the model's own dynamics (`gap eval --dynamics
ensemble`).

Members are trained after the model, on its frozen encoder (`gap ensemble`), and live in
the run directory as ``ensemble.pt``; the model's own dynamics and checkpoint are untouched.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from gap.errors import GapError
from gap.models.blocks import Dynamics, step_weights

ENSEMBLE_FILE = "ensemble.pt"


class DynamicsEnsemble(nn.Module):
    """K residual `Dynamics` members with the model's input layout (latent, action history),
    whatever the model's own dynamics predicts."""

    def __init__(self, members: int, latent_dim: int, action_dim: int, history: int) -> None:
        super().__init__()
        if members < 2:
            raise GapError(f"an ensemble needs at least 2 members to disagree, got {members}")
        self.shape = {
            "members": members,
            "latent_dim": latent_dim,
            "action_dim": action_dim,
            "history": history,
        }
        # Each starts as copying z_t (a zero output layer on a residual step), as the quick
        # preset's dynamics does; the members' hidden layers differ from the start.
        self.members = nn.ModuleList(
            Dynamics(latent_dim, action_dim, True, history, output_init_scale=0.0)
            for _ in range(members)
        )

    def rollouts(
        self, z: torch.Tensor, actions: torch.Tensor, history: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Every member stepped from z (R, L) along actions (R, H, A): (K, R, H, L)."""
        windows = self.members[0].action_windows(actions, history)
        paths = []
        for member in self.members:
            state, steps = z, []
            for h in range(actions.shape[1]):
                state = member(state, windows[:, h])
                steps.append(state)
            paths.append(torch.stack(steps, dim=1))
        return torch.stack(paths)

    def rollout_cost(
        self,
        z: torch.Tensor,
        actions: torch.Tensor,
        target: torch.Tensor,
        weighting: str = "mean",
        history: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The members' mean of their planning costs (`Dynamics.rollout_cost`): each member
        rolled out on its own, as PETS averages a plan's cost over its particles, (R,)."""
        costs = [m.rollout_cost(z, actions, target, weighting, history) for m in self.members]
        return torch.stack(costs).mean(dim=0)

    def disagreement(
        self,
        z: torch.Tensor,
        actions: torch.Tensor,
        weighting: str = "mean",
        history: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The members' variance along actions, in the latent cost's units: a weighted mean
        over steps (`step_weights`) of the mean over dimensions of the variance across
        members of z_{t+h}, shape (R,).

        The same numbers as `rollouts`, faster: the members step together as batched
        matmuls, and the first layer's action part is applied to all H steps at once.
        """
        layers = [[m for m in member.net if isinstance(m, nn.Linear)] for member in self.members]
        depth = len(layers[0])
        weights = [torch.stack([member[i].weight.t() for member in layers]) for i in range(depth)]
        biases = [torch.stack([member[i].bias for member in layers])[:, None] for i in range(depth)]
        latent = z.shape[-1]
        rows, horizon, _ = actions.shape
        windows = self.members[0].action_windows(actions.to(z.dtype), history)
        flat = windows.reshape(1, rows * horizon, -1).expand(len(self.members), -1, -1)
        projected = torch.baddbmm(biases[0], flat, weights[0][:, latent:])
        projected = projected.reshape(len(self.members), rows, horizon, -1)
        states = z.expand(len(self.members), *z.shape)
        total = torch.zeros(rows, device=z.device, dtype=torch.float32)
        steps = step_weights(weighting, horizon)
        for h, weight in enumerate(steps):
            x = torch.baddbmm(projected[:, :, h], states, weights[0][:, :latent]).relu_()
            for i in range(1, depth):
                x = torch.baddbmm(biases[i], x, weights[i])
                if i < depth - 1:
                    x.relu_()
            states = states + x
            if weight:
                total += weight * member_variance(states)
        return total / sum(steps)


def member_variance(states: torch.Tensor) -> torch.Tensor:
    """The variance across members (dim 0) of states (K, R, L), averaged over dimensions:
    (R,) in float32 (written out: `Tensor.var` over a short leading dim is slow on CPU)."""
    centred = states - states.mean(dim=0)
    return centred.square_().mean(dim=(0, 2), dtype=torch.float32)


def save_ensemble(path: Path, ensemble: DynamicsEnsemble, info: dict[str, Any]) -> None:
    """Write the members and how they were trained (``info``) atomically to ``path``."""
    from gap.training.checkpoint import save_checkpoint

    payload = {"shape": ensemble.shape, "state": ensemble.state_dict(), "info": info}
    save_checkpoint(path, payload)


def load_ensemble(run: str | Path, device: torch.device | str = "cpu") -> DynamicsEnsemble:
    """The ensemble trained for a run directory (by `gap ensemble`), in eval mode."""
    file = Path(run) / ENSEMBLE_FILE
    if not file.is_file():
        raise GapError(f"no dynamics ensemble at {file}: train one with `gap ensemble --run {run}`")
    try:
        payload = torch.load(file, map_location=device, weights_only=True)
        ensemble = DynamicsEnsemble(**payload["shape"])
        ensemble.load_state_dict(payload["state"])
    except GapError:
        raise
    except Exception as error:  # a truncated or foreign file
        raise GapError(f"cannot read a dynamics ensemble from {file}: {error}") from error
    return ensemble.to(device).eval()

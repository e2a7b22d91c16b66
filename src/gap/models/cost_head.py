"""A cost head: a small network that predicts the blurred pixel cost from latents.

Beyond the paper. The ``image-blur`` planning cost (`gap.planning.blur`) decodes every
candidate's last latent into a frame, which makes planning about 19x slower than a latent
cost on the 2-core CPU. The head learns the same number, the log of the blurred pixel
distance of the decoded frame to the goal image, from the latent and the goal latent, so
the planner scores candidates at a latent cost's speed (`gap eval --cost image-blur-head`).

It is trained after the model, on its frozen encoder, dynamics and decoder (`gap cost-head`),
and lives in the run directory as ``cost_head.pt``; the model's checkpoint is untouched.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from gap.errors import GapError
from gap.models.blocks import mlp
from gap.planning.blur import BLUR_SIGMA

COST_HEAD_FILE = "cost_head.pt"
LOG_COST_FLOOR = 1e-5  # the head predicts log(cost + floor): a blurred cost is never 0


class CostHead(nn.Module):
    """MLP (z, z_goal) -> log(blurred pixel cost + floor), for the cost whose blur has
    standard deviation ``blur`` pixels."""

    def __init__(self, latent_dim: int, hidden: int = 256, blur: float = BLUR_SIGMA) -> None:
        super().__init__()
        self.shape = {"latent_dim": latent_dim, "hidden": hidden, "blur": blur}
        self.blur = blur
        self.net = mlp((2 * latent_dim, hidden, hidden, 1))

    def forward(self, z: torch.Tensor, z_goal: torch.Tensor) -> torch.Tensor:
        """The predicted log cost of latents z (R, L) toward goal latents z_goal (R, L): (R,)."""
        return self.net(torch.cat([z, z_goal], dim=-1)).squeeze(-1)


def log_cost(cost: torch.Tensor) -> torch.Tensor:
    """The head's regression target for a blurred pixel cost."""
    return torch.log(cost + LOG_COST_FLOOR)


def save_cost_head(path: Path, head: CostHead, info: dict[str, Any]) -> None:
    """Write the head and how it was trained (``info``) atomically to ``path``."""
    from gap.training.checkpoint import save_checkpoint

    save_checkpoint(path, {"shape": head.shape, "state": head.state_dict(), "info": info})


def load_cost_head(run: str | Path, device: torch.device | str = "cpu") -> CostHead:
    """The cost head trained for a run directory (by `gap cost-head`), in eval mode."""
    file = Path(run) / COST_HEAD_FILE
    if not file.is_file():
        raise GapError(f"no cost head at {file}: train one with `gap cost-head --run {run}`")
    try:
        payload = torch.load(file, map_location=device, weights_only=True)
        head = CostHead(**payload["shape"])
        head.load_state_dict(payload["state"])
    except Exception as error:  # a truncated or foreign file
        raise GapError(f"cannot read a cost head from {file}: {error}") from error
    return head.to(device).eval()

"""Model names -> classes, `build_model`, and `load_model` for trained run directories."""

from __future__ import annotations

from pathlib import Path

import torch

from gap.errors import GapError
from gap.models.base import LatentModel
from gap.models.config import ModelConfig
from gap.models.gap import GAP
from gap.models.gap_no_goal import GAPNoGoal
from gap.models.gap_no_residual import GAPNoResidual
from gap.models.inverse import Inverse
from gap.models.standard import Standard
from gap.models.vae import VAE
from gap.removed_options import refuse_weight_average
from gap.runs import CHECKPOINT

MODELS: dict[str, type[LatentModel]] = {
    cls.name: cls for cls in (GAP, GAPNoGoal, GAPNoResidual, Standard, Inverse, VAE)
}
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)


def build_model(name: str, config: ModelConfig | None = None) -> LatentModel:
    """A freshly initialised model by name (see `MODEL_NAMES`)."""
    try:
        cls = MODELS[name]
    except KeyError:
        raise GapError(f"unknown model {name!r}; choose one of: {', '.join(MODEL_NAMES)}") from None
    return cls(config or ModelConfig())


def load_model(path: str | Path, device: torch.device | str = "cpu") -> LatentModel:
    """A trained model in eval mode from a run directory (its checkpoint) or a checkpoint
    file; one whose model config holds a removed option's field, or that kept a weight
    average (the removed ``ema_decay``), is refused in one line."""
    path = Path(path)
    file = path / CHECKPOINT if path.is_dir() else path
    if not file.is_file():
        raise GapError(f"no checkpoint at {file}")
    try:
        payload = torch.load(file, map_location=device, weights_only=True)
        refuse_weight_average(payload, file)
        model = build_model(payload["model_name"], ModelConfig.from_dict(payload["model_config"]))
        model.load_state_dict(payload["model"])
    except GapError:
        raise
    except Exception as error:  # a truncated or foreign file
        raise GapError(f"cannot read a model checkpoint from {file}: {error}") from error
    return model.to(device).eval()

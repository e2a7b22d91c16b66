"""Latent dynamics models: GAP, its ablations and the baselines, behind one interface."""

from gap.models.base import LatentModel, LossInputs, images_to_tensor
from gap.models.config import ModelConfig
from gap.models.registry import MODEL_NAMES, MODELS, build_model, load_model

__all__ = [
    "MODELS",
    "MODEL_NAMES",
    "LatentModel",
    "LossInputs",
    "ModelConfig",
    "build_model",
    "images_to_tensor",
    "load_model",
]

"""Standard: a PlaNet-style latent dynamics model without reward; enc(s_t) decodes s_t."""

from __future__ import annotations

from gap.models.image_model import ImageModel


class Standard(ImageModel):
    """enc(s_t) (3 channels) -> z_t; dec(z_t) -> s_t (sigmoid). Goal latent: enc(s_g)."""

    name = "standard"
    conditioning = "none"
    predicts = "image s_t"

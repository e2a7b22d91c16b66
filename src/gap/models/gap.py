"""GAP: encode (s_t, s_g), decode the goal-state residual s_g - s_t."""

from __future__ import annotations

from gap.models.image_model import ImageModel


class GAP(ImageModel):
    """Goal-Aware Prediction (the paper's method).

    enc(s_t, s_g) -> z_t; dec(z_t) -> s_g - s_t in [-1, 1]. The goal to plan toward is
    enc(s_g, s_g), the latent of a zero residual.
    """

    name = "gap"
    conditioning = "goal"
    predicts = "goal residual s_g - s_t"
    residual_target = True

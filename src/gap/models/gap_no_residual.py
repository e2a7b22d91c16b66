"""GAP (-Residual): encode (s_t, s_g) like GAP, but decode s_t itself."""

from __future__ import annotations

from gap.models.image_model import ImageModel


class GAPNoResidual(ImageModel):
    """The ablation that keeps goal conditioning and drops the residual target.

    enc(s_t, s_g) -> z_t; dec(z_t) -> s_t (sigmoid). Goal to plan toward: enc(s_g, s_g).
    """

    name = "gap-no-residual"
    conditioning = "goal"
    predicts = "image s_t"

"""The one typed configuration that every model is built from."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from gap.errors import GapError
from gap.removed_options import MODEL_FIELDS, refuse_removed_fields

IMAGE_SIZE = 64  # the encoder and decoder shapes below are exact for 64x64 frames
IMAGE_CHANNELS = 3
DYNAMICS_INITS = ("he", "default")


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and loss weights shared by all models (the paper's appendix A, SPEC section 2).

    The conv stacks are fixed (they are the paper's); only the latent size, the loss weights
    and two documented options vary.

    ``beta`` weighs the KL term against the per-frame sum of squared pixel errors (images in
    [0, 1], residuals in [-1, 1]). ``loss = SSE + beta * KL`` is the negative ELBO of a
    Gaussian decoder with variance ``beta / 2``, times ``2 * variance``. The default 1e-3 and
    ``init_log_var`` were chosen by measurement (docs/models.md): at beta >= 0.01, or with
    the posterior starting at unit variance, training collapses to the mean target (KL -> 0).
    """

    latent_dim: int = 256
    action_dim: int = 4
    beta: float = 0.001
    # Initial posterior log-variance (the bias of the encoder's log-variance half): -6 is a
    # standard deviation of 0.05, so that the decoder can see the latent mean from the start.
    init_log_var: float = -6.0
    # Dynamics form: False = z_{t+1} = f(z_t, a_t) (the paper's), True = z_t + f(z_t, a_t).
    residual_dynamics: bool = False
    # Scale of the dynamics' He-initialised last layer (not in the paper; 1 = He init like
    # every layer, 0 = zero init): with residual dynamics a small scale starts rollouts near
    # copies of z_t instead of growing 2e4- to 5e5-fold in scale over 15 steps (docs/history.md,
    # "Zero-initialised dynamics over training seeds").
    dynamics_init_scale: float = 1.0
    # The dynamics' initialisation: "he" (He normal, as every other layer) or "default"
    # (PyTorch's own, the authors' model.py); the scale above applies to either.
    dynamics_init: str = "he"
    # Actions before a_t that the dynamics also sees (not in the paper; 0 = the paper's):
    # z_{t+1} = f(z_t, a_{t-K..t}). The hand lags its commands, so one frame and one action
    # leave most of the next motion unexplained (docs/models.md).
    action_history: int = 0
    # Latent consistency (not in the paper; 0 = the paper's objective): the weight of
    # mean_h sum_d (z_{t+h} - sg(mu(s_{t+h})))^2, which ties each rolled-out latent to the
    # encoder's posterior mean of the frame it stands for (a stop-gradient target, as in
    # SPR and TD-MPC2). Models with dynamics and an image decoder only.
    consistency_weight: float = 0.0
    # Steps of the rollout that the consistency term scores in each sample, drawn at random
    # without replacement (0 = all H). The term's target encodings are most of an iteration's
    # cost at H = 15; a random subset keeps the mean over steps unbiased at a fraction of it.
    consistency_steps: int = 0
    # Weight w of the decoded predictions h = 1..H against the reconstruction h = 0:
    # loss = (SSE_0 + w sum_h SSE_h) / (1 + w H). 1 = the paper's mean over h = 0..H; 0 decodes
    # only h = 0 and leaves the rollout to the consistency term (faster: one decoded frame).
    prediction_weight: float = 1.0
    # Inverse model only: weights of its three terms (action SSE + latent dynamics + KL).
    inverse_dynamics_weight: float = 1.0
    inverse_beta: float = 0.001

    def __post_init__(self) -> None:
        if not 0.0 <= self.dynamics_init_scale <= 1.0:
            raise GapError(f"dynamics_init_scale must be in [0, 1], got {self.dynamics_init_scale}")
        if self.dynamics_init not in DYNAMICS_INITS:
            raise GapError(
                f"dynamics_init must be one of {', '.join(DYNAMICS_INITS)},"
                f" got {self.dynamics_init!r}"
            )
        if self.action_history < 0:
            raise GapError(f"action_history must be non-negative, got {self.action_history}")
        if self.consistency_steps < 0:
            raise GapError(f"consistency_steps must be non-negative, got {self.consistency_steps}")
        if self.latent_dim < 1 or self.action_dim < 1:
            raise GapError("latent_dim and action_dim must be positive")
        weights = (self.beta, self.inverse_beta, self.inverse_dynamics_weight)
        weights += (self.consistency_weight, self.prediction_weight)
        if min(weights) < 0:
            raise GapError("loss weights must be non-negative")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelConfig:
        """The config a run folder or checkpoint stored (fields of removed options at their
        off values are dropped; `gap.removed_options`)."""
        values = refuse_removed_fields(values, MODEL_FIELDS, "model config")
        if "zero_init_dynamics" in values:  # run folders written before the scale existed
            values["dynamics_init_scale"] = 0.0 if values.pop("zero_init_dynamics") else 1.0
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise GapError(f"unknown model config fields: {', '.join(sorted(unknown))}")
        return cls(**values)

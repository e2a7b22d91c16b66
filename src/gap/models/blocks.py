"""The building blocks every model shares: conv encoder, deconv decoder, latent dynamics, MLP.

Shapes are the paper's (appendix A). The encoder maps (B, C, 64, 64) to a diagonal Gaussian
over a latent of size L; the decoder maps (B, L) to (B, 3, 64, 64); the dynamics map
(z_t, a_t) to z_{t+1}.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from gap.models.config import IMAGE_CHANNELS, IMAGE_SIZE

# (channels, kernel, stride); 3x3 convs are padded by 1, the 4x4 stride-2 convs are not.
ENCODER_CONVS: tuple[tuple[int, int, int], ...] = (
    (32, 4, 2),
    (32, 3, 1),
    (64, 4, 2),
    (64, 3, 1),
    (128, 4, 2),
    (128, 3, 1),
    (256, 4, 2),
    (256, 3, 1),
)
ENCODER_FC = 512
DECODER_FC: tuple[int, ...] = (128, 128, 128)
# (channels, kernel, stride), from a 1x1 map: 1 -> 5 -> 13 -> 30 -> 64.
DECODER_DECONVS: tuple[tuple[int, int, int], ...] = ((128, 5, 2), (64, 5, 2), (32, 6, 2), (3, 6, 2))
DYNAMICS_FC: tuple[int, ...] = (128, 128, 128)
INVERSE_FC: tuple[int, ...] = (128, 128)
LOG_VAR_RANGE = (-12.0, 8.0)  # keeps exp(log_var) finite in bf16 and fp32


@dataclass(frozen=True)
class DiagonalGaussian:
    """A batch of diagonal Gaussians over the latent, kept in float32."""

    mean: torch.Tensor  # (B, L)
    log_var: torch.Tensor  # (B, L)

    @property
    def std(self) -> torch.Tensor:
        return torch.exp(0.5 * self.log_var)

    def rsample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A reparameterised sample; ``generator`` makes it reproducible."""
        noise = torch.randn(
            self.mean.shape, generator=generator, device=self.mean.device, dtype=self.mean.dtype
        )
        return self.mean + self.std * noise

    def kl_to_standard_normal(self) -> torch.Tensor:
        """KL(q || N(0, I)) summed over latent dimensions: shape (B,)."""
        return 0.5 * (self.mean.square() + self.log_var.exp() - 1.0 - self.log_var).sum(-1)


def he_init(module: nn.Module) -> None:
    """He (Kaiming) normal weights for every conv and linear layer, zero biases.

    PyTorch's default init (uniform with a = sqrt(5)) loses about half the signal's variance
    per ReLU layer: through the encoder's ten layers the latent mean hardly depends on the
    image, the decoder learns to ignore its input and training collapses to the mean target
    (measured: KL -> 0 for every beta tried). He init keeps the variance through ReLU layers.
    """
    for layer in module.modules():
        if isinstance(layer, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            if isinstance(layer, nn.ConvTranspose2d):  # fan_in of a transposed conv
                fan_in = layer.in_channels * layer.kernel_size[0] * layer.kernel_size[1]
                stride = layer.stride[0] * layer.stride[1]
                nn.init.normal_(layer.weight, std=(2.0 * stride / fan_in) ** 0.5)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)


def mlp(sizes: tuple[int, ...]) -> nn.Sequential:
    """Fully connected layers of the given sizes, ReLU after every layer except the last."""
    layers: list[nn.Module] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(n_in, n_out), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


class Encoder(nn.Module):
    """Conv stack -> flatten (1024) -> FC 512 -> FC 2L, read as (mean, log-variance)."""

    def __init__(self, in_channels: int, latent_dim: int, init_log_var: float = 0.0) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_channels
        for out_channels, kernel, stride in ENCODER_CONVS:
            padding = 1 if kernel == 3 else 0
            layers += [nn.Conv2d(channels, out_channels, kernel, stride, padding), nn.ReLU()]
            channels = out_channels
        self.convs = nn.Sequential(*layers)
        flat = channels * _encoder_spatial(IMAGE_SIZE) ** 2
        self.fc = nn.Sequential(
            nn.Flatten(),
            nn.Linear(flat, ENCODER_FC),
            nn.ReLU(),
            nn.Linear(ENCODER_FC, 2 * latent_dim),
        )
        he_init(self)
        with torch.no_grad():
            self.fc[-1].bias[latent_dim:] = init_log_var

    def forward(self, x: torch.Tensor) -> DiagonalGaussian:
        stats = self.fc(self.convs(x)).float()
        mean, log_var = stats.chunk(2, dim=-1)
        return DiagonalGaussian(mean, log_var.clamp(*LOG_VAR_RANGE))


class Decoder(nn.Module):
    """FC 128, 128, 128 -> 1x1 map -> deconvs to (3, 64, 64), with the given last activation."""

    def __init__(self, latent_dim: int, output: str) -> None:
        super().__init__()
        if output not in ("sigmoid", "linear"):
            raise ValueError(f"unknown decoder output {output!r}")
        self.output = output
        self.fc = nn.Sequential(mlp((latent_dim, *DECODER_FC)), nn.ReLU())
        layers: list[nn.Module] = []
        channels = DECODER_FC[-1]
        for out_channels, kernel, stride in DECODER_DECONVS:
            layers += [nn.ConvTranspose2d(channels, out_channels, kernel, stride), nn.ReLU()]
            channels = out_channels
        self.deconvs = nn.Sequential(*layers[:-1])
        he_init(self)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z)
        x = self.deconvs(h.reshape(h.shape[0], h.shape[1], 1, 1))
        return torch.sigmoid(x) if self.output == "sigmoid" else x


class Dynamics(nn.Module):
    """Deterministic latent forward model: FC 128, 128, 128, L on concat(z_t, a_t).

    With ``history`` K > 0 (not in the paper) the input also holds the K previous actions,
    concat(z_t, a_{t-K}, ..., a_t): where the observed frame lags the commands (the Sawyer's
    hand trails its mocap target by several steps), the recent actions carry the motion that
    one frame cannot show. Missing history (the start of an episode, the arm at rest) is
    zeros.
    """

    def __init__(
        self,
        latent_dim: int,
        action_dim: int,
        residual: bool = False,
        history: int = 0,
        output_init_scale: float = 1.0,
        init: str = "he",
    ) -> None:
        super().__init__()
        self.residual = residual
        self.history = history
        self.net = mlp((latent_dim + action_dim * (history + 1), *DYNAMICS_FC, latent_dim))
        if init == "he":  # else PyTorch's default, the authors'
            he_init(self)
        with torch.no_grad():  # mlp ends in its output Linear, with no activation after it
            self.net[-1].weight.mul_(output_init_scale)
            self.net[-1].bias.mul_(output_init_scale)

    def action_windows(self, actions: torch.Tensor, history: torch.Tensor | None) -> torch.Tensor:
        """Per step h, the flattened actions a_{h-K..h}: (B, H, (K + 1) A) from actions
        (B, H, A) and the K actions before them, ``history`` (B, K, A) (None: zeros)."""
        if self.history == 0:
            return actions
        rows, steps, action_dim = actions.shape
        if steps == 0:
            return actions.new_zeros(rows, 0, action_dim * (self.history + 1))
        if history is None:
            history = actions.new_zeros(rows, self.history, action_dim)
        full = torch.cat([history.to(actions.dtype), actions], dim=1)  # (B, K + H, A)
        windows = full.unfold(1, self.history + 1, 1)  # (B, H, A, K + 1)
        return windows.transpose(2, 3).reshape(rows, steps, -1)

    def forward(self, z: torch.Tensor, window: torch.Tensor) -> torch.Tensor:
        """One step: z (B, L) and the action window (B, (K + 1) A), oldest action first."""
        out = self.net(torch.cat([z, window.to(z.dtype)], dim=-1)).to(z.dtype)
        return z + out if self.residual else out

    def rollout_cost(
        self,
        z: torch.Tensor,
        actions: torch.Tensor,
        target: torch.Tensor,
        weighting: str = "mean",
        history: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Weighted mean over steps (`step_weights`) and mean over dimensions of
        (z_{t+h} - target)^2 along actions (R, H, A): (R,) in float32 whatever the network's
        dtype. ``history``: see `action_windows`.

        The same numbers as stepping `forward` H times, faster: the first layer's action part
        is applied to all H steps in one matmul and the other layers run as fused
        multiply-adds with in-place ReLUs.
        """
        first, *rest = [m for m in self.net if isinstance(m, nn.Linear)]
        latent = z.shape[-1]
        weight_z = first.weight[:, :latent].t()
        rows, horizon, _ = actions.shape
        windows = self.action_windows(actions.to(z.dtype), history)
        projected = torch.addmm(
            first.bias, windows.reshape(rows * horizon, -1), first.weight[:, latent:].t()
        ).reshape(rows, horizon, -1)
        total = torch.zeros(rows, device=z.device, dtype=torch.float32)
        weights = step_weights(weighting, horizon)
        for h, weight in enumerate(weights):
            x = torch.addmm(projected[:, h], z, weight_z).relu_()
            for i, layer in enumerate(rest):
                x = torch.addmm(layer.bias, x, layer.weight.t())
                if i < len(rest) - 1:
                    x.relu_()
            z = z + x if self.residual else x
            if weight:  # an integer weight: 1 * distance is exactly distance
                total += weight * (z - target).square_().mean(dim=-1, dtype=torch.float32)
        return total / sum(weights)


# How a planning cost weighs the H predicted steps' latent distances to the goal: "mean"
# (the paper's), "final" (the last step only) and "ramp" (step h of H weighted by h, so the
# end of a plan counts most but every step still counts).
WEIGHTINGS = ("mean", "final", "ramp")


def step_weights(weighting: str, horizon: int) -> list[int]:
    """The relative weights of steps 1..H in a planning cost (it divides by their sum)."""
    if weighting == "mean":
        return [1] * horizon
    if weighting == "final":
        return [0] * (horizon - 1) + [1]
    if weighting == "ramp":
        return list(range(1, horizon + 1))
    raise ValueError(f"unknown step weighting {weighting!r}; use one of {WEIGHTINGS}")


def _encoder_spatial(size: int) -> int:
    for _, kernel, stride in ENCODER_CONVS:
        padding = 1 if kernel == 3 else 0
        size = (size + 2 * padding - kernel) // stride + 1
    return size


def decoder_spatial() -> int:
    """The decoder's output side length (64 for the paper's deconvs)."""
    size = 1
    for _, kernel, stride in DECODER_DECONVS:
        size = (size - 1) * stride + kernel
    return size


assert _encoder_spatial(IMAGE_SIZE) == 2 and decoder_spatial() == IMAGE_SIZE
assert DECODER_DECONVS[-1][0] == IMAGE_CHANNELS

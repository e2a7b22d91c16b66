"""Action-conditioned SVG-LP (Denton & Fergus 2018) and the paper's two goal-aware variants.

Experiment 3 of the paper compares three models (`VARIANTS`, tabulated in docs/video.md)
that share everything but what the frame encoder sees and what the decoder predicts (the
goal of a sequence is its last frame; ``svg-gap`` predicts the residual goal - x_{t+1}).

Frames are float (B, T, 3, 64, 64) in [0, 1]; actions (B, T - 1, A), action i taken between
frames i and i + 1 (as in `gap.video.datasets`).

Choices, following the official SVG-LP code (github edenton/svg) where the paper is silent:

- Frame encoder/decoder: the official ``dcgan_64`` (4x4 stride-2 convs, 64 filters doubling
  to 512) and ``vgg_64`` (3x3 conv blocks with max-pooling / nearest upsampling) pairs, with
  batch norm, LeakyReLU(0.2), a tanh on the g_dim encoding and U-Net skips (the four encoder
  feature maps, concatenated into the decoder); only the input channels (3 or 6) and the
  output activation vary. Weights as the official ``init_weights`` (`official_init`); linear
  and LSTM layers keep PyTorch's defaults.
- Skips (``last_frame_skip`` off): every predicted frame is decoded with the skips of the last
  context frame. The official loop updates the skips while the step is below n_past, which
  leaves them at frame n_past - 2; we use the last context frame itself.
- LSTMs: a linear embedding to ``rnn_size``, stacked LSTM cells and linear heads. The frame
  predictor maps concat(h_{t-1}, z_t, a_{t-1}) to the encoding of frame t (the action enters
  here only); the posterior q(z_t | x_{<=t}) reads h_t, the learned prior p(z_t | x_{<t})
  h_{t-1}. States go in and out of every call and start at zero in every `SVGModel.loss` /
  `SVGModel.predict`: nothing is stored on the modules, so a batch is self-contained.
- Loss (``train_svg_lp.py``, teacher-forced): for t = 1..T-1, z_t ~ q (reparameterised), the
  per-step MSE of the decoded prediction to its target, summed over steps, plus ``beta``
  times KL(q || p) summed over latent dimensions and steps and averaged over the batch.
  Unlike the official loop, every frame is encoded once and every prediction decoded in one
  batch, so batch-norm statistics (in training mode) are over B * T frames, not B per step.
- Prediction (the official ``plot``): the context frames are returned as given; steps inside
  the context draw z from the posterior on the true next frame; later steps draw z from the
  prior (or the posterior with ``use_posterior``) and feed the predicted frame (residual
  variants: goal - clamped frame) back to the encoder. The prior is stepped at every step,
  context included, so that its state matches training.
- Optimiser: one Adam over all parameters with betas (beta1, 0.999), the same as the
  official five Adams with equal settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from gap.errors import GapError
from gap.models.blocks import DiagonalGaussian

FRAME_SHAPE = (3, 64, 64)
DCGAN_WIDTHS = (64, 128, 256, 512)
VGG_ENCODER_WIDTHS = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512))
VGG_DECODER_WIDTHS = ((512, 512, 256), (256, 256, 128), (128, 64), (64,))

LSTMState = tuple[tuple[torch.Tensor, torch.Tensor], ...]


@dataclass(frozen=True)
class Variant:
    """What a variant feeds the encoder and predicts. A residual variant is goal-conditioned."""

    goal_conditioned: bool
    residual: bool

    @property
    def in_channels(self) -> int:
        return 6 if self.goal_conditioned else 3

    @property
    def output(self) -> str:
        return "tanh" if self.residual else "sigmoid"

    def encoder_input(self, frames: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The encoder input of frames (..., 3, H, W), with the goal broadcast to them."""
        goal = goal.expand_as(frames)
        if self.residual:
            return torch.cat([goal, goal - frames], dim=-3)
        if self.goal_conditioned:
            return torch.cat([frames, goal], dim=-3)
        return frames

    def target(self, frames: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """What the decoder is trained to output for these frames."""
        return goal - frames if self.residual else frames

    def frame(self, output: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The frame in [0, 1] that a decoder output stands for."""
        return (goal - output).clamp(0.0, 1.0) if self.residual else output


VARIANTS: dict[str, Variant] = {
    "svg": Variant(goal_conditioned=False, residual=False),
    "svg-gap": Variant(goal_conditioned=True, residual=True),
    "svg-gap-no-residual": Variant(goal_conditioned=True, residual=False),
}


@dataclass(frozen=True)
class SVGConfig:
    """Sizes and training settings of one SVG-LP model (paper: g_dim 128, z_dim 64, vgg)."""

    variant: str = "svg"
    encoder: str = "vgg"
    g_dim: int = 128
    z_dim: int = 64
    rnn_size: int = 256
    predictor_layers: int = 2
    posterior_layers: int = 1
    prior_layers: int = 1
    action_dim: int = 4
    context: int = 2
    predict: int = 10
    beta: float = 1e-4
    lr: float = 2e-3
    beta1: float = 0.9
    batch_size: int = 32

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise GapError(f"unknown SVG variant {self.variant!r}; choose from {list(VARIANTS)}")
        if self.encoder not in FRAME_PAIRS:
            raise GapError(f"unknown SVG encoder {self.encoder!r}; choose from {list(FRAME_PAIRS)}")
        sizes = ("g_dim", "z_dim", "rnn_size", "action_dim", "context", "predict", "batch_size")
        layers = ("predictor_layers", "posterior_layers", "prior_layers")
        for name in sizes + layers:
            if getattr(self, name) < 1:
                raise GapError(f"SVG {name} must be at least 1, got {getattr(self, name)}")
        if self.beta < 0:
            raise GapError(f"SVG beta must be non-negative, got {self.beta}")
        if self.lr <= 0:
            raise GapError(f"SVG lr must be positive, got {self.lr}")
        if not 0 <= self.beta1 < 1:
            raise GapError(f"SVG beta1 must be in [0, 1), got {self.beta1}")

    @property
    def length(self) -> int:
        """Frames in a training sequence."""
        return self.context + self.predict


# --- frame encoder / decoder ---------------------------------------------------------------


def _activation(name: str) -> nn.Module:
    return nn.Sigmoid() if name == "sigmoid" else nn.Tanh()


def _normed(conv: nn.Module, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.BatchNorm2d(channels), nn.LeakyReLU(0.2, inplace=True))


def _to_vector(n_in: int, g_dim: int) -> nn.Sequential:
    """4x4 feature map -> (g_dim, 1, 1) encoding through a tanh."""
    return nn.Sequential(nn.Conv2d(n_in, g_dim, 4, 1, 0), nn.BatchNorm2d(g_dim), nn.Tanh())


def _from_vector(g_dim: int, n_out: int) -> nn.Sequential:
    """(g_dim, 1, 1) -> 4x4 feature map."""
    return _normed(nn.ConvTranspose2d(g_dim, n_out, 4, 1, 0), n_out)


def _vgg_block(n_in: int, widths: tuple[int, ...]) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for width in widths:
        layers.append(_normed(nn.Conv2d(n_in, width, 3, 1, 1), width))
        n_in = width
    return layers


class FrameEncoder(nn.Module):
    """Image (N, C, 64, 64) -> encoding (N, g_dim) and the four skip feature maps."""

    def __init__(self, stages: list[nn.Module], head: nn.Module, pool: nn.Module) -> None:
        super().__init__()
        self.stages = nn.ModuleList(stages)
        self.head = head
        self.pool = pool  # between stages (VGG: max-pooling; DCGAN: identity)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        skips = []
        for i, stage in enumerate(self.stages):
            x = stage(x if i == 0 else self.pool(x))
            skips.append(x)
        return self.head(self.pool(x)).flatten(1), skips


class FrameDecoder(nn.Module):
    """Encoding (N, g_dim) and the encoder's skips -> image (N, 3, 64, 64)."""

    def __init__(self, first: nn.Module, stages: list[nn.Module], upsample: nn.Module) -> None:
        super().__init__()
        self.first = first
        self.stages = nn.ModuleList(stages)
        self.upsample = upsample  # before each stage (VGG: nearest x2; DCGAN: identity)

    def forward(self, h: torch.Tensor, skips: list[torch.Tensor]) -> torch.Tensor:
        x = self.first(h[:, :, None, None])
        for stage, skip in zip(self.stages, reversed(skips), strict=True):
            x = stage(torch.cat([self.upsample(x), skip], dim=1))
        return x


FramePair = tuple[FrameEncoder, FrameDecoder]


def dcgan_pair(in_channels: int, g_dim: int, output: str) -> FramePair:
    """The official ``dcgan_64`` encoder and decoder; ``output``: "sigmoid" or "tanh"."""
    stages, n_in = [], in_channels
    for width in DCGAN_WIDTHS:
        stages.append(_normed(nn.Conv2d(n_in, width, 4, 2, 1), width))
        n_in = width
    encoder = FrameEncoder(stages, _to_vector(n_in, g_dim), nn.Identity())
    widths = DCGAN_WIDTHS[::-1]
    ups: list[nn.Module] = [
        _normed(nn.ConvTranspose2d(2 * w_in, w_out, 4, 2, 1), w_out)
        for w_in, w_out in zip(widths[:-1], widths[1:], strict=True)
    ]
    last = nn.ConvTranspose2d(2 * widths[-1], FRAME_SHAPE[0], 4, 2, 1)
    ups.append(nn.Sequential(last, _activation(output)))
    return encoder, FrameDecoder(_from_vector(g_dim, widths[0]), ups, nn.Identity())


def vgg_pair(in_channels: int, g_dim: int, output: str) -> FramePair:
    """The official ``vgg_64`` encoder and decoder; ``output``: "sigmoid" or "tanh"."""
    stages, n_in = [], in_channels
    for widths in VGG_ENCODER_WIDTHS:
        stages.append(nn.Sequential(*_vgg_block(n_in, widths)))
        n_in = widths[-1]
    encoder = FrameEncoder(stages, _to_vector(n_in, g_dim), nn.MaxPool2d(2))
    blocks = []
    for widths in VGG_DECODER_WIDTHS:
        blocks.append(_vgg_block(2 * n_in, widths))
        n_in = widths[-1]
    blocks[-1] += [nn.ConvTranspose2d(n_in, FRAME_SHAPE[0], 3, 1, 1), _activation(output)]
    ups: list[nn.Module] = [nn.Sequential(*block) for block in blocks]
    first = _from_vector(g_dim, VGG_ENCODER_WIDTHS[-1][-1])
    return encoder, FrameDecoder(first, ups, nn.Upsample(scale_factor=2, mode="nearest"))


FRAME_PAIRS = {"dcgan": dcgan_pair, "vgg": vgg_pair}


def official_init(module: nn.Module) -> None:
    """The official ``init_weights``: conv weights N(0, 0.02), batch norm N(1, 0.02) and 0."""
    if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.normal_(module.weight, 0.0, 0.02)
    elif isinstance(module, nn.BatchNorm2d):
        nn.init.normal_(module.weight, 1.0, 0.02)
        nn.init.zeros_(module.bias)


# --- LSTMs ----------------------------------------------------------------------------------


class LSTMStack(nn.Module):
    """Linear embedding then stacked LSTM cells; the state goes in and out of every call."""

    def __init__(self, input_size: int, hidden_size: int, layers: int) -> None:
        super().__init__()
        self.embed = nn.Linear(input_size, hidden_size)
        self.cells = nn.ModuleList(nn.LSTMCell(hidden_size, hidden_size) for _ in range(layers))

    def forward(self, x: torch.Tensor, state: LSTMState | None) -> tuple[torch.Tensor, LSTMState]:
        """One step on x (B, input_size); ``state`` None starts from zeros."""
        h = self.embed(x)
        previous = state if state is not None else (None,) * len(self.cells)
        new_state = []
        for cell, cell_state in zip(self.cells, previous, strict=True):
            h, c = cell(h, cell_state)
            new_state.append((h, c))
        return h, tuple(new_state)


class FramePredictor(nn.Module):
    """The deterministic LSTM: concat(h_{t-1}, z_t, a_{t-1}) -> encoding of frame t (tanh)."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int, layers: int) -> None:
        super().__init__()
        self.lstm = LSTMStack(input_size, hidden_size, layers)
        self.head = nn.Sequential(nn.Linear(hidden_size, output_size), nn.Tanh())

    def forward(self, x: torch.Tensor, state: LSTMState | None) -> tuple[torch.Tensor, LSTMState]:
        h, state = self.lstm(x, state)
        return self.head(h), state


class GaussianLSTM(nn.Module):
    """An LSTM that outputs a diagonal Gaussian over z (the posterior or the learned prior)."""

    def __init__(self, input_size: int, hidden_size: int, z_dim: int, layers: int) -> None:
        super().__init__()
        self.lstm = LSTMStack(input_size, hidden_size, layers)
        self.mean = nn.Linear(hidden_size, z_dim)
        self.log_var = nn.Linear(hidden_size, z_dim)

    def forward(
        self, x: torch.Tensor, state: LSTMState | None
    ) -> tuple[DiagonalGaussian, LSTMState]:
        h, state = self.lstm(x, state)
        return DiagonalGaussian(self.mean(h), self.log_var(h)), state


def gaussian_kl(q: DiagonalGaussian, p: DiagonalGaussian) -> torch.Tensor:
    """KL(q || p) summed over latent dimensions: shape (B,)."""
    ratio = (q.log_var.exp() + (q.mean - p.mean).square()) / p.log_var.exp()
    return 0.5 * (p.log_var - q.log_var + ratio - 1.0).sum(-1)


# --- the model ------------------------------------------------------------------------------


class SVGModel(nn.Module):
    """Action-conditioned SVG-LP: frame encoder/decoder, frame predictor, posterior, prior."""

    def __init__(self, config: SVGConfig) -> None:
        super().__init__()
        self.config = config
        self.variant = VARIANTS[config.variant]
        g_dim, z_dim, rnn_size = config.g_dim, config.z_dim, config.rnn_size
        pair = FRAME_PAIRS[config.encoder]
        self.encoder, self.decoder = pair(self.variant.in_channels, g_dim, self.variant.output)
        predictor_input = g_dim + z_dim + config.action_dim
        self.predictor = FramePredictor(predictor_input, rnn_size, g_dim, config.predictor_layers)
        self.posterior = GaussianLSTM(g_dim, rnn_size, z_dim, config.posterior_layers)
        self.prior = GaussianLSTM(g_dim, rnn_size, z_dim, config.prior_layers)
        self.apply(official_init)

    def loss(
        self, frames: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Teacher-forced negative ELBO of frames (B, T, 3, 64, 64) in [0, 1], T = context +
        predict, and actions (B, T - 1, A): (MSE summed over steps + beta * KL, its terms)."""
        self._check(frames, actions, training=True)
        context, length = self.config.context, frames.shape[1]
        goal = frames[:, -1:]
        h, skips = self._encode(self.variant.encoder_input(frames, goal))
        predictor_state = posterior_state = prior_state = None
        predicted, kls = [], []
        for t in range(1, length):
            q, posterior_state = self.posterior(h[:, t], posterior_state)
            p, prior_state = self.prior(h[:, t - 1], prior_state)
            z = q.rsample(generator)
            step_input = torch.cat([h[:, t - 1], z, actions[:, t - 1].to(h.dtype)], dim=-1)
            h_next, predictor_state = self.predictor(step_input, predictor_state)
            predicted.append(h_next)
            kls.append(gaussian_kl(q, p))
        skip_frames = [min(t - 1, context - 1) for t in range(1, length)]
        outputs = self._decode(torch.stack(predicted, 1), [s[:, skip_frames] for s in skips])
        targets = self.variant.target(frames[:, 1:], goal)
        mse = (outputs - targets).square().mean() * (length - 1)  # per-step means, summed
        kl = torch.stack(kls, 1).sum(1).mean()
        total = mse + self.config.beta * kl
        return total, {"mse": mse.detach(), "kl": kl.detach()}

    @torch.no_grad()
    def predict(
        self,
        frames: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None,
        use_posterior: bool = False,
    ) -> torch.Tensor:
        """Frames (B, T, 3, 64, 64) in [0, 1]: the ``context`` given frames, then a rollout
        along the actions (B, T - 1, A) with z from the learned prior (the posterior on the
        given frames with ``use_posterior``). The goal is the last given frame."""
        self._check(frames, actions, training=False)
        context, length = self.config.context, frames.shape[1]
        goal = frames[:, -1:]
        observed = length if use_posterior else context
        h_true, skips = self._encode(self.variant.encoder_input(frames[:, :observed], goal))
        last_skips = [s[:, context - 1 : context] for s in skips]
        outputs = list(frames[:, :context].unbind(1))
        predictor_state = posterior_state = prior_state = None
        for t in range(1, length):
            h = h_true[:, t - 1] if t <= context else self._encode_frame(outputs[t - 1], goal)
            p, prior_state = self.prior(h, prior_state)
            if t < context or use_posterior:
                q, posterior_state = self.posterior(h_true[:, t], posterior_state)
                z = q.rsample(generator)
            else:
                z = p.rsample(generator)
            step_input = torch.cat([h, z, actions[:, t - 1].to(h.dtype)], dim=-1)
            h_next, predictor_state = self.predictor(step_input, predictor_state)
            if t >= context:
                output = self._decode(h_next[:, None], last_skips)[:, 0]
                outputs.append(self.variant.frame(output, goal[:, 0]))
        return torch.stack(outputs, 1)

    def _encode(self, inputs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Inputs (B, N, C, 64, 64) -> encodings (B, N, g_dim) and skips (B, N, c, s, s)."""
        batch, steps = inputs.shape[:2]
        h, skips = self.encoder(inputs.flatten(0, 1))
        return h.unflatten(0, (batch, steps)), [s.unflatten(0, (batch, steps)) for s in skips]

    def _encode_frame(self, frame: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The encoding (B, g_dim) of one frame (B, 3, 64, 64) given the goal (B, 1, ...)."""
        return self._encode(self.variant.encoder_input(frame[:, None], goal))[0][:, 0]

    def _decode(self, h: torch.Tensor, skips: list[torch.Tensor]) -> torch.Tensor:
        """Encodings (B, S, g_dim) and skips (B, S, c, s, s) -> outputs (B, S, 3, 64, 64)."""
        batch, steps = h.shape[:2]
        output = self.decoder(h.flatten(0, 1), [s.flatten(0, 1) for s in skips])
        return output.unflatten(0, (batch, steps))

    def _check(self, frames: torch.Tensor, actions: torch.Tensor, training: bool) -> None:
        config = self.config
        if frames.ndim != 5 or tuple(frames.shape[2:]) != FRAME_SHAPE:
            raise GapError(f"frames must be (B, T, 3, 64, 64), got {tuple(frames.shape)}")
        batch, length = frames.shape[:2]
        if training and length != config.length:
            raise GapError(
                f"training sequences must hold context + predict = {config.length} frames, "
                f"got {length}"
            )
        if length <= config.context:
            raise GapError(f"need more than the {config.context} context frames, got {length}")
        expected = (batch, length - 1, config.action_dim)
        if tuple(actions.shape) != expected:
            raise GapError(f"actions must have shape {expected}, got {tuple(actions.shape)}")


def build_svg(config: SVGConfig) -> SVGModel:
    """A freshly initialised SVG-LP model of the configured variant and encoder."""
    if not isinstance(config, SVGConfig):
        raise GapError(f"build_svg needs an SVGConfig, got {type(config).__name__}")
    return SVGModel(config)


def make_optimizer(model: SVGModel, config: SVGConfig) -> torch.optim.Adam:
    """Adam over all of the model's parameters with the official betas (beta1, 0.999)."""
    return torch.optim.Adam(model.parameters(), lr=config.lr, betas=(config.beta1, 0.999))

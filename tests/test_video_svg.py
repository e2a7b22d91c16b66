"""SVG-LP and its goal-aware variants: conditioning, targets, sampling, training, shapes."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from gap.errors import GapError
from gap.models.blocks import DiagonalGaussian
from gap.video.svg import (
    VARIANTS,
    SVGConfig,
    SVGModel,
    build_svg,
    gaussian_kl,
    make_optimizer,
    vgg_pair,
)

torch.set_num_threads(1)

B, CONTEXT, PREDICT, A = 2, 2, 2, 4
T = CONTEXT + PREDICT
GOAL_CONDITIONED = ("svg-gap", "svg-gap-no-residual")
# Hand-made sequences: frame t of sequence b is the constant VALUES[b][t]; the goal is the last.
VALUES = ((0.2, 0.4, 0.6, 0.8), (0.1, 0.3, 0.5, 0.9))


def tiny_model(variant: str, seed: int = 0) -> SVGModel:
    torch.manual_seed(seed)
    config = SVGConfig(
        variant=variant,
        encoder="dcgan",
        g_dim=16,
        z_dim=4,
        rnn_size=16,
        action_dim=A,
        context=CONTEXT,
        predict=PREDICT,
        batch_size=B,
    )
    return build_svg(config)


def seeded(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def constant_frames() -> torch.Tensor:
    values = torch.tensor(VALUES)
    return values[:, :, None, None, None].expand(B, T, 3, 64, 64).clone()


@pytest.fixture(scope="module")
def batch() -> tuple[torch.Tensor, torch.Tensor]:
    g = seeded(123)
    return torch.rand(B, T, 3, 64, 64, generator=g), torch.rand(B, T - 1, A, generator=g) * 2 - 1


class ZeroDecoder(nn.Module):
    """Stands in for the decoder: outputs zeros, so the MSE term exposes the loss's targets."""

    def forward(self, h: torch.Tensor, skips: list[torch.Tensor]) -> torch.Tensor:
        return h.new_zeros(h.shape[0], 3, 64, 64)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_encoder_receives_the_variant_input(variant, batch):
    frames, actions = batch
    model = tiny_model(variant)
    seen = []
    model.encoder.register_forward_pre_hook(lambda module, args: seen.append(args[0]))
    model.loss(frames, actions, seeded(0))
    (inputs,) = seen
    goal = frames[:, -1:].expand_as(frames)
    expected = {
        "svg": frames,
        "svg-gap": torch.cat([goal, goal - frames], dim=2),
        "svg-gap-no-residual": torch.cat([frames, goal], dim=2),
    }[variant]
    assert inputs.shape[1] == {"svg": 3}.get(variant, 6)
    assert torch.equal(inputs.reshape(B, T, -1, 64, 64), expected)


def test_loss_wiring_of_encodings_actions_and_skips(batch):
    frames, actions = batch
    model = tiny_model("svg-gap")
    seen: dict[str, list] = {"encoder": [], "prior": [], "posterior": [], "predictor": []}
    model.encoder.register_forward_hook(lambda m, args, out: seen["encoder"].append(out))
    for part in ("prior", "posterior", "predictor"):
        getattr(model, part).register_forward_pre_hook(
            lambda m, args, part=part: seen[part].append(args[0])
        )
    model.decoder.register_forward_pre_hook(lambda m, args: seen.setdefault("decoder", args))
    model.loss(frames, actions, seeded(0))
    ((h, skips),) = seen["encoder"]
    h = h.reshape(B, T, -1)
    g_dim = h.shape[-1]
    for t in range(1, T):
        assert torch.equal(seen["prior"][t - 1], h[:, t - 1])  # p(z_t | x_<t)
        assert torch.equal(seen["posterior"][t - 1], h[:, t])  # q(z_t | x_<=t)
        step = seen["predictor"][t - 1]
        assert torch.equal(step[:, :g_dim], h[:, t - 1])
        assert torch.equal(step[:, -A:], actions[:, t - 1])
    # Step t decodes with the skips of frame min(t - 1, context - 1): frames 0, 1, 1 here.
    _, decoder_skips = seen["decoder"]
    for skip, used in zip(skips, decoder_skips, strict=True):
        per_frame = skip.reshape(B, T, *skip.shape[1:])
        assert torch.equal(used.reshape(B, T - 1, *skip.shape[1:]), per_frame[:, [0, 1, 1]])


def test_gaussian_kl_matches_torch():
    g = seeded(0)
    q, p = (
        DiagonalGaussian(torch.randn(3, 5, generator=g), torch.randn(3, 5, generator=g))
        for _ in range(2)
    )
    reference = kl_divergence(Normal(q.mean, q.std), Normal(p.mean, p.std)).sum(-1)
    assert torch.allclose(gaussian_kl(q, p), reference, atol=1e-5)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_loss_targets_and_predicted_frames(variant):
    model = tiny_model(variant)
    model.decoder = ZeroDecoder()
    frames = constant_frames()
    actions = torch.zeros(B, T - 1, A)
    _, terms = model.loss(frames, actions, seeded(0))
    residual = variant == "svg-gap"
    expected = 0.0
    for t in range(1, T):
        targets = [(v[-1] - v[t]) if residual else v[t] for v in VALUES]
        expected += sum(x * x for x in targets) / B
    assert terms["mse"].item() == pytest.approx(expected, rel=1e-5)
    # A zero output is the goal for the residual variant (zero residual), else a black frame.
    predicted = model.eval().predict(frames, actions, seeded(0))[:, CONTEXT:]
    expected_frames = frames[:, -1:].expand_as(predicted) if residual else 0 * predicted
    assert torch.allclose(predicted, expected_frames)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_goal_changes_predictions_only_when_conditioned(variant, batch):
    frames, actions = batch
    model = tiny_model(variant).eval()
    other = frames.clone()
    other[:, -1] = 1.0 - other[:, -1]
    first = model.predict(frames, actions, seeded(0))
    second = model.predict(other, actions, seeded(0))
    changed = (first[:, CONTEXT:] - second[:, CONTEXT:]).abs().max().item() > 1e-6
    assert changed == (variant in GOAL_CONDITIONED)


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("use_posterior", [False, True])
def test_predictions_are_frames_after_the_observed_context(variant, use_posterior, batch):
    frames, actions = batch
    model = tiny_model(variant).eval()
    predicted = model.predict(frames, actions, seeded(0), use_posterior=use_posterior)
    assert predicted.shape == (B, T, 3, 64, 64)
    assert predicted.min() >= 0 and predicted.max() <= 1
    assert torch.equal(predicted[:, :CONTEXT], frames[:, :CONTEXT])
    assert not torch.allclose(predicted[:, CONTEXT:], frames[:, CONTEXT:])


def test_sampling_is_reproducible_from_the_generator(batch):
    frames, actions = batch
    model = tiny_model("svg-gap")
    loss_a, _ = model.loss(frames, actions, seeded(5))
    loss_b, _ = model.loss(frames, actions, seeded(5))
    loss_c, _ = model.loss(frames, actions, seeded(6))
    assert loss_a.item() == loss_b.item() != loss_c.item()
    model.eval()
    # Also shows that no LSTM state survives between calls.
    first = model.predict(frames, actions, seeded(5))
    assert torch.equal(first, model.predict(frames, actions, seeded(5)))
    assert not torch.equal(first, model.predict(frames, actions, seeded(6)))


def test_training_reaches_every_part_and_reduces_the_loss(batch):
    frames, actions = batch
    model = tiny_model("svg-gap")
    optimizer = make_optimizer(model, model.config)
    assert optimizer.defaults["betas"] == (0.9, 0.999) and optimizer.defaults["lr"] == 2e-3
    initial = None
    for _ in range(5):
        optimizer.zero_grad()
        total, terms = model.loss(frames, actions, seeded(0))
        total.backward()
        if initial is None:
            initial = total.item()
            for part in ("prior", "posterior", "predictor", "encoder", "decoder"):
                grads = [p.grad for p in getattr(model, part).parameters()]
                assert all(g is not None and torch.isfinite(g).all() for g in grads), part
                assert sum(g.abs().sum().item() for g in grads) > 0, part
            assert terms["kl"].item() > 0
        optimizer.step()
    final, _ = model.loss(frames, actions, seeded(0))
    assert final.item() < 0.9 * initial


def test_actions_drive_later_predictions_only(batch):
    frames, actions = batch
    model = tiny_model("svg").eval()
    base = model.predict(frames, actions, seeded(0))
    last_changed = actions.clone()
    last_changed[:, -1] = -last_changed[:, -1]
    moved = model.predict(frames, last_changed, seeded(0))
    # a_{T-2} acts between frames T-2 and T-1: only the last frame may change.
    assert torch.equal(moved[:, :-1], base[:, :-1])
    assert (moved[:, -1] - base[:, -1]).abs().max() > 1e-6
    first_changed = actions.clone()
    first_changed[:, 0] = -first_changed[:, 0]
    early = model.predict(frames, first_changed, seeded(0))
    assert (early[:, CONTEXT] - base[:, CONTEXT]).abs().max() > 1e-6


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"variant": "gap"}, "unknown SVG variant"),
        ({"encoder": "resnet"}, "unknown SVG encoder"),
        ({"g_dim": 0}, "g_dim"),
        ({"prior_layers": 0}, "prior_layers"),
        ({"context": 0}, "context"),
        ({"beta": -1.0}, "beta"),
        ({"lr": 0.0}, "lr"),
        ({"beta1": 1.0}, "beta1"),
    ],
)
def test_bad_configs_are_rejected(changes, message):
    with pytest.raises(GapError, match=message):
        SVGConfig(**changes)


def test_bad_batches_are_rejected(batch):
    frames, actions = batch
    model = tiny_model("svg")
    with pytest.raises(GapError, match="context \\+ predict"):
        model.loss(frames[:, :-1], actions[:, :-1], seeded(0))
    with pytest.raises(GapError, match="actions must have shape"):
        model.loss(frames, actions[:, :-1], seeded(0))
    with pytest.raises(GapError, match="frames must be"):
        model.predict(frames[..., :32], actions, seeded(0))
    with pytest.raises(GapError, match="more than the 2 context frames"):
        model.predict(frames[:, :CONTEXT], actions[:, : CONTEXT - 1], seeded(0))
    with pytest.raises(GapError, match="SVGConfig"):
        build_svg({"variant": "svg"})


def test_vgg_pair_at_default_sizes():
    torch.manual_seed(0)
    encoder, decoder = vgg_pair(in_channels=6, g_dim=128, output="tanh")
    encoder.eval(), decoder.eval()
    with torch.no_grad():
        h, skips = encoder(torch.rand(1, 6, 64, 64))
        output = decoder(h, skips)
    assert h.shape == (1, 128) and h.abs().max() <= 1
    assert [tuple(s.shape[1:]) for s in skips] == [
        (64, 64, 64),
        (128, 32, 32),
        (256, 16, 16),
        (512, 8, 8),
    ]
    assert output.shape == (1, 3, 64, 64) and output.min() < 0 < output.max() <= 1

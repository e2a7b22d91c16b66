"""Models: shapes, value ranges, targets and the planner-facing interface of every model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gap.errors import GapError
from gap.models import (
    MODEL_NAMES,
    LossInputs,
    ModelConfig,
    build_model,
    images_to_tensor,
    load_model,
)
from gap.models.blocks import ENCODER_CONVS, Decoder, Encoder, decoder_spatial
from gap.models.image_model import ImageModel

B, L = 3, 256


@pytest.fixture(scope="module")
def images():
    g = torch.Generator().manual_seed(0)
    image, goal, start = (torch.rand(B, 3, 64, 64, generator=g) for _ in range(3))
    actions = torch.rand(B, 5, 4, generator=g) * 2 - 1
    return image, goal, start, actions


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {name: build_model(name).eval() for name in MODEL_NAMES}


def test_registry_names_and_unknown_name():
    assert set(MODEL_NAMES) == {
        "gap",
        "gap-no-goal",
        "gap-no-residual",
        "standard",
        "inverse",
        "vae",
    }
    with pytest.raises(GapError, match="unknown model"):
        build_model("planet")


def test_paper_architecture_shapes():
    assert [c for c, _, _ in ENCODER_CONVS] == [32, 32, 64, 64, 128, 128, 256, 256]
    assert decoder_spatial() == 64
    encoder = Encoder(6, L)
    features = encoder.convs(torch.zeros(2, 6, 64, 64))
    assert features.flatten(1).shape == (2, 1024)
    assert [m.out_features for m in encoder.fc if isinstance(m, torch.nn.Linear)] == [512, 2 * L]
    decoder = Decoder(L, "sigmoid")
    assert [m.out_features for m in decoder.fc[0] if isinstance(m, torch.nn.Linear)] == [128] * 3
    assert decoder(torch.zeros(2, L)).shape == (2, 3, 64, 64)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_interface_shapes(models, images, name):
    model = models[name]
    image, goal, start, actions = images
    with torch.no_grad():
        posterior = model.encode(image, goal, start)
        assert posterior.mean.shape == posterior.log_var.shape == (B, L)
        assert posterior.mean.dtype == torch.float32
        assert torch.isfinite(posterior.mean).all() and torch.isfinite(posterior.log_var).all()
        z_goal = model.goal_latent(goal, start)
        assert z_goal.shape == (B, L)
        if model.has_dynamics:
            assert model.step(posterior.mean, actions[:, 0]).shape == (B, L)
            assert model.rollout(posterior.mean, actions).shape == (B, 5, L)
            # the planner's batch: one start latent, many action sequences
            many = model.step(posterior.mean[:1].expand(7, L), actions[0, :1].expand(7, 4))
            assert many.shape == (7, L)
        else:
            with pytest.raises(GapError):
                model.step(posterior.mean, actions[:, 0])
        if model.has_decoder:
            decoded = model.decode(posterior.mean)
            assert decoded.shape == (B, 3, 64, 64)
            picture = model.prediction_to_image(decoded, goal, start)
            assert picture.min() >= 0 and picture.max() <= 1
        else:
            with pytest.raises(GapError):
                model.decode(posterior.mean)


@pytest.mark.parametrize("name", ["gap-no-residual", "standard", "vae"])
def test_image_decoders_are_sigmoid(models, name):
    out = models[name].decode(torch.randn(16, L) * 10)
    assert out.min() >= 0 and out.max() <= 1


def test_residual_targets_and_their_inverse(models, images):
    image, goal, start, _ = images
    frames = image.unsqueeze(1)
    gap, no_goal, no_res = models["gap"], models["gap-no-goal"], models["gap-no-residual"]
    assert torch.allclose(gap.target(frames, goal, start), goal.unsqueeze(1) - frames)
    assert torch.allclose(no_goal.target(frames, goal, start), start.unsqueeze(1) - frames)
    assert torch.equal(no_res.target(frames, goal, start), frames)
    for model in (gap, no_goal, no_res):
        target = model.target(frames, goal, start)
        assert target.min() >= -1 and target.max() <= 1
        back = model.prediction_to_image(target, goal, start)
        assert torch.allclose(back, frames, atol=1e-6)


def test_goal_latents_follow_the_documented_definitions(models, images):
    image, goal, start, _ = images
    with torch.no_grad():
        gap = models["gap"]
        assert torch.equal(gap.goal_latent(goal, start), gap.encode(goal, goal).mean)
        no_goal = models["gap-no-goal"]
        assert torch.equal(no_goal.goal_latent(goal, start), no_goal.encode(goal, start=start).mean)
        for name in ("standard", "vae", "inverse"):
            assert torch.equal(models[name].goal_latent(goal), models[name].encode(goal).mean)


def test_conditioning_is_what_each_model_says(models, images):
    """Changing an image that a model ignores leaves its encoding unchanged."""
    image, goal, start, _ = images
    other = torch.rand_like(goal)
    with torch.no_grad():
        for model in models.values():
            base = model.encode(image, goal, start).mean
            goal_changed = model.encode(image, other, start).mean
            start_changed = model.encode(image, goal, other).mean
            assert torch.equal(base, goal_changed) == (model.conditioning != "goal")
            assert torch.equal(base, start_changed) == (model.conditioning != "start")


def test_loss_terms_and_windows(models, images):
    image, goal, start, actions = images
    horizon = 2
    for name, model in models.items():
        window = model.actions_needed(horizon)
        frames = torch.rand(B, window + 1, 3, 64, 64)
        out = model.loss(LossInputs(frames, actions[:, :window], goal, start, horizon))
        assert out.total.dim() == 0 and torch.isfinite(out.total)
        expected = {
            "inverse": {"action", "latent_dyn", "latent_dyn_rel", "kl"},
            "vae": {"recon", "kl"},
        }.get(name, {"recon", "pred", "kl"})
        assert set(out.terms) == expected, name
    assert models["inverse"].actions_needed(0) == 1
    assert models["vae"].max_horizon(30) == 0 and models["gap"].max_horizon(30) == 29


def test_images_to_tensor():
    frames = np.random.default_rng(0).integers(0, 256, (2, 4, 64, 64, 3), dtype=np.uint8)
    tensor = images_to_tensor(frames)
    assert tensor.shape == (2, 4, 3, 64, 64) and tensor.dtype == torch.float32
    assert torch.allclose(tensor[1, 2, 0], torch.from_numpy(frames[1, 2, :, :, 0]) / 255.0)
    assert tensor.stride(2) == 1  # channels last: the stored (H, W, C) order, no copy
    single = images_to_tensor(frames[:, 0])
    assert single.is_contiguous(memory_format=torch.channels_last)
    with pytest.raises(GapError, match="uint8"):
        images_to_tensor(frames.astype(np.float32))


def test_vae_prior_samples(models):
    assert models["vae"].sample_prior(5, torch.Generator().manual_seed(0)).shape == (5, L)


def test_load_model_refuses_a_missing_or_bad_checkpoint(tmp_path):
    with pytest.raises(GapError, match="no checkpoint"):
        load_model(tmp_path)
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(GapError, match="cannot read"):
        load_model(bad)


def test_every_image_model_shares_one_loss():
    for name in ("gap", "gap-no-goal", "gap-no-residual", "standard", "vae"):
        assert isinstance(build_model(name), ImageModel)


@pytest.mark.parametrize("name", ["gap", "standard", "inverse"])
def test_uint8_frames_give_the_loss_and_gradients_of_float_frames(name):
    config = ModelConfig(consistency_weight=1.0, consistency_steps=2, prediction_weight=0.0)
    torch.manual_seed(0)
    model = build_model(name, config)
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 256, (B, 6, 64, 64, 3), dtype=np.uint8)
    goal, start = (
        images_to_tensor(rng.integers(0, 256, (B, 64, 64, 3), dtype=np.uint8)) for _ in "gs"
    )
    actions = torch.rand(B, 5, 4) * 2 - 1
    results = []
    for frames in (images_to_tensor(raw), images_to_tensor(raw, as_float=False)):
        model.zero_grad()
        out = model.loss(
            LossInputs(frames, actions, goal, start, 4, torch.Generator().manual_seed(1))
        )
        out.total.backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        results.append((out.total.detach(), [g.clone() for g in grads]))
    assert images_to_tensor(raw, as_float=False).dtype == torch.uint8
    assert torch.equal(results[0][0], results[1][0])
    assert results[0][1] and len(results[0][1]) == len(results[1][1])
    assert all(torch.equal(a, b) for a, b in zip(results[0][1], results[1][1], strict=True))


@pytest.mark.parametrize("name", ["gap", "gap-no-goal", "standard"])
@pytest.mark.parametrize("horizon", [0, 3])
def test_every_offset_loss_is_the_mean_of_the_one_window_losses(name, horizon):
    """The batched authors' objective scores the chunk's windows exactly as one loss call
    per start offset would, with the noise-free latent."""
    torch.manual_seed(0)
    model = build_model(name, ModelConfig(dynamics_init="default")).eval()
    g = torch.Generator().manual_seed(2)
    chunk, goal, start = torch.rand(2, 7, 3, 64, 64, generator=g), *torch.rand(2, 2, 3, 64, 64)
    actions = torch.rand(2, 6, 4, generator=g) * 2 - 1
    every = model.loss(
        LossInputs(chunk, actions, goal, start, horizon, sample=False, every_offset=True)
    )
    windows = [
        model.loss(
            LossInputs(
                chunk[:, t : t + horizon + 1],
                actions[:, t : t + horizon],
                goal,
                start,
                horizon,
                sample=False,
            )
        )
        for t in range(7 - horizon)
    ]
    for term in ("recon", "pred") if horizon else ("recon",):
        mean = torch.stack([w.terms[term] for w in windows]).mean()
        assert torch.allclose(every.terms[term], mean, rtol=1e-5), term
    # the KL is averaged over every frame of the chunk, not only the start offsets
    all_frames = model.encode(
        chunk.flatten(0, 1), goal.repeat_interleave(7, 0), start.repeat_interleave(7, 0)
    )
    assert torch.allclose(every.terms["kl"], all_frames.kl_to_standard_normal().mean())


def test_every_offset_loss_trains_the_dynamics_and_is_refused_where_it_does_not_apply():
    torch.manual_seed(0)
    model = build_model("gap")
    chunk, goal = torch.rand(2, 6, 3, 64, 64), torch.rand(2, 3, 64, 64)
    out = model.loss(LossInputs(chunk, torch.rand(2, 5, 4), goal, goal, 2, every_offset=True))
    out.total.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.dynamics.parameters())
    with pytest.raises(GapError, match="one start offset"):
        build_model("inverse").loss(
            LossInputs(chunk, torch.rand(2, 5, 4), goal, goal, 2, every_offset=True)
        )
    history = build_model("gap", ModelConfig(action_history=2))
    with pytest.raises(GapError, match="authors' objective alone"):
        history.loss(LossInputs(chunk, torch.rand(2, 5, 4), goal, goal, 2, every_offset=True))


def test_default_dynamics_init_is_pytorchs_and_he_init_is_wider():
    torch.manual_seed(0)
    default = build_model("gap", ModelConfig(dynamics_init="default")).dynamics.net[0]
    torch.manual_seed(0)
    reference = torch.nn.Linear(default.in_features, default.out_features)
    assert torch.equal(default.weight, reference.weight)  # PyTorch's own init, untouched
    he = build_model("gap", ModelConfig(dynamics_init="he")).dynamics.net[0]
    assert he.weight.std() > 2 * default.weight.std() and torch.all(he.bias == 0)
    with pytest.raises(GapError, match="dynamics_init"):
        ModelConfig(dynamics_init="xavier")

"""The latent planner's cost: chunking, padding and the bf16 planning precision."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gap.models.registry import build_model
from gap.planning.latent_mpc import latent_cost_fn, planning_rollout_cost


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("gap").eval()


def direct_costs(model, z, z_goal, actions):
    """The cost of every candidate from one unchunked rollout_cost call."""
    batch, samples = actions.shape[:2]
    starts = z.repeat_interleave(samples, dim=0)
    targets = z_goal.repeat_interleave(samples, dim=0)
    flat = actions.reshape(batch * samples, *actions.shape[2:])
    return model.rollout_cost(starts, flat, targets).reshape(batch, samples)


@pytest.mark.parametrize("pad_chunks", [False, True])
def test_chunked_costs_match_one_call_for_every_problem(model, pad_chunks):
    torch.manual_seed(1)
    z, z_goal = torch.randn(3, 256), torch.randn(3, 256)
    actions = torch.rand(3, 11, 5, 4) * 2 - 1  # 33 rows: chunks of 7 leave a partial one
    cost = latent_cost_fn(model.rollout_cost, z, z_goal, chunk_rows=7, pad_chunks=pad_chunks)
    with torch.no_grad():
        torch.testing.assert_close(cost(actions), direct_costs(model, z, z_goal, actions))


def test_bf16_planning_cost_ranks_candidates_like_fp32(model):
    torch.manual_seed(2)
    z, z_goal = torch.randn(2, 256), torch.randn(2, 256)
    actions = torch.rand(2, 300, 15, 4) * 2 - 1
    fast = planning_rollout_cost(model, "bf16")
    with torch.no_grad():
        exact = latent_cost_fn(model.rollout_cost, z, z_goal)(actions)
        approximate = latent_cost_fn(fast, z, z_goal, pad_chunks=True)(actions)
    assert approximate.dtype == torch.float32
    # An untrained network amplifies rounding (about 3 % here; a trained one 0.03 %).
    assert ((approximate - exact).abs() / exact).max() < 0.1
    for problem in range(2):
        exact_rank = exact[problem].argsort().argsort().float()
        approximate_rank = approximate[problem].argsort().argsort().float()
        assert torch.corrcoef(torch.stack([exact_rank, approximate_rank]))[0, 1] > 0.98
        # the candidate bf16 picks is among fp32's best few of 300
        assert exact_rank[approximate[problem].argmin()] < 10


def test_unknown_planning_precision_is_refused(model):
    with pytest.raises(ValueError, match="unknown planning precision"):
        planning_rollout_cost(model, "fp16")


def test_bf16_without_a_compiler_is_one_clear_error(model, monkeypatch):
    from gap.errors import GapError

    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CXX", raising=False)
    with pytest.raises(GapError, match="needs a C\\+\\+ compiler"):
        planning_rollout_cost(model, "bf16")


def test_final_step_cost_scores_only_the_last_latent(model):
    g = torch.Generator().manual_seed(3)
    z, target = torch.randn(5, 256, generator=g), torch.randn(5, 256, generator=g)
    actions = torch.rand(5, 4, 4, generator=g) * 2 - 1
    with torch.no_grad():
        last = model.rollout(z, actions)[:, -1]
        expected = (last - target).square().mean(-1)
        final = model.rollout_cost(z, actions, target, "final")
    assert torch.allclose(final, expected, rtol=1e-5, atol=1e-6)


def test_ramp_cost_weighs_each_step_by_its_number(model):
    g = torch.Generator().manual_seed(5)
    z, target = torch.randn(5, 256, generator=g), torch.randn(5, 256, generator=g)
    actions = torch.rand(5, 4, 4, generator=g) * 2 - 1
    with torch.no_grad():
        distances = (model.rollout(z, actions) - target[:, None]).square().mean(-1)  # (5, 4)
        ramp = model.rollout_cost(z, actions, target, "ramp")
        mean = model.rollout_cost(z, actions, target)
    expected = (distances * torch.tensor([1.0, 2.0, 3.0, 4.0])).sum(-1) / 10
    assert torch.allclose(ramp, expected, rtol=1e-5, atol=1e-6)
    assert torch.allclose(mean, distances.mean(-1), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="unknown step weighting"):
        model.rollout_cost(z, actions, target, "median")


def test_image_final_cost_is_the_pixel_distance_of_the_predicted_last_frame():
    from gap.planning.latent_mpc import image_cost_fn

    torch.manual_seed(0)
    gap = build_model("gap").eval()
    g = torch.Generator().manual_seed(4)
    image, goal = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 3, 64, 64, generator=g)
    actions = torch.rand(2, 3, 5, 4, generator=g) * 2 - 1
    with torch.no_grad():
        z = gap.encode(image, goal).mean
        costs = image_cost_fn(gap, z, goal, image, chunk_rows=4)(actions)
        last = gap.rollout(z[1:2].expand(3, -1), actions[1])[:, -1]
        residual = gap.decode(last)  # GAP: the image cost is the predicted residual's norm
        picture = (goal[1:2] - residual).clamp(0, 1)
        expected = (picture - goal[1:2]).square().mean(dim=(1, 2, 3))
    assert costs.shape == (2, 3)
    assert torch.allclose(costs[1], expected, rtol=1e-5, atol=1e-7)


def test_gaussian_blur_keeps_constants_and_mass_and_smooths_a_block_push():
    from gap.planning.blur import blurred_pixel_frame_cost, gaussian_blur, gaussian_kernel

    flat = torch.full((2, 3, 16, 16), 0.3)
    assert torch.allclose(gaussian_blur(flat, 2.0), flat, atol=1e-6)
    dot = torch.zeros(1, 1, 32, 32)
    dot[0, 0, 16, 16] = 1.0
    spread = gaussian_blur(dot, 2.0)
    assert spread.sum().item() == pytest.approx(1.0, abs=1e-5)  # away from the edges
    assert spread.max().item() < 0.05 and spread[0, 0, 16, 18] > 0
    assert torch.allclose(gaussian_kernel(1.5).sum(), torch.tensor(1.0))
    with pytest.raises(ValueError, match="sigma must be positive"):
        gaussian_kernel(0.0)

    # a 4-pixel square whose goal is 8 pixels to the right: the plain pixel distance scores
    # moving it 4 pixels the right way as moving it 4 the wrong way; the blurred one prefers it
    def square(column):
        image = np.zeros((64, 64, 3), np.uint8)
        image[30:34, column : column + 4] = 255
        return image

    goal = square(28)
    frames = np.stack([square(20), square(24), square(16)])[None]  # start, right way, wrong way
    plain = ((frames.astype(float) - goal.astype(float)) / 255) ** 2
    plain = plain.sum(axis=(-3, -2, -1))[0]
    assert plain[1] == pytest.approx(plain[2]) and plain[1] == pytest.approx(plain[0])
    blurred = blurred_pixel_frame_cost(frames, goal[None], frames[:, 0])[0]
    assert blurred[1] < blurred[0] < blurred[2]


def test_image_blur_cost_is_the_blurred_distance_of_the_predicted_last_frame():
    from gap.planning.blur import gaussian_blur
    from gap.planning.latent_mpc import image_cost_fn

    torch.manual_seed(0)
    gap = build_model("gap").eval()
    g = torch.Generator().manual_seed(5)
    image, goal = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 3, 64, 64, generator=g)
    actions = torch.rand(2, 3, 5, 4, generator=g) * 2 - 1
    with torch.no_grad():
        z = gap.encode(image, goal).mean
        costs = image_cost_fn(gap, z, goal, image, chunk_rows=4, blur=2.0)(actions)
        plain = image_cost_fn(gap, z, goal, image, chunk_rows=4)(actions)
        last = gap.rollout(z[0:1].expand(3, -1), actions[0])[:, -1]
        picture = (goal[0:1] - gap.decode(last)).clamp(0, 1)
        blurred = gaussian_blur(picture, 2.0) - gaussian_blur(goal[0:1], 2.0)
        expected = blurred.square().mean(dim=(1, 2, 3))
    assert torch.allclose(costs[0], expected, rtol=1e-4, atol=1e-7)
    assert (costs < plain).all()  # blurring random residuals averages much of them away


def test_unknown_cost_and_image_cost_without_decoder_are_refused():
    from gap.errors import GapError
    from gap.planning.cem import CEMConfig
    from gap.planning.latent_mpc import LatentPlanner

    with pytest.raises(GapError, match="unknown planning cost"):
        LatentPlanner(build_model("gap"), CEMConfig(), cost="reward")
    for cost in ("image-final", "image-blur"):
        with pytest.raises(GapError, match=f"the {cost} cost needs a decoder"):
            LatentPlanner(build_model("inverse"), CEMConfig(), cost=cost)

"""The cost head: its planning cost, its training on a model's decoded costs, its file."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gap.errors import GapError
from gap.models import ModelConfig, build_model
from gap.models.cost_head import CostHead, load_cost_head, log_cost, save_cost_head
from gap.planning.cem import CEMConfig
from gap.planning.latent_mpc import LatentPlanner, head_cost_fn, image_costs
from gap.training.cost_head import CostHeadConfig, train_cost_head
from gap.training.ensemble import RunData

K = 2


def _model():
    torch.manual_seed(0)
    model = build_model("gap", ModelConfig(action_history=K, dynamics_init_scale=0.5))
    return model.eval().requires_grad_(False)


def _images(count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (count, 64, 64, 3), dtype=np.uint8)


def test_the_head_cost_is_the_heads_prediction_at_each_candidates_last_latent():
    model = _model()
    torch.manual_seed(1)
    head = CostHead(model.latent_dim, hidden=32).eval().requires_grad_(False)
    g = torch.Generator().manual_seed(4)
    z, z_goal = torch.randn(2, model.latent_dim, generator=g), torch.randn(2, model.latent_dim)
    history = torch.rand(2, K, 4, generator=g) * 2 - 1
    actions = torch.rand(2, 6, 4, 4, generator=g) * 2 - 1
    cost = head_cost_fn(model, head, z, z_goal, history=history)(actions)
    expected = torch.stack(
        [
            head(
                model.rollout(z[b].expand(6, -1), actions[b], history[b].expand(6, -1, -1))[:, -1],
                z_goal[b].expand(6, -1),
            )
            for b in range(2)
        ]
    )
    torch.testing.assert_close(cost, expected)


def test_the_planners_head_cost_is_the_blurred_cost_where_it_decodes_every_candidate():
    model = _model()
    head = CostHead(model.latent_dim, hidden=8).eval().requires_grad_(False)
    cem = CEMConfig(samples=6, elites=2)  # fewer candidates than it decodes
    headed = LatentPlanner(model, cem, cost="image-blur-head", cost_head=head)
    blurred = LatentPlanner(model, cem, cost="image-blur")
    images, goals, starts = _images(2, 0), _images(2, 1), _images(2, 2)
    history = np.random.default_rng(3).uniform(-1, 1, (2, 5, 4)).astype(np.float32)
    actions = torch.rand(2, 6, 4, 4, generator=torch.Generator().manual_seed(4)) * 2 - 1
    torch.testing.assert_close(
        headed.cost_function(images, goals, starts, history)(actions),
        blurred.cost_function(images, goals, starts, history)(actions),
    )


def test_a_screening_head_decodes_its_best_rated_candidates_and_only_them():
    model = _model()
    torch.manual_seed(1)
    head = CostHead(model.latent_dim, hidden=32).eval().requires_grad_(False)
    g = torch.Generator().manual_seed(5)
    z, z_goal = torch.randn(2, model.latent_dim, generator=g), torch.randn(2, model.latent_dim)
    goal, start = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 3, 64, 64, generator=g)
    actions = torch.rand(2, 7, 3, 4, generator=g) * 2 - 1
    predicted = head_cost_fn(model, head, z, z_goal)(actions)
    screened = head_cost_fn(model, head, z, z_goal, goal, start, screen=3)(actions)
    for b in range(2):
        best = predicted[b].argsort()[:3]
        assert set(torch.isfinite(screened[b]).nonzero().flatten().tolist()) == set(best.tolist())
        final = model.rollout(z[b].expand(3, -1), actions[b, best])[:, -1]
        exact = image_costs(
            model, final, goal[b].expand(3, -1, -1, -1), start[b].expand(3, -1, -1, -1), 2.0
        )
        torch.testing.assert_close(screened[b, best], exact)


def test_the_planner_pairs_the_head_cost_with_a_head_only():
    model = _model()
    head = CostHead(model.latent_dim, hidden=8)
    cem = CEMConfig(samples=6, elites=2)
    with pytest.raises(GapError, match="plans with a cost head"):
        LatentPlanner(model, cem, cost="image-blur-head")
    with pytest.raises(GapError, match="plans with a cost head"):
        LatentPlanner(model, cem, cost="latent", cost_head=head)


@pytest.fixture(scope="module")
def trained(tiny_blocks_dataset):
    model = _model()
    data = RunData(chunk_length=30, episodes=None, held_out_fraction=0.2, episode_goal_fraction=0)
    config = CostHeadConfig(
        windows=8,
        random_rollouts=1,
        iterations=150,
        batch_size=32,
        horizon=4,
        hidden=64,
        rounds=1,
        round_starts=4,
        round_iterations=300,
        eval_windows=4,
        eval_sequences=8,
    )
    device = torch.device("cpu")
    first = train_cost_head(model, tiny_blocks_dataset, data, config, device, progress=False)
    again = train_cost_head(model, tiny_blocks_dataset, data, config, device, progress=False)
    return model, first, again


def test_the_head_learns_the_decoded_cost_and_trains_reproducibly(trained):
    _, (head, info), (other, other_info) = trained
    # per window: H + 1 encoded frames, rollouts along the data's and one random sequence;
    # per start of the round: 10 best-rated and 10 random candidates of each CEM iteration
    # and the chosen plan
    assert info["samples"] == 8 * (1 + 3 * 4) + 4 * (3 * 20 + 1)
    assert info["config"]["horizon"] == 4 and len(info["rounds"]) == 1
    assert info["train_log_mse"] < 0.5 * info["train_log_variance"]  # it fits the costs
    assert -1.0 <= info["held_out_ranking"]["spearman"] <= 1.0
    assert info == other_info
    mine, theirs = head.state_dict(), other.state_dict()
    assert all(torch.equal(mine[name], theirs[name]) for name in mine)


def test_log_cost_keeps_the_order_of_costs():
    costs = torch.tensor([0.0, 1e-4, 2e-3, 0.5])
    assert bool((log_cost(costs).diff() > 0).all()) and torch.isfinite(log_cost(costs)).all()


def test_a_saved_head_loads_back_and_a_missing_one_is_a_clear_error(trained, tmp_path):
    _, (head, info), _ = trained
    save_cost_head(tmp_path / "cost_head.pt", head, info)
    loaded = load_cost_head(tmp_path)
    z = torch.randn(3, head.shape["latent_dim"])
    torch.testing.assert_close(loaded(z, z), head(z, z))
    with pytest.raises(GapError, match="gap cost-head --run"):
        load_cost_head(tmp_path / "elsewhere")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "cost_head.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(GapError, match="cannot read a cost head"):
        load_cost_head(tmp_path / "broken")


def test_a_head_needs_a_decoder_and_the_models_data(tiny_blocks_dataset):
    config = CostHeadConfig(windows=2, iterations=1, horizon=2, rounds=0, eval_windows=1)
    device = torch.device("cpu")
    inverse = build_model("inverse", ModelConfig())
    data = RunData(30, None, 0.2, 0.0)
    with pytest.raises(GapError, match="needs latent dynamics and a decoder"):
        train_cost_head(inverse, tiny_blocks_dataset, data, config, device, False)
    other = RunData(30, None, 0.2, 0.0, fingerprint="0123456789abcdef")
    with pytest.raises(GapError, match="not the data the model was trained on"):
        train_cost_head(_model(), tiny_blocks_dataset, other, config, device, False)

"""The CEM optimiser: it optimises, it is reproducible, it respects the box and its contract."""

from __future__ import annotations

import pytest
import torch

from gap.planning.cem import (
    CEMConfig,
    action_box,
    cem,
    gather_sequences,
    make_generator,
    random_shooting,
    sample_gaussian,
    sample_uniform,
    select_best,
    select_elites,
)

HORIZON, ACTION_DIM, BATCH = 5, 2, 4
CONFIG = CEMConfig(horizon=HORIZON, samples=1000, elites=10, iterations=3)


def quadratic(targets: torch.Tensor):
    """Cost ``||a - target||^2`` summed over the sequence; ``targets [B, H, A]``."""

    def cost(actions: torch.Tensor) -> torch.Tensor:
        return ((actions - targets.unsqueeze(1)) ** 2).sum(dim=(-1, -2))

    return cost


def random_targets(scale: float = 0.8, seed: int = 1) -> torch.Tensor:
    unit = torch.rand((BATCH, HORIZON, ACTION_DIM), generator=make_generator(seed))
    return (2 * unit - 1) * scale


def test_cem_beats_one_iteration_of_random_shooting_on_a_quadratic():
    targets = random_targets()
    cost = quadratic(targets)
    result = cem(cost, [-1.0] * ACTION_DIM, [1.0] * ACTION_DIM, CONFIG, batch=BATCH, generator=0)
    shooting = random_shooting(
        cost, [-1.0] * ACTION_DIM, [1.0] * ACTION_DIM, horizon=HORIZON, samples=1000, batch=BATCH
    )
    assert result.actions.shape == (BATCH, HORIZON, ACTION_DIM)
    assert result.cost.shape == (BATCH,)
    # Measured: about 0.04 vs 0.9; demand a factor 5 on every problem.
    assert torch.all(result.cost < shooting.cost / 5)
    assert torch.all(result.cost < 0.2)
    assert torch.allclose(result.actions, targets, atol=0.25)


def test_more_iterations_never_hurt():
    cost = quadratic(random_targets())
    costs = []
    for iterations in (1, 2, 3, 5):
        config = CEMConfig(horizon=HORIZON, samples=300, elites=10, iterations=iterations)
        costs.append(cem(cost, [-1.0, -1.0], [1.0, 1.0], config, batch=BATCH).cost)
    for fewer, more in zip(costs, costs[1:], strict=False):
        assert torch.all(more <= fewer)  # same seed: the same first iterations, best-so-far kept


def test_same_seed_reproduces_exactly_and_other_seeds_differ():
    cost = quadratic(random_targets())
    box = ([-1.0, -1.0], [1.0, 1.0])
    first = cem(cost, *box, CONFIG, batch=BATCH, generator=7)
    again = cem(cost, *box, CONFIG, batch=BATCH, generator=make_generator(7))
    other = cem(cost, *box, CONFIG, batch=BATCH, generator=8)
    assert torch.equal(first.actions, again.actions)
    assert torch.equal(first.cost, again.cost)
    assert not torch.equal(first.actions, other.actions)


def test_passed_generator_advances_so_successive_calls_differ():
    cost = quadratic(random_targets())
    generator = make_generator(3)
    one = cem(cost, [-1.0, -1.0], [1.0, 1.0], CONFIG, batch=BATCH, generator=generator)
    two = cem(cost, [-1.0, -1.0], [1.0, 1.0], CONFIG, batch=BATCH, generator=generator)
    assert not torch.equal(one.actions, two.actions)


def test_result_respects_a_per_dimension_box_with_the_optimum_outside():
    low, high = torch.tensor([-0.3, 0.0]), torch.tensor([0.1, 0.5])
    targets = torch.tensor([2.0, -2.0]).expand(BATCH, HORIZON, ACTION_DIM)  # outside the box
    cost = quadratic(targets)
    seen = []

    def recording_cost(actions: torch.Tensor) -> torch.Tensor:
        seen.append(actions)
        return cost(actions)

    result = cem(recording_cost, low, high, CONFIG, batch=BATCH)
    for actions in [*seen, result.actions]:
        assert torch.all(actions >= low) and torch.all(actions <= high)
    # the constrained optimum is the corner (high[0], low[1]) at every step
    gap_to_corner = (result.actions - torch.tensor([0.1, 0.0])).abs()
    assert gap_to_corner.max() < 0.2 and gap_to_corner.mean() < 0.03


def test_returned_cost_is_the_cost_of_the_returned_sequence_and_the_best_seen():
    cost = quadratic(random_targets())
    seen = []

    def recording_cost(actions: torch.Tensor) -> torch.Tensor:
        costs = cost(actions)
        seen.append(costs)
        return costs

    result = cem(recording_cost, [-1.0, -1.0], [1.0, 1.0], CONFIG, batch=BATCH)
    assert len(seen) == CONFIG.iterations
    recomputed = cost(result.actions.unsqueeze(1)).squeeze(1)
    torch.testing.assert_close(result.cost, recomputed)
    best_seen = torch.stack(seen).amin(dim=(0, 2))
    assert torch.equal(result.cost, best_seen)


def test_random_shooting_is_argmin_over_the_first_uniform_iteration():
    cost = quadratic(random_targets())
    low, high = action_box([-1.0, -1.0], [1.0, 1.0])
    result = random_shooting(cost, low, high, horizon=HORIZON, samples=50, batch=BATCH, generator=5)
    candidates = sample_uniform(BATCH, 50, HORIZON, low, high, make_generator(5))
    index = select_best(cost(candidates))
    assert torch.equal(result.actions, gather_sequences(candidates, index))


def test_selection_helpers():
    costs = torch.tensor([[3.0, float("nan"), 1.0, 2.0], [0.5, 0.1, float("nan"), 0.2]])
    assert select_best(costs).tolist() == [2, 1]
    assert select_elites(costs, 2).tolist() == [[2, 3], [1, 3]]
    actions = torch.arange(2 * 4 * 1 * 1, dtype=torch.float32).reshape(2, 4, 1, 1)
    assert gather_sequences(actions, torch.tensor([2, 1])).flatten().tolist() == [2.0, 5.0]
    picked = gather_sequences(actions, torch.tensor([[0, 3], [1, 2]]))
    assert picked.shape == (2, 2, 1, 1)
    assert picked.flatten().tolist() == [0.0, 3.0, 5.0, 6.0]


def test_gaussian_samples_follow_the_fit_and_are_clipped():
    low, high = action_box([-1.0], [1.0])
    mean = torch.tensor([0.2, 0.95]).reshape(2, 1, 1)
    std = torch.full((2, 1, 1), 0.1)
    samples = sample_gaussian(mean, std, 20000, low, high, make_generator(0))
    assert samples.shape == (2, 20000, 1, 1)
    assert torch.all(samples <= 1.0) and torch.all(samples >= -1.0)
    assert abs(samples[0].mean().item() - 0.2) < 0.01
    assert abs(samples[0].std().item() - 0.1) < 0.01
    assert (samples[1] == 1.0).float().mean().item() > 0.2  # the clipped tail piles up at the edge


def test_nan_costs_are_never_chosen():
    def cost(actions: torch.Tensor) -> torch.Tensor:
        costs = actions.sum(dim=(-1, -2))
        return torch.where(actions[..., 0, 0] > 0, torch.full_like(costs, float("nan")), costs)

    result = cem(cost, [-1.0], [1.0], CEMConfig(horizon=2, samples=64, elites=4), batch=3)
    assert torch.all(torch.isfinite(result.cost))
    assert torch.all(result.actions[:, 0, 0] <= 0)


def test_invalid_use_is_rejected():
    with pytest.raises(ValueError, match="elites"):
        CEMConfig(samples=5, elites=10)
    with pytest.raises(ValueError, match="iterations"):
        CEMConfig(iterations=0)
    with pytest.raises(ValueError, match="low > high"):
        action_box([1.0], [0.0])
    with pytest.raises(ValueError, match="shape"):
        cem(lambda a: a.sum(dim=(-1, -2))[:, :3], [-1.0], [1.0], CEMConfig(samples=8, elites=2))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_runs_on_cuda_with_a_cuda_generator():
    targets = random_targets().cuda()
    low, high = action_box([-1.0] * ACTION_DIM, [1.0] * ACTION_DIM, device="cuda")
    result = cem(quadratic(targets), low, high, CONFIG, batch=BATCH, generator=0)
    again = cem(quadratic(targets), low, high, CONFIG, batch=BATCH, generator=0)
    assert result.actions.device.type == "cuda"
    assert torch.equal(result.actions, again.actions)
    assert torch.all(result.cost < 0.2)

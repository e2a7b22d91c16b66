"""Theorem 1 as properties, the 2-D navigation study built on the planner, and its command."""

from __future__ import annotations

import argparse
import csv
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gap.commands import theorem as theorem_command
from gap.errors import GapError
from gap.experiments import theorem
from gap.experiments.theorem import (
    NavigationTask,
    StudyConfig,
    decile_index,
    is_eps_optimal,
    run_study,
    theorem_bounds,
)
from gap.planning.cem import action_box, make_generator, sample_uniform, select_best
from gap.stats import mcnemar_exact, wilson_interval

# ---------------------------------------------------------------- Theorem 1 as properties

costs_strategy = st.lists(
    st.floats(0.0, 100.0, allow_nan=False, allow_subnormal=False), min_size=1, max_size=30
)
eps_strategy = st.floats(1e-3, 10.0, allow_nan=False)


@st.composite
def predictions_within_the_bounds(draw):
    """True costs, eps, and predictions built to satisfy both of the theorem's bounds."""
    true = draw(costs_strategy)
    eps = draw(eps_strategy)
    best = min(range(len(true)), key=true.__getitem__)
    predicted = []
    for i, cost in enumerate(true):
        if i == best:
            predicted.append(cost + draw(st.floats(-0.99, 0.99)) * eps)
        elif cost > true[best] + eps:
            slack = (cost - true[best]) - eps
            predicted.append(cost + draw(st.floats(-0.99, 0.99)) * slack)
        else:  # within eps of the best: the theorem leaves these unbounded
            predicted.append(draw(st.floats(-1000.0, 1000.0)))
    return (
        torch.tensor(true, dtype=torch.float64),
        torch.tensor(predicted, dtype=torch.float64),
        eps,
    )


@settings(max_examples=300, deadline=None)
@given(predictions_within_the_bounds())
def test_argmin_is_eps_optimal_whenever_both_bounds_hold(case):
    true, predicted, eps = case
    first, second = theorem_bounds(true, predicted, eps)
    assert bool(first) and bool(second)
    chosen = select_best(predicted)  # the planner's own selection
    assert bool(is_eps_optimal(true, chosen, eps))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 20), st.integers(-20, 40)), min_size=1, max_size=8),
    st.integers(1, 6),
)
def test_theorem_as_an_implication_on_arbitrary_predictions(pairs, eps):
    """Integer grids hit ties and the bounds' edges; whenever both bounds hold, it is optimal."""
    true = torch.tensor([float(c) for c, _ in pairs])
    predicted = torch.tensor([float(p) for _, p in pairs])
    first, second = theorem_bounds(true, predicted, float(eps))
    if bool(first) and bool(second):
        assert bool(is_eps_optimal(true, select_best(predicted), float(eps)))


def test_violating_the_first_bound_alone_breaks_eps_optimality():
    eps = 0.1
    true = torch.tensor([0.0, 0.5, 1.0])
    predicted = torch.tensor([0.7, 0.5, 1.0])  # best overestimated by 0.7 > eps; others exact
    first, second = theorem_bounds(true, predicted, eps)
    assert not bool(first) and bool(second)
    chosen = select_best(predicted)
    assert int(chosen) == 1
    assert not bool(is_eps_optimal(true, chosen, eps))


def test_violating_the_second_bound_alone_breaks_eps_optimality():
    eps = 0.1
    true = torch.tensor([0.0, 0.5, 1.0])
    predicted = torch.tensor([0.05, 0.5, -0.2])  # the worst underestimated by 1.2 > 0.9
    first, second = theorem_bounds(true, predicted, eps)
    assert bool(first) and not bool(second)
    assert not bool(is_eps_optimal(true, select_best(predicted), eps))


def test_bounds_are_checked_per_problem_in_a_batch():
    true = torch.tensor([[0.0, 0.5, 1.0], [0.0, 0.5, 1.0]])
    predicted = torch.tensor([[0.05, 0.5, 1.0], [0.7, 0.5, 1.0]])
    first, second = theorem_bounds(true, predicted, 0.1)
    assert first.tolist() == [True, False] and second.tolist() == [True, True]
    assert is_eps_optimal(true, select_best(predicted), 0.1).tolist() == [True, False]


def test_theorem_holds_on_the_study_own_cost_noise():
    """Cost noise of the study, then Theorem 1 checked on each trial where its bounds hold."""
    task = NavigationTask()
    generator = make_generator(0)
    trials, candidates = 400, 100
    goals = torch.rand((trials, 2), generator=generator)
    low, high = action_box(*task.action_box())
    actions = sample_uniform(trials, candidates, task.horizon, low, high, generator)
    true = task.cost(task.rollout(actions), goals)
    noise = 0.05 * (2 * torch.rand(true.shape, generator=generator) - 1)
    predicted = true + noise * (decile_index(true) >= 1)  # every decile but the best
    first, second = theorem_bounds(true, predicted, 0.05)
    holds = first & second
    assert holds.any()
    assert torch.all(is_eps_optimal(true, select_best(predicted), 0.05)[holds])


# ---------------------------------------------------------------- statistics and pieces


@pytest.mark.parametrize(
    "successes, trials, expected",
    # Newcombe (1998), Statistics in Medicine 17:857, Table I, method 3 (Wilson score)
    [
        (81, 263, (0.2553, 0.3662)),
        (15, 148, (0.0624, 0.1605)),
        (0, 20, (0.0, 0.1611)),
        (1, 29, (0.0061, 0.1718)),
        (5, 10, (0.2366, 0.7634)),
    ],
)
def test_wilson_interval_matches_published_values(successes, trials, expected):
    low, high = wilson_interval(successes, trials)
    assert low == pytest.approx(expected[0], abs=5e-5)
    assert high == pytest.approx(expected[1], abs=5e-5)


def test_wilson_interval_edges():
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(1.96**2 / (10 + 1.96**2))
    low, high = wilson_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(10 / (10 + 1.96**2))
    with pytest.raises(ValueError):
        wilson_interval(3, 0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_exact_mcnemar_is_the_two_sided_binomial_tail_of_the_discordant_trials():
    def by_hand(smaller, discordant):  # 2 P(X <= smaller), X ~ Binomial(discordant, 1/2)
        tail = sum(math.comb(discordant, i) for i in range(smaller + 1)) / 2**discordant
        return min(1.0, 2 * tail)

    for only_first, only_second in ((0, 10), (8, 17), (5, 34), (0, 39), (3, 4)):
        expected = by_hand(min(only_first, only_second), only_first + only_second)
        assert mcnemar_exact(only_first, only_second) == pytest.approx(expected, rel=1e-9)
        assert mcnemar_exact(only_second, only_first) == mcnemar_exact(only_first, only_second)
    assert mcnemar_exact(0, 10) == pytest.approx(2 / 1024)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(6, 6) == 1.0
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 3)


def test_deciles_rank_by_true_cost():
    costs = torch.randperm(100, generator=make_generator(2)).float().unsqueeze(0)
    deciles = decile_index(costs)
    assert torch.equal(deciles, (costs // 10).long())
    assert torch.bincount(deciles[0]).tolist() == [10] * 10


def test_rollout_clips_to_the_walls_and_noise_propagates():
    task = NavigationTask(horizon=3, max_action=0.2)
    actions = torch.tensor([[0.2, 0.2], [0.2, 0.2], [0.2, 0.2]])
    assert torch.allclose(task.rollout(actions), torch.tensor([1.0, 1.0]))
    noise = torch.tensor([[0.01, 0.0], [0.01, 0.0], [0.01, 0.0]])
    still = torch.zeros(3, 2)
    assert torch.allclose(task.rollout(still, noise), torch.tensor([0.53, 0.5]))
    goals = torch.tensor([[0.5, 0.9]])
    assert torch.allclose(task.cost(torch.tensor([[[0.5, 0.5]]]), goals), torch.tensor([[0.4]]))


# ---------------------------------------------------------------- the study


@pytest.fixture(scope="module")
def small_study():
    config = StudyConfig(trials=300, eps=(0.01, 0.5), seed=0)
    return config, run_study(config, threads=1)


def test_study_rows_and_reference(small_study):
    config, rows = small_study
    assert len(rows) == 1 + 2 * len(config.eps) * 10
    reference = rows[0]
    assert reference.mode == "reference" and reference.decile is None
    assert reference.rate > 0.85  # the noise-free planner succeeds most of the time
    assert all(r.trials == 300 and 0 <= r.successes <= 300 for r in rows)


def test_study_has_the_paper_shape(small_study):
    _, rows = small_study
    rate = {(r.mode, r.eps, r.decile): r.rate for r in rows}
    reference = rows[0].rate
    for mode in ("cost", "state"):
        # large noise on the best decile hurts far more than on the worst decile
        assert rate[(mode, 0.5, 0)] < rate[(mode, 0.5, 9)] - 0.3
        # barely-there noise barely matters anywhere
        assert all(abs(rate[(mode, 0.01, d)] - reference) < 0.05 for d in range(10))
    # even eps = 0.5 rarely pulls a worst-decile cost below the best one
    assert rate[("cost", 0.5, 9)] > reference - 0.02


def test_study_reproduces_with_its_seed():
    config = StudyConfig(trials=50, eps=(0.2,), seed=3)
    before = torch.get_num_threads()
    first = run_study(config, threads=1)
    assert torch.get_num_threads() == before  # restored
    assert run_study(config, threads=1) == first
    assert run_study(StudyConfig(trials=50, eps=(0.2,), seed=4), threads=1) != first


def test_study_config_rejects_nonsense():
    with pytest.raises(ValueError, match="trials"):
        StudyConfig(trials=0)
    with pytest.raises(ValueError, match="candidates"):
        StudyConfig(candidates=5)
    with pytest.raises(ValueError, match="eps"):
        StudyConfig(eps=(0.1, -1.0))
    with pytest.raises(ValueError, match="horizon"):
        NavigationTask(horizon=0)


# ---------------------------------------------------------------- the command


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    theorem_command.configure_parser(parser)
    return parser.parse_args(list(argv))


def test_command_writes_csv_and_png(tmp_path, capsys):
    out = tmp_path / "nested" / "theorem"
    code = theorem_command.run(parse("--trials", "40", "--out", str(out), "--eps", "0.1", "0.3"))
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == ["theorem.csv", "theorem.png"]  # no temp left
    with open(out / "theorem.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == list(theorem.CSV_FIELDS)
    assert len(rows) == 1 + 2 * 2 * 10
    assert rows[0]["mode"] == "reference" and rows[0]["decile"] == "none"
    assert {r["decile"] for r in rows[1:]} == {f"{10 * d}-{10 * d + 10}" for d in range(10)}
    for row in rows:
        successes, trials = int(row["successes"]), int(row["trials"])
        assert float(row["rate"]) == pytest.approx(successes / trials, abs=1e-4)
        low, high = wilson_interval(successes, trials)
        assert float(row["ci_low"]) == pytest.approx(low, abs=1e-4)
        assert float(row["ci_high"]) == pytest.approx(high, abs=1e-4)
        assert math.isfinite(float(row["eps"]))
    assert (out / "theorem.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "no noise:" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--trials", "0"], "trials"),
        (["--candidates", "3"], "candidates"),
        (["--eps", "0"], "eps"),
        (["--horizon", "0"], "horizon"),
    ],
)
def test_command_reports_bad_options_as_one_line(tmp_path, argv, message):
    with pytest.raises(GapError, match=message) as raised:
        theorem_command.run(parse("--out", str(tmp_path / "out"), *argv))
    assert "\n" not in str(raised.value)
    assert not (tmp_path / "out").exists()


def test_command_refuses_an_out_that_is_a_file(tmp_path):
    target = tmp_path / "taken"
    target.write_text("keep me")
    with pytest.raises(GapError, match="not a folder"):
        theorem_command.run(parse("--trials", "5", "--out", str(target)))
    assert target.read_text() == "keep me"

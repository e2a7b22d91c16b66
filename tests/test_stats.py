"""The comparison of two configurations over their training runs (`gap compare --against`)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gap.stats import compare_runs


def brute_force_p(first: list[float], second: list[float]) -> float:
    """Two-sided permutation p of the difference in means, over every split of the runs."""
    pooled, size = np.array(first + second), len(first)
    observed = np.mean(first) - np.mean(second)
    null = []
    for chosen in itertools.combinations(range(len(pooled)), size):
        mask = np.zeros(len(pooled), bool)
        mask[list(chosen)] = True
        null.append(pooled[mask].mean() - pooled[~mask].mean())
    null = np.array(null)
    tolerance = 1e-12
    greater, less = np.mean(null >= observed - tolerance), np.mean(null <= observed + tolerance)
    return min(1.0, 2 * min(greater, less))


@pytest.mark.parametrize(
    "first, second",
    [([0.65, 0.45, 0.60], [0.41, 0.47, 0.47]), ([0.2, 0.9, 0.5, 0.7], [0.1, 0.3, 0.35])],
)
def test_compare_runs_is_the_exact_permutation_test_over_runs(first, second):
    result = compare_runs(first, second)
    assert result.p_value == pytest.approx(brute_force_p(first, second), abs=1e-9)
    assert result.difference == pytest.approx(np.mean(first) - np.mean(second))
    low, high = result.interval
    assert -1 <= low <= result.difference <= high <= 1
    assert compare_runs(first, second).interval == result.interval  # seeded
    swapped = compare_runs(second, first)
    assert swapped.p_value == pytest.approx(result.p_value)
    assert swapped.difference == pytest.approx(-result.difference)


def test_three_runs_against_three_cannot_go_below_p_one_tenth():
    result = compare_runs([1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    assert result.difference == 1.0
    assert result.p_value == pytest.approx(0.1) == result.smallest_p  # 2 of the 20 splits
    same = compare_runs([0.5, 0.5], [0.5, 0.5])
    assert same.p_value == 1.0 and same.interval == (0.0, 0.0)


def test_compare_runs_refuses_single_runs_and_rates_outside_zero_one():
    with pytest.raises(ValueError, match="at least two runs"):
        compare_runs([0.5], [0.4, 0.3])
    with pytest.raises(ValueError, match=r"lie in \[0, 1\]"):
        compare_runs([0.5, 1.2], [0.4, 0.3])

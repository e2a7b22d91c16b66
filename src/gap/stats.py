"""Small statistics shared by the experiments: standard errors, confidence intervals for
success rates and the tests that compare planners: paired on the same trials, or over
training runs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def standard_error(values: np.ndarray) -> float:
    """The standard error of the mean of ``values`` (0 for fewer than two)."""
    return float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval for a binomial rate (``z = 1.96``: 95 %); unlike the normal
    approximation it stays inside [0, 1] and is sensible at 0 or ``trials`` successes."""
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    if z <= 0:
        raise ValueError(f"z must be positive, got {z}")
    rate = successes / trials
    z2n = z * z / trials
    centre = (rate + z2n / 2) / (1 + z2n)
    half = z * math.sqrt(rate * (1 - rate) / trials + z2n / (4 * trials)) / (1 + z2n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(only_first: int, only_second: int) -> float:
    """Two-sided exact McNemar p-value for two planners run on the same trials: a binomial
    test of the discordant pairs ``only_first`` and ``only_second`` (the trials only one of
    them solved), each a fair coin under the null."""
    if only_first < 0 or only_second < 0:
        raise ValueError(f"counts must be non-negative, got {only_first} and {only_second}")
    from scipy.stats import binomtest  # scipy.stats takes a while to import; only here

    discordant = only_first + only_second
    if discordant == 0:
        return 1.0
    return float(binomtest(only_first, discordant, 0.5).pvalue)


@dataclass(frozen=True)
class RunsComparison:
    """Two configurations, each trained several times (seeds), compared over the runs.

    Each run's success rate is one observation, so the spread between training runs, which
    a paired test on one run of each cannot see, is in the interval and the p-value.
    """

    mean_first: float
    mean_second: float
    interval: tuple[float, float]  # 95 % bootstrap interval of mean_first - mean_second
    p_value: float  # two-sided exact permutation test of the runs' labels
    smallest_p: float  # the smallest two-sided p that this many runs can give

    @property
    def difference(self) -> float:
        return self.mean_first - self.mean_second


def compare_runs(
    first: Sequence[float], second: Sequence[float], resamples: int = 10_000, seed: int = 0
) -> RunsComparison:
    """Compare the mean success rate of two groups of training runs (two or more each).

    The p-value is scipy's exact permutation test of the difference in means over every
    split of the runs into groups of these sizes; the interval is scipy's percentile
    bootstrap over the runs, resampled within each group (``seed`` fixes it).
    """
    if len(first) < 2 or len(second) < 2:
        raise ValueError(f"each group needs at least two runs, got {len(first)} and {len(second)}")
    rates = [np.asarray(group, dtype=float) for group in (first, second)]
    if any(((group < 0) | (group > 1)).any() for group in rates):
        raise ValueError("success rates must lie in [0, 1]")
    from scipy.stats import bootstrap, permutation_test  # slow import, only here

    def difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(a, axis=axis) - np.mean(b, axis=axis)

    test = permutation_test(
        rates, difference, permutation_type="independent", n_resamples=np.inf, vectorized=True
    )
    if np.ptp(np.concatenate(rates)) == 0:  # every run alike: no spread to resample
        interval = (0.0, 0.0)
    else:
        boot = bootstrap(
            rates,
            difference,
            n_resamples=resamples,
            method="percentile",
            vectorized=True,
            rng=np.random.default_rng(seed),
        )
        interval = (float(boot.confidence_interval.low), float(boot.confidence_interval.high))
    splits = math.comb(len(first) + len(second), len(first))
    return RunsComparison(
        mean_first=float(rates[0].mean()),
        mean_second=float(rates[1].mean()),
        interval=interval,
        p_value=float(min(1.0, test.pvalue)),
        smallest_p=min(1.0, 2 / splits),
    )

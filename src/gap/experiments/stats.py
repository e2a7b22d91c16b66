"""Small statistics shared by the experiments: confidence intervals for success rates and
the paired test of two planners on the same trials."""

from __future__ import annotations

import math


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval for a binomial rate; ``z = 1.96`` gives 95 %.

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0 or ``trials``
    successes.
    """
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
    """Two-sided exact McNemar p-value for two planners run on the same trials.

    ``only_first`` and ``only_second`` count the trials that only one of them solved (the
    discordant pairs); trials both or neither solved carry no information about which is
    better. Under the null each discordant trial is a fair coin, so this is a binomial test.
    """
    if only_first < 0 or only_second < 0:
        raise ValueError(f"counts must be non-negative, got {only_first} and {only_second}")
    from scipy.stats import binomtest  # scipy.stats takes a while to import; only here

    discordant = only_first + only_second
    if discordant == 0:
        return 1.0
    return float(binomtest(only_first, discordant, 0.5).pvalue)

"""The cross-entropy method (CEM): the one action-sequence optimiser the library uses.

It minimises a batched cost over action sequences inside an action box. It solves ``B``
independent problems at once: ``cost_fn`` maps candidates ``[B, N, H, A]`` to costs ``[B, N]``.
The first iteration samples uniformly in the box (as the authors' code does; the paper writes
N(0, 1)). Each later iteration samples from a Gaussian fitted to that problem's elites (a
mean and std per time step and action dimension), clipped to the box. The result is the
lowest-cost sequence seen over all iterations, per problem. Random shooting is CEM with one
iteration.

Everything runs on the device of the action box. A ``torch.Generator`` (or an int seed that
builds one) drives all sampling, so a call reproduces exactly. The random numbers are drawn for
the whole batch at once, so a problem's result depends on the batch it was solved in, not only
on the seed.

The building blocks (:func:`sample_uniform`, :func:`sample_gaussian`, :func:`select_best`,
:func:`select_elites`, :func:`gather_sequences`) are public, so that a study with a custom
cost (the Theorem 1 study adds noise to it) samples and selects with the planner's code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

CostFn = Callable[[Tensor], Tensor]
"""Maps action sequences ``[B, N, H, A]`` to costs ``[B, N]`` (lower is better)."""


@dataclass(frozen=True)
class CEMConfig:
    """CEM settings; the defaults are the paper's planner (§3 of SPEC.md)."""

    horizon: int = 15
    samples: int = 1000
    elites: int = 10
    iterations: int = 3

    def __post_init__(self) -> None:
        for name in ("horizon", "samples", "elites", "iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"CEMConfig.{name} must be a positive integer, got {value!r}")
        if self.elites > self.samples:
            raise ValueError(f"CEMConfig.elites ({self.elites}) exceeds samples ({self.samples})")


@dataclass(frozen=True)
class CEMResult:
    """The best sequence found per problem and the cost ``cost_fn`` gave it."""

    actions: Tensor  # [B, H, A]
    cost: Tensor  # [B]


def action_box(
    low: Tensor | Sequence[float] | float,
    high: Tensor | Sequence[float] | float,
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> tuple[Tensor, Tensor]:
    """Return the box as two 1-D tensors ``[A]`` on one device; checks ``low <= high``."""
    if dtype is None:
        dtype = low.dtype if isinstance(low, Tensor) and low.is_floating_point() else torch.float32
    if device is None:
        device = low.device if isinstance(low, Tensor) else "cpu"
    lo = torch.as_tensor(low, dtype=dtype, device=device).reshape(-1)
    hi = torch.as_tensor(high, dtype=dtype, device=device).reshape(-1)
    if lo.shape != hi.shape:
        raise ValueError(
            f"action box bounds differ in shape: {tuple(lo.shape)} vs {tuple(hi.shape)}"
        )
    if not bool(torch.all(lo <= hi)):
        raise ValueError("action box has low > high in some dimension")
    return lo, hi


def make_generator(seed: int, device: torch.device | str = "cpu") -> torch.Generator:
    """A fresh generator on ``device`` seeded with ``seed``."""
    return torch.Generator(device=device).manual_seed(int(seed))


def sample_uniform(
    batch: int, samples: int, horizon: int, low: Tensor, high: Tensor, generator: torch.Generator
) -> Tensor:
    """``[batch, samples, horizon, A]`` sequences uniform in the box ``[low, high]``."""
    shape = (batch, samples, horizon, low.numel())
    unit = torch.rand(shape, generator=generator, device=low.device, dtype=low.dtype)
    return low + (high - low) * unit


def sample_gaussian(
    mean: Tensor, std: Tensor, samples: int, low: Tensor, high: Tensor, generator: torch.Generator
) -> Tensor:
    """``samples`` draws from ``N(mean, std^2)`` per problem (``mean, std: [B, H, A]``), clipped."""
    shape = (mean.shape[0], samples, *mean.shape[1:])
    normal = torch.randn(shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return torch.clamp(mean.unsqueeze(1) + std.unsqueeze(1) * normal, min=low, max=high)


def _nan_to_inf(costs: Tensor) -> Tensor:
    return torch.where(torch.isnan(costs), torch.full_like(costs, float("inf")), costs)


def select_best(costs: Tensor) -> Tensor:
    """Index of the lowest cost along the last dim (NaN counts as +inf): ``[..., N] -> [...]``."""
    return torch.argmin(_nan_to_inf(costs), dim=-1)


def select_elites(costs: Tensor, count: int) -> Tensor:
    """Indices of the ``count`` lowest costs, best first (NaN as +inf): ``[B, N] -> [B, K]``."""
    return torch.topk(_nan_to_inf(costs), count, dim=-1, largest=False, sorted=True).indices


def gather_sequences(actions: Tensor, indices: Tensor) -> Tensor:
    """Pick sequences per problem: ``actions [B, N, H, A]`` with ``indices [B]`` -> ``[B, H, A]``,
    or with ``indices [B, K]`` -> ``[B, K, H, A]``."""
    batch = torch.arange(actions.shape[0], device=actions.device)
    if indices.dim() == 1:
        return actions[batch, indices]
    return actions[batch.unsqueeze(1), indices]


def cem(
    cost_fn: CostFn,
    low: Tensor | Sequence[float] | float,
    high: Tensor | Sequence[float] | float,
    config: CEMConfig | None = None,
    *,
    batch: int = 1,
    generator: torch.Generator | int = 0,
) -> CEMResult:
    """Minimise ``cost_fn`` over ``batch`` independent problems with CEM.

    ``low``/``high`` give the action box (tensors set the device and dtype). ``config`` defaults
    to ``CEMConfig()``. ``generator`` is a ``torch.Generator`` on the box's device, or an int seed
    for a fresh one. Runs without gradients.
    """
    config = config or CEMConfig()
    lo, hi = action_box(low, high)
    if isinstance(generator, int):
        generator = make_generator(generator, lo.device)
    horizon, samples = config.horizon, config.samples
    best_cost = torch.full((batch,), float("inf"), device=lo.device, dtype=lo.dtype)
    best_actions = torch.zeros((batch, horizon, lo.numel()), device=lo.device, dtype=lo.dtype)
    with torch.no_grad():
        actions = sample_uniform(batch, samples, horizon, lo, hi, generator)
        for iteration in range(config.iterations):
            costs = cost_fn(actions)
            if costs.shape != (batch, samples):
                raise ValueError(
                    f"cost_fn returned shape {tuple(costs.shape)}, expected {(batch, samples)}"
                )
            costs = _nan_to_inf(costs.to(lo.dtype))
            index = select_best(costs)
            cost = costs.gather(1, index.unsqueeze(1)).squeeze(1)
            better = (cost < best_cost) | (iteration == 0)  # all-inf costs still pick one
            best_cost = torch.where(better, cost, best_cost)
            chosen = gather_sequences(actions, index)
            best_actions = torch.where(better[:, None, None], chosen, best_actions)
            if iteration + 1 < config.iterations:
                elites = gather_sequences(actions, select_elites(costs, config.elites))
                mean, std = elites.mean(dim=1), elites.std(dim=1, correction=0)
                actions = sample_gaussian(mean, std, samples, lo, hi, generator)
    return CEMResult(actions=best_actions, cost=best_cost)


def random_shooting(
    cost_fn: CostFn,
    low: Tensor | Sequence[float] | float,
    high: Tensor | Sequence[float] | float,
    *,
    horizon: int,
    samples: int,
    batch: int = 1,
    generator: torch.Generator | int = 0,
) -> CEMResult:
    """The best of ``samples`` uniform sequences: CEM with a single iteration."""
    config = CEMConfig(horizon=horizon, samples=samples, elites=1, iterations=1)
    return cem(cost_fn, low, high, config, batch=batch, generator=generator)

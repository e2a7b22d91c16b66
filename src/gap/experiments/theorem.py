"""The Theorem 1 study (paper §3.3, Fig. 2): where model error hurts a planner.

A point in the walled unit square starts at ``(0.5, 0.5)``, the goal is uniform in
``[0, 1]^2``, and the true dynamics are ``s' = clip(s + a, 0, 1)`` with ``a in [-0.2, 0.2]^2``
over 10 steps. The planner is random shooting (:func:`gap.planning.cem.random_shooting`):
N = 100 uniform sequences, the lowest predicted cost picked by the planner's
:func:`~gap.planning.cem.select_best`; a trial succeeds when the chosen sequence, run in the
true dynamics, ends within 0.1 of the goal. The candidates are ranked by the true cost
``||s_T - s_g||`` into deciles, and for one decile at a time noise ``U(-eps, eps)`` goes on
the predicted cost (mode ``cost``, ``c_hat = c* + alpha``: Theorem 1's setting) or on every
predicted state (mode ``state``, ``s_hat' = clip(s_hat + a, 0, 1) + alpha`` per step and
coordinate, fed into the next prediction as in a noisy learned model).

Noise is drawn with common random numbers: one ``U(-1, 1)`` draw per trial and candidate
(per step and coordinate for states), scaled by ``eps`` and masked to the decile, so every
setting sees the same goals, candidates and noise pattern. :func:`theorem_bounds` and
:func:`is_eps_optimal` check the theorem itself (``tests/test_theorem.py``); docs/theorem.md
has the set-up and the measurements.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from gap.files import atomic_open
from gap.planning.cem import make_generator, random_shooting, select_best
from gap.stats import wilson_interval
from gap.viz.files import save_figure

MODES = ("cost", "state")
REFERENCE = "reference"
DEFAULT_EPS = (0.01, 0.1, 0.2, 0.5)
DECILES = 10
CHUNK_TRIALS = 5000  # trials processed together; bounds memory for large --trials


@dataclass(frozen=True)
class NavigationTask:
    """2-D point navigation in the walled unit square with the true (known) dynamics."""

    start: tuple[float, float] = (0.5, 0.5)
    horizon: int = 10
    max_action: float = 0.2
    success_radius: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon!r}")
        if not (math.isfinite(self.max_action) and self.max_action > 0):
            raise ValueError(f"max action must be positive, got {self.max_action}")
        if not (math.isfinite(self.success_radius) and self.success_radius > 0):
            raise ValueError(f"success radius must be positive, got {self.success_radius}")

    def action_box(self) -> tuple[list[float], list[float]]:
        return [-self.max_action] * 2, [self.max_action] * 2

    def rollout(self, actions: Tensor, noise: Tensor | None = None) -> Tensor:
        """Final state after ``actions [..., H, 2]`` from the start; ``noise [..., H, 2]`` is
        added to each predicted state (and so feeds into the next step)."""
        state = torch.tensor(self.start, dtype=actions.dtype, device=actions.device)
        state = state.expand(*actions.shape[:-2], 2)
        for h in range(actions.shape[-2]):
            state = torch.clamp(state + actions[..., h, :], 0.0, 1.0)
            if noise is not None:
                state = state + noise[..., h, :]
        return state

    @staticmethod
    def cost(final_states: Tensor, goals: Tensor) -> Tensor:
        """The paper's final cost ``||s_T - s_g||``; ``goals [T, 2]`` against ``[T, ..., 2]``."""
        goals = goals.reshape(goals.shape[0], *([1] * (final_states.dim() - 2)), 2)
        return torch.linalg.vector_norm(final_states - goals, dim=-1)


@dataclass(frozen=True)
class StudyConfig:
    """One run of the study: ``trials`` goals per setting, ``candidates`` sequences per trial."""

    trials: int = 500
    candidates: int = 100
    eps: tuple[float, ...] = DEFAULT_EPS
    seed: int = 0
    task: NavigationTask = field(default_factory=NavigationTask)

    def __post_init__(self) -> None:
        if not isinstance(self.trials, int) or self.trials < 1:
            raise ValueError(f"trials must be a positive integer, got {self.trials!r}")
        if not isinstance(self.candidates, int) or self.candidates < DECILES:
            raise ValueError(f"candidates must be at least {DECILES}, got {self.candidates!r}")
        if not self.eps:
            raise ValueError("give at least one eps value")
        if any(not (math.isfinite(e) and e > 0) for e in self.eps):
            raise ValueError(f"eps values must be positive and finite, got {list(self.eps)}")
        if len(set(self.eps)) != len(self.eps):
            raise ValueError(f"eps values must be distinct, got {list(self.eps)}")


@dataclass(frozen=True)
class StudyRow:
    """Success count of one setting; ``decile`` is None for the noise-free reference."""

    mode: str
    eps: float
    decile: int | None
    trials: int
    successes: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)

    @property
    def decile_label(self) -> str:
        return "none" if self.decile is None else decile_label(self.decile)


def decile_label(decile: int) -> str:
    return f"{10 * decile}-{10 * decile + 10}"


def decile_index(true_costs: Tensor) -> Tensor:
    """Decile ``0..9`` of each candidate by true cost within its trial (0 = the best 10 %)."""
    n = true_costs.shape[-1]
    order = torch.argsort(true_costs, dim=-1, stable=True)
    ranks = torch.empty_like(order)
    ranks.scatter_(-1, order, torch.arange(n, device=order.device).expand_as(order))
    return ranks * DECILES // n


def theorem_bounds(true_costs: Tensor, predicted: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Theorem 1's two conditions per problem (last dim = candidates).

    First: ``|c*_1 - c_hat_1| < eps`` for the best sequence. Second:
    ``|c*_i - c_hat_i| < (c*_i - c*_1) - eps`` for every ``i`` with ``c*_i > c*_1 + eps``.
    """
    best = select_best(true_costs).unsqueeze(-1)
    best_cost = true_costs.gather(-1, best)
    error = (true_costs - predicted).abs()
    first = error.gather(-1, best).squeeze(-1) < eps
    suboptimal = true_costs > best_cost + eps
    second = (~suboptimal | (error < (true_costs - best_cost) - eps)).all(dim=-1)
    return first, second


def is_eps_optimal(true_costs: Tensor, chosen: Tensor, eps: float) -> Tensor:
    """Whether the chosen candidate's true cost is within ``eps`` of the best, per problem."""
    chosen_cost = true_costs.gather(-1, chosen.unsqueeze(-1)).squeeze(-1)
    return chosen_cost <= true_costs.min(dim=-1).values + eps


@dataclass(frozen=True)
class _Chunk:
    """The shared randomness of a block of trials: goals, candidate seed, base noise."""

    goals: Tensor  # [T, 2]
    candidate_seed: int
    cost_noise: Tensor  # [T, N] in U(-1, 1)
    state_noise: Tensor  # [T, N, H, 2] in U(-1, 1)


def _chunks(config: StudyConfig, generator: torch.Generator) -> Iterator[_Chunk]:
    n, h = config.candidates, config.task.horizon
    for first in range(0, config.trials, CHUNK_TRIALS):
        t = min(CHUNK_TRIALS, config.trials - first)
        goals = torch.rand((t, 2), generator=generator)
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        cost_noise = 2 * torch.rand((t, n), generator=generator) - 1
        state_noise = 2 * torch.rand((t, n, h, 2), generator=generator) - 1
        yield _Chunk(goals, seed, cost_noise, state_noise)


def _successes(
    config: StudyConfig, chunk: _Chunk, mode: str, eps: float, decile: int | None
) -> int:
    """Plan every trial of ``chunk`` under one noise setting, execute, count successes."""
    task = config.task

    def predicted_cost(actions: Tensor) -> Tensor:
        true_cost = task.cost(task.rollout(actions), chunk.goals)
        if mode == REFERENCE:
            return true_cost
        in_decile = (decile_index(true_cost) == decile).to(actions.dtype)
        if mode == "cost":
            return true_cost + eps * in_decile * chunk.cost_noise
        noise = eps * in_decile[..., None, None] * chunk.state_noise
        return task.cost(task.rollout(actions, noise), chunk.goals)

    low, high = task.action_box()
    plan = random_shooting(
        predicted_cost,
        low,
        high,
        horizon=task.horizon,
        samples=config.candidates,
        batch=chunk.goals.shape[0],
        generator=chunk.candidate_seed,
    )
    final = task.rollout(plan.actions)  # execute the chosen sequences in the true dynamics
    reached = task.cost(final, chunk.goals) <= task.success_radius
    return int(reached.sum())


def run_study(
    config: StudyConfig, progress: bool = False, threads: int | None = None
) -> list[StudyRow]:
    """Run the reference and every (mode, eps, decile) setting; one row each.

    ``threads`` sets torch's intra-op threads for the run, then restores them (None: leave them).
    The command uses 1. The tensors are small (50k candidates per op), and on a shared 2-core
    machine two OpenMP threads waiting for a busy core ran 5-10x slower than one (measured).
    """
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    settings: list[tuple[str, float, int | None]] = [(REFERENCE, 0.0, None)]
    settings += [(mode, eps, d) for mode in MODES for eps in config.eps for d in range(DECILES)]
    counts = dict.fromkeys(settings, 0)
    total = len(settings) * -(-config.trials // CHUNK_TRIALS)  # settings x chunks
    try:
        with tqdm(total=total, desc="theorem", unit="setting", disable=not progress) as bar:
            for chunk in _chunks(config, make_generator(config.seed)):
                for setting in settings:
                    counts[setting] += _successes(config, chunk, *setting)
                    bar.update()
    finally:
        torch.set_num_threads(previous)
    return [StudyRow(m, e, d, config.trials, counts[(m, e, d)]) for (m, e, d) in settings]


CSV_FIELDS = ("mode", "eps", "decile", "trials", "successes", "rate", "ci_low", "ci_high")


def write_csv(rows: Sequence[StudyRow], path: Path) -> None:
    """Write the rows to ``path`` atomically (`gap.files`)."""
    with atomic_open(path) as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(CSV_FIELDS)
        for row in rows:
            low, high = row.interval
            cells = [row.mode, f"{row.eps:g}", row.decile_label, row.trials, row.successes]
            writer.writerow([*cells, *(f"{value:.4f}" for value in (row.rate, low, high))])


def plot_study(rows: Sequence[StudyRow], path: Path) -> None:
    """Two panels like the paper's Fig. 2: success vs noised decile, one line per eps."""
    from matplotlib.figure import Figure

    reference = next(r for r in rows if r.mode == REFERENCE)
    ref_low, ref_high = reference.interval
    labels = [decile_label(d) for d in range(DECILES)]
    x = list(range(DECILES))
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    axes = figure.subplots(1, 2, sharey=True)
    titles = {"cost": "noise on the predicted cost", "state": "noise on the predicted states"}
    for ax, mode in zip(axes, MODES, strict=True):
        mode_rows = [r for r in rows if r.mode == mode]
        for eps in sorted({r.eps for r in mode_rows}):
            line = sorted((r for r in mode_rows if r.eps == eps), key=lambda r: r.decile)
            rates = [r.rate for r in line]
            below = [r.rate - r.interval[0] for r in line]
            above = [r.interval[1] - r.rate for r in line]
            ax.errorbar(
                x, rates, yerr=[below, above], marker="o", ms=4, capsize=2, label=f"ε = {eps:g}"
            )
        ax.axhspan(ref_low, ref_high, color="0.85", zorder=0)
        ax.axhline(reference.rate, color="0.3", ls="--", lw=1, label="no noise")
        ax.set_title(titles[mode])
        ax.set_xticks(x, labels, rotation=45)
        ax.set_xlabel("decile of sequences (by true cost) that gets the noise, %")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"success rate ({reference.trials} trials, 95 % Wilson)")
    axes[1].legend(loc="lower right", fontsize=8)
    save_figure(figure, path, dpi=120)


def summary(rows: Sequence[StudyRow]) -> str:
    """Reference rate, then per mode and eps the rate with noise on the best vs worst decile."""
    reference = next(r for r in rows if r.mode == REFERENCE)
    lines = [f"no noise: {reference.rate:.3f}"]
    for mode in MODES:
        for eps in sorted({r.eps for r in rows if r.mode == mode}):
            by_decile = {r.decile: r.rate for r in rows if r.mode == mode and r.eps == eps}
            lines.append(
                f"{mode:>5} eps={eps:<5g} noise on 0-10: {by_decile[0]:.3f}  "
                f"on 90-100: {by_decile[DECILES - 1]:.3f}"
            )
    return "\n".join(lines)

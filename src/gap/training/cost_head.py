"""Train a `CostHead` to predict a model's blurred pixel planning cost from its latents.

The model stays frozen. From windows of its own training episodes (goals drawn as its
trainer drew them, plus a share from anywhere in the episode), the latents the planner will
score are made the way it makes them: the encoder's mean of the window's first frame rolled
out along the window's actions and along uniformly random ones (the first CEM iteration's
distribution), together with the encoder's means of the true frames. Each latent's target
is the ``image-blur`` cost the planner would compute by decoding it
(`gap.planning.latent_mpc.image_costs`); the head regresses its log.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from gap.data.dataset import Dataset
from gap.errors import GapError
from gap.models.base import LatentModel
from gap.models.cost_head import CostHead, log_cost
from gap.planning.blur import BLUR_SIGMA
from gap.planning.cem import CEMConfig, cem
from gap.planning.latent_mpc import head_cost_fn, image_costs
from gap.training.batches import SubTrajectorySampler, to_device
from gap.training.ensemble import RunData, run_episodes

WINDOW_CHUNK = 32  # windows rolled out and decoded at a time
PLANNED_KEPT = 10  # of each CEM iteration's candidates per start, the best (and as many random)


@dataclass(frozen=True)
class CostHeadConfig:
    """How `gap cost-head` makes its training latents and fits the head."""

    windows: int = 1536  # training windows; each gives 1 + (2 + random_rollouts) H latents
    random_rollouts: int = 2  # rollouts along uniformly random actions per window
    episode_goal_fraction: float = 0.5  # at least this share of goals from anywhere
    iterations: int = 3000
    batch_size: int = 256
    horizon: int = 15  # the planner's horizon
    hidden: int = 256
    lr: float = 1e-3
    blur: float = BLUR_SIGMA
    seed: int = 0
    # Rounds of planning with the head from training starts: what CEM's candidates reach,
    # decoded, joins the training latents and the head is fitted again (as DAgger does).
    # Random rollouts rarely reach the low costs CEM finds, where a head fitted only on them
    # rates plans too well (docs/models.md, "A cost head").
    rounds: int = 2
    round_starts: int = 256
    round_iterations: int = 1500
    eval_windows: int = 64  # held-out starts the ranking is scored on
    eval_sequences: int = 64  # random sequences per held-out start

    def validate(self) -> None:
        for name in (
            "windows",
            "iterations",
            "batch_size",
            "horizon",
            "hidden",
            "round_starts",
            "round_iterations",
            "eval_windows",
            "eval_sequences",
        ):
            if getattr(self, name) < 1:
                raise GapError(f"--{name.replace('_', '-')} must be at least 1")
        for name in ("random_rollouts", "rounds"):
            if getattr(self, name) < 0:
                raise GapError(f"--{name.replace('_', '-')} must be at least 0")
        if not 0.0 <= self.episode_goal_fraction <= 1.0:
            raise GapError("--episode-goals must be in [0, 1]")
        for name in ("lr", "blur"):
            if not getattr(self, name) > 0:
                raise GapError(f"--{name} must be positive, got {getattr(self, name)}")


def random_actions(rows: int, horizon: int, action_dim: int, generator: torch.Generator):
    """Uniform actions in the box [-1, 1], as CEM's first iteration samples them."""
    device = generator.device
    return torch.rand(rows, horizon, action_dim, generator=generator, device=device) * 2 - 1


def scored_latents(
    model: LatentModel,
    sampler: SubTrajectorySampler,
    count: int,
    config: CostHeadConfig,
    rng: np.random.Generator,
    generator: torch.Generator,
    device: torch.device,
    progress: bool = False,
) -> dict[str, torch.Tensor]:
    """Latents (N, L), their goal latents (N, L) and their blurred pixel costs (N,), from
    ``count`` windows: encoded true frames and rollouts along the data's and random actions."""
    horizon = config.horizon
    window = model.actions_needed(horizon)
    parts: dict[str, list[torch.Tensor]] = {"z": [], "z_goal": [], "cost": []}
    with tqdm(total=count, desc="decoding latents", unit="window", disable=not progress) as bar:
        for first in range(0, count, WINDOW_CHUNK):
            rows = min(WINDOW_CHUNK, count - first)
            batch = to_device(sampler.sample(rows, window, rng), device)
            with torch.no_grad():
                means = model.posterior_means(
                    batch.frames[:, : horizon + 1], batch.goal, batch.start
                )
                paths = [
                    means,
                    model.rollout(means[:, 0], batch.actions[:, :horizon], batch.history),
                ]
                for _ in range(config.random_rollouts):
                    actions = random_actions(rows, horizon, batch.actions.shape[-1], generator)
                    paths.append(model.rollout(means[:, 0], actions, batch.history))
                latents = torch.cat(paths, dim=1)  # (rows, S, L)
                steps = latents.shape[1]
                goal = batch.goal.repeat_interleave(steps, dim=0)
                start = batch.start.repeat_interleave(steps, dim=0)
                z = latents.flatten(0, 1)
                parts["cost"].append(image_costs(model, z, goal, start, config.blur))
                parts["z"].append(z)
                z_goal = model.goal_latent(batch.goal, batch.start)
                parts["z_goal"].append(z_goal.repeat_interleave(steps, dim=0))
            bar.update(rows)
    return {name: torch.cat(tensors) for name, tensors in parts.items()}


def planned_latents(
    model: LatentModel,
    head: CostHead,
    sampler: SubTrajectorySampler,
    config: CostHeadConfig,
    starts: int,
    rng: np.random.Generator,
    generator: torch.Generator,
    device: torch.device,
) -> dict[str, torch.Tensor]:
    """Plan with the head's cost from ``starts`` windows' first frames (the planner's CEM)
    and decode what it reached: per CEM iteration and start the `PLANNED_KEPT` candidates the
    head rates best and as many random ones, then the chosen plan. Latents, goal latents and
    decoded costs as `scored_latents`'; ``chosen``: (decoded, predicted) log cost per start."""
    cem_config = CEMConfig(horizon=config.horizon)
    parts: dict[str, list[torch.Tensor]] = {"z": [], "z_goal": [], "cost": [], "chosen": []}
    for first in range(0, starts, WINDOW_CHUNK):
        rows = min(WINDOW_CHUNK, starts - first)
        batch = to_device(sampler.sample(rows, 0, rng), device)
        action_dim = batch.actions.shape[-1]
        with torch.no_grad():
            z = model.encode(batch.frames[:, 0], batch.goal, batch.start).mean
            z_goal = model.goal_latent(batch.goal, batch.start)
            kept: list[torch.Tensor] = []
            scored = keeping(
                head_cost_fn(model, head, z, z_goal, history=batch.history), kept, generator
            )
            low = torch.full((action_dim,), -1.0, device=device)
            result = cem(scored, low, -low, cem_config, batch=rows, generator=generator)
            actions = torch.cat([*kept, result.actions[:, None]], dim=1)  # chosen last
            per_start = actions.shape[1]
            final = model.rollout(
                z.repeat_interleave(per_start, dim=0),
                actions.flatten(0, 1),
                batch.history.repeat_interleave(per_start, dim=0),
            )[:, -1]
            goals = z_goal.repeat_interleave(per_start, dim=0)
            costs = image_costs(
                model,
                final,
                batch.goal.repeat_interleave(per_start, dim=0),
                batch.start.repeat_interleave(per_start, dim=0),
                config.blur,
            )
            predicted = head(final, goals).view(rows, per_start)[:, -1]
            decoded = log_cost(costs).view(rows, per_start)[:, -1]
        parts["z"].append(final)
        parts["z_goal"].append(goals)
        parts["cost"].append(costs)
        parts["chosen"].append(torch.stack([decoded, predicted], dim=1))
    return {name: torch.cat(tensors) for name, tensors in parts.items()}


def keeping(cost_fn, kept: list, generator: torch.Generator):
    """``cost_fn`` that also appends to ``kept``, per call and problem, the `PLANNED_KEPT`
    candidates it rates best and as many random ones (B, 2 * PLANNED_KEPT, H, A)."""

    def cost(actions: torch.Tensor) -> torch.Tensor:
        costs = cost_fn(actions)
        best = costs.argsort(dim=1)[:, :PLANNED_KEPT]
        drawn = torch.randint(
            actions.shape[1], best.shape, generator=generator, device=actions.device
        )
        picks = torch.cat([best, drawn], dim=1)[..., None, None]
        kept.append(actions.gather(1, picks.expand(-1, -1, *actions.shape[2:])))
        return costs

    return cost


def ranking_quality(
    model: LatentModel,
    head: CostHead,
    sampler: SubTrajectorySampler,
    config: CostHeadConfig,
    device: torch.device,
) -> dict[str, float]:
    """On held-out starts, random sequences scored by the head and by decoding: the mean
    over starts of their Spearman correlation, and how often the head's best sequence is in
    the decoded cost's best tenth."""
    from scipy.stats import spearmanr

    rng = np.random.default_rng(0)
    generator = torch.Generator(device=device)
    generator.manual_seed(0)
    batch = to_device(sampler.sample(config.eval_windows, 0, rng), device)
    sequences = config.eval_sequences
    rhos, hits = [], []
    with torch.no_grad():
        z0 = model.encode(batch.frames[:, 0], batch.goal, batch.start).mean
        z_goal = model.goal_latent(batch.goal, batch.start)
        for row in range(config.eval_windows):
            z = z0[row].expand(sequences, -1)
            actions = random_actions(sequences, config.horizon, batch.actions.shape[-1], generator)
            history = batch.history[row].expand(sequences, -1, -1)
            final = model.rollout(z, actions, history)[:, -1]
            goal = batch.goal[row].expand(sequences, -1, -1, -1)
            start = batch.start[row].expand(sequences, -1, -1, -1)
            true = image_costs(model, final, goal, start, config.blur).cpu().numpy()
            predicted = head(final, z_goal[row].expand(sequences, -1)).cpu().numpy()
            rho = spearmanr(predicted, true).statistic
            rhos.append(float(rho) if np.isfinite(rho) else 0.0)
            best_tenth = np.argsort(true)[: max(1, sequences // 10)]
            hits.append(float(np.argmin(predicted) in best_tenth))
    return {"spearman": float(np.mean(rhos)), "best_in_top_tenth": float(np.mean(hits))}


def train_cost_head(
    model: LatentModel,
    dataset: Dataset,
    data: RunData,
    config: CostHeadConfig,
    device: torch.device,
    progress: bool = True,
) -> tuple[CostHead, dict[str, Any]]:
    """A head fitted to ``model``'s blurred pixel cost on its training episodes of
    ``dataset``; returns it and what to record with it (config, held-out fit and ranking)."""
    config.validate()
    if model.dynamics is None or not model.has_decoder:
        raise GapError(f"model {model.name!r} needs latent dynamics and a decoder for a cost head")
    train, held_out = run_episodes(dataset, data)
    horizon = min(config.horizon, model.max_horizon(data.chunk_length))
    config = CostHeadConfig(**(asdict(config) | {"horizon": horizon}))
    history = model.config.action_history
    goals = max(data.episode_goal_fraction, config.episode_goal_fraction)
    model.eval().requires_grad_(False).to(memory_format=torch.channels_last)  # faster decoding
    rng = np.random.default_rng(config.seed)
    generator = torch.Generator(device=device)
    generator.manual_seed(config.seed)
    sampler = SubTrajectorySampler(train, data.chunk_length, history, goals)
    samples = scored_latents(
        model, sampler, config.windows, config, rng, generator, device, progress
    )
    held_out_sampler = SubTrajectorySampler(held_out, data.chunk_length, history, goals)
    held_out_samples = scored_latents(
        model,
        held_out_sampler,
        config.eval_windows,
        config,
        np.random.default_rng(1),
        torch.Generator(device=device).manual_seed(1),
        device,
    )

    torch.manual_seed(config.seed)
    head = CostHead(model.latent_dim, config.hidden, config.blur).to(device)
    optimizer = torch.optim.Adam(head.parameters(), lr=config.lr)
    fit_head(head, optimizer, samples, config.iterations, config.batch_size, generator, progress)
    rounds = []
    for round_index in range(config.rounds):
        planned = planned_latents(
            model, head, sampler, config, config.round_starts, rng, generator, device
        )
        rounds.append(chosen_gap(planned["chosen"]))
        samples = {name: torch.cat([samples[name], planned[name]]) for name in samples}
        fit_head(
            head,
            optimizer,
            samples,
            config.round_iterations,
            config.batch_size,
            generator,
            progress,
            f"cost head, round {round_index + 1}",
        )
    head.eval()

    def fit(part: dict[str, torch.Tensor]) -> float:
        with torch.no_grad():
            error = head(part["z"], part["z_goal"]) - log_cost(part["cost"])
        return float(error.square().mean())

    held_out_planned = planned_latents(
        model,
        head,
        held_out_sampler,
        config,
        config.eval_windows,
        np.random.default_rng(2),
        torch.Generator(device=device).manual_seed(2),
        device,
    )
    return head, {
        "config": asdict(config),
        "samples": len(samples["cost"]),
        "train_log_mse": fit(samples),
        "train_log_variance": float(log_cost(samples["cost"]).var()),
        "held_out_log_mse": fit(held_out_samples),
        "held_out_log_variance": float(log_cost(held_out_samples["cost"]).var()),
        "held_out_ranking": ranking_quality(model, head, held_out_sampler, config, device),
        "rounds": rounds,  # the chosen plans' costs on the training starts of each round
        "held_out_planned": chosen_gap(held_out_planned["chosen"]),
    }


def fit_head(
    head: CostHead,
    optimizer: torch.optim.Optimizer,
    samples: dict[str, torch.Tensor],
    iterations: int,
    batch_size: int,
    generator: torch.Generator,
    progress: bool,
    description: str = "cost head",
) -> None:
    """Regress the head on the log of the samples' decoded costs for ``iterations`` steps."""
    targets = log_cost(samples["cost"])
    head.train()
    with tqdm(range(iterations), desc=description, disable=not progress) as bar:
        for iteration in bar:
            rows = torch.randint(
                len(targets), (batch_size,), generator=generator, device=targets.device
            )
            error = head(samples["z"][rows], samples["z_goal"][rows]) - targets[rows]
            loss = error.square().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if iteration % 100 == 0:
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}")


def chosen_gap(chosen: torch.Tensor) -> dict[str, float]:
    """Of the plans CEM chose with the head (``chosen``: (decoded, predicted) log cost per
    start): the mean decoded and predicted log cost (predicted below decoded: exploited)."""
    decoded, predicted = chosen.mean(dim=0).tolist()
    return {"decoded": decoded, "predicted": predicted}


def describe(info: dict[str, Any]) -> str:
    """One line: the held-out fit and ranking against decoding."""
    ranking = info["held_out_ranking"]
    explained = 1 - info["held_out_log_mse"] / max(info["held_out_log_variance"], 1e-12)
    planned = info["held_out_planned"]
    return (
        f"held-out log-cost error {info['held_out_log_mse']:.3f} (R^2 {explained:.2f}; on"
        f" training latents {info['train_log_mse']:.3f}); ranking random plans against"
        f" decoding: Spearman {ranking['spearman']:+.2f}, best in the top tenth"
        f" {ranking['best_in_top_tenth']:.0%}; the plans CEM chose with it on held-out starts:"
        f" log cost decoded {planned['decoded']:.2f}, predicted {planned['predicted']:.2f}"
    )

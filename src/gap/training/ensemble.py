"""Train a `DynamicsEnsemble` on a trained model's frozen encoder.

Each member rolls out from the encoder's mean of a window's first frame along the window's
actions and regresses the encoder's means of the frames that follow (the stop-gradient
latent targets of SPR and TD-MPC2). The encoder is most of the cost, so a pool of windows
is encoded once and the members train on it; they differ by their hidden layers' init and
by online-bootstrap weights (Poisson(1) per sample and member). The windows come from the
model's own training episodes, drawn as its trainer drew them (chunk length, action
history, goals).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from gap.data.dataset import Dataset
from gap.errors import GapError
from gap.models.base import LatentModel
from gap.models.ensemble import DynamicsEnsemble, member_variance
from gap.training.batches import SubTrajectorySampler, to_device
from gap.training.trainer import HELD_OUT_SPLIT_SEED, dataset_fingerprint

ENCODE_CHUNK = 64  # windows encoded at a time


@dataclass(frozen=True)
class EnsembleConfig:
    """How `gap ensemble` trains the members."""

    members: int = 3  # each adds one dynamics rollout to every planning cost
    windows: int = 2048  # training windows, encoded once (the encoder is most of the cost)
    iterations: int = 2000
    batch_size: int = 64
    horizon: int = 15  # the planner's horizon
    lr: float = 1e-3
    seed: int = 0
    eval_windows: int = 256  # held-out windows the members are scored on

    def validate(self) -> None:
        if self.members < 2:
            raise GapError(f"--members must be at least 2, got {self.members}")
        for name in ("windows", "iterations", "batch_size", "horizon", "eval_windows"):
            if getattr(self, name) < 1:
                raise GapError(f"--{name.replace('_', '-')} must be at least 1")
        if not self.lr > 0:
            raise GapError(f"--lr must be positive, got {self.lr}")


@dataclass(frozen=True)
class RunData:
    """What a model's run directory says about the data it was trained on."""

    chunk_length: int
    episodes: int | None
    held_out_fraction: float
    episode_goal_fraction: float
    episode_goals_from: str = "episode"
    sibling_goal_fraction: float = 0.0
    start_window_fraction: float = 0.0
    push_window_fraction: float = 0.0
    push_threshold: float = 0.1
    fingerprint: str | None = None  # `dataset_fingerprint` of the episodes it trained on


def run_data(config: dict[str, Any]) -> RunData:
    """The data settings of a run's resolved training config (its config.json)."""
    train = config["config"]
    return RunData(
        chunk_length=train["chunk_length"],
        episodes=train.get("episodes"),
        held_out_fraction=train["held_out_fraction"],
        episode_goal_fraction=train.get("episode_goal_fraction", 0.0),
        episode_goals_from=train.get("episode_goals_from", "episode"),
        sibling_goal_fraction=train.get("sibling_goal_fraction", 0.0),
        start_window_fraction=train.get("start_window_fraction", 0.0),
        push_window_fraction=train.get("push_window_fraction", 0.0),
        push_threshold=train.get("push_threshold", 0.1),
        fingerprint=config.get("data", {}).get("fingerprint"),
    )


def run_episodes(dataset: Dataset, data: RunData) -> tuple[Dataset, Dataset]:
    """The (training, held-out) episodes a model was trained and scored on, as its trainer
    split them; refuses data whose fingerprint is not the run's."""
    if data.episodes is not None and data.episodes < dataset.num_episodes:
        dataset = dataset.subset(np.arange(data.episodes))
    if data.fingerprint is not None and dataset_fingerprint(dataset) != data.fingerprint:
        raise GapError("this is not the data the model was trained on (its fingerprint differs)")
    return dataset.split(data.held_out_fraction, seed=HELD_OUT_SPLIT_SEED)


def load_trained_run(run: Path, data_path: str | None, device: torch.device):
    """A run directory's model, the data settings of its training (`RunData`), the path of
    its dataset (``data_path``, or the one its config.json names) and that dataset."""
    from gap.data.storage import load
    from gap.models.registry import load_model
    from gap.training.checkpoint import CONFIG, read_json

    model = load_model(run, device)
    config = read_json(run / CONFIG)
    data_path = data_path or default_data_path(run, config)
    return model, run_data(config), data_path, load(data_path)


def encode_windows(
    model: LatentModel,
    sampler: SubTrajectorySampler,
    count: int,
    horizon: int,
    rng: np.random.Generator,
    device: torch.device,
    progress: bool = False,
) -> dict[str, torch.Tensor]:
    """``count`` windows drawn by ``sampler``, encoded once: the encoder's means of their
    H + 1 frames (N, H + 1, L), their actions (N, H, A) and action histories (N, K, A)."""
    window = model.actions_needed(horizon)
    parts: dict[str, list[torch.Tensor]] = {"means": [], "actions": [], "history": []}
    with tqdm(total=count, desc="encoding windows", unit="window", disable=not progress) as bar:
        for first in range(0, count, ENCODE_CHUNK):
            batch = sampler.sample(min(ENCODE_CHUNK, count - first), window, rng)
            tensors = to_device(batch, device)
            with torch.no_grad():
                means = model.posterior_means(
                    tensors.frames[:, : horizon + 1], tensors.goal, tensors.start
                )
            parts["means"].append(means)
            parts["actions"].append(tensors.actions[:, :horizon])
            parts["history"].append(tensors.history)
            bar.update(len(means))
    return {name: torch.cat(tensors) for name, tensors in parts.items()}


def window_errors(ensemble: DynamicsEnsemble, windows: dict[str, torch.Tensor]):
    """Per step 1..H on encoded windows: the members' mean squared latent error against the
    encoder, copying z_t's, and the members' disagreement."""
    z, targets = windows["means"][:, 0], windows["means"][:, 1:]
    with torch.no_grad():
        paths = ensemble.rollouts(z, windows["actions"], windows["history"])
    error = (paths - targets).square().mean(dim=(0, 1, 3))
    copy = (z[:, None] - targets).square().mean(dim=(0, 2))
    members, rows, steps, latent = paths.shape
    spread = member_variance(paths.transpose(1, 2).reshape(members, steps * rows, latent))
    spread = spread.reshape(steps, rows).mean(dim=1)
    return {"members": error.tolist(), "copy": copy.tolist(), "disagreement": spread.tolist()}


def train_ensemble(
    model: LatentModel,
    dataset: Dataset,
    data: RunData,
    config: EnsembleConfig,
    device: torch.device,
    progress: bool = True,
) -> tuple[DynamicsEnsemble, dict[str, Any]]:
    """Members fitted to ``model``'s frozen encoder on its training episodes of ``dataset``;
    returns them and what to record with them (config, held-out errors)."""
    config.validate()
    if model.dynamics is None:
        raise GapError(f"model {model.name!r} has no latent dynamics to ensemble")
    horizon = min(config.horizon, model.max_horizon(data.chunk_length))
    train, held_out = run_episodes(dataset, data)
    history = model.config.action_history
    model.eval().requires_grad_(False)
    rng = np.random.default_rng(config.seed)
    sampler = SubTrajectorySampler(
        train,
        data.chunk_length,
        history,
        data.episode_goal_fraction,
        data.episode_goals_from,
        data.sibling_goal_fraction,
        data.start_window_fraction,
        data.push_window_fraction,
        data.push_threshold,
    )
    windows = encode_windows(model, sampler, config.windows, horizon, rng, device, progress)
    held_out_windows = encode_windows(
        model,
        SubTrajectorySampler(held_out, data.chunk_length, history),
        config.eval_windows,
        horizon,
        np.random.default_rng(0),
        device,
    )

    torch.manual_seed(config.seed)
    ensemble = DynamicsEnsemble(
        config.members, model.latent_dim, model.dynamics.action_dim, history
    ).to(device)
    optimizer = torch.optim.Adam(ensemble.parameters(), lr=config.lr)
    draws = torch.Generator(device=device)
    draws.manual_seed(config.seed)
    with tqdm(range(config.iterations), desc="ensemble", disable=not progress) as bar:
        for iteration in bar:
            rows = torch.randint(
                len(windows["means"]), (config.batch_size,), generator=draws, device=device
            )
            means = windows["means"][rows]
            paths = ensemble.rollouts(
                means[:, 0], windows["actions"][rows], windows["history"][rows]
            )
            errors = (paths - means[:, 1:]).square().mean(dim=(2, 3))  # (K, B)
            weights = torch.poisson(torch.ones_like(errors), generator=draws)
            loss = ((weights * errors).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)).sum()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if iteration % 50 == 0:
                bar.set_postfix(error=f"{float(errors.detach().mean()):.2e}")
    ensemble.eval()
    seen = {name: tensor[: config.eval_windows] for name, tensor in windows.items()}
    return ensemble, {
        "config": asdict(config),
        "horizon": horizon,
        "train": window_errors(ensemble, seen),
        "held_out": window_errors(ensemble, held_out_windows),
    }


def describe(info: dict[str, Any]) -> str:
    """One line: the members' held-out latent error against copying z_t, first/last step
    (and the last step's on training windows, to show overfitting)."""
    held = info["held_out"]
    members, copy, spread = held["members"], held["copy"], held["disagreement"]
    closer = sum(m < c for m, c in zip(members, copy, strict=True))
    return (
        f"held-out latent error, members / copying z_t: step 1 {members[0]:.2e} / {copy[0]:.2e},"
        f" step {len(members)} {members[-1]:.2e} / {copy[-1]:.2e} (closer at {closer} of"
        f" {len(members)} steps; on training windows {info['train']['members'][-1]:.2e});"
        f" disagreement at step {len(members)} {spread[-1]:.2e}"
    )


def default_data_path(run: Path, config: dict[str, Any]) -> str:
    """The dataset a run was trained on, as its config.json records it."""
    path = config.get("data", {}).get("path")
    if not path:
        raise GapError(f"{run}/config.json does not say which data it was trained on: give --data")
    return path

"""The resumable training loop: relabelled batches, the horizon curriculum, Adam, logging.

A run directory holds:

- ``config.json``: the resolved TrainConfig, the git commit, the runtime and the data;
- ``checkpoint.pt``: model, optimiser and every RNG state, written atomically every
  ``checkpoint_every`` iterations and on exit (Ctrl-C and SIGTERM included);
- ``snapshots/iter-NNNNNNN.pt``: with ``snapshot_every``, the weights a planner uses at
  every multiple of it, each file written once and kept (`gap eval --iteration`);
- ``tb/``: TensorBoard scalars (each loss term, iterations/s, the horizon, held-out errors)
  and image grids (true vs predicted frames, and residuals, over the horizon);
- ``metrics.jsonl``: one line per held-out evaluation; ``metrics.json`` the latest.

Constructing a Trainer on a directory that already holds a run with the same configuration
resumes it. On CPU with a fixed seed an interrupted-and-resumed run ends with parameters
bit-identical to an uninterrupted one: all randomness (batch sampling, posterior noise)
comes from generators whose states the checkpoint stores, and evaluation consumes none.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import gap.runs as ckpt
from gap.data.dataset import Dataset, fingerprint
from gap.env_ids import KNOWN_ENV_IDS
from gap.errors import GapError
from gap.models.base import LatentModel, LossInputs
from gap.models.registry import build_model
from gap.training.batches import SubTrajectorySampler, to_device, validate_dataset
from gap.training.config import TrainConfig, config_differences
from gap.training.distributed import DistributedContext, NullWriter
from gap.training.evaluation import HeldOutEvaluator, collapse_warning, on_goal_plateau
from gap.training.runtime import Runtime, resolve_runtime
from gap.training.signals import stop_signals

HELD_OUT_SPLIT_SEED = 0  # one split for every model and seed, so their errors compare


class TrainingInterrupted(KeyboardInterrupt):
    """Raised after a stop request (Ctrl-C, SIGTERM) once the checkpoint is safely written."""


@dataclass
class TrainResult:
    run_dir: Path
    iteration: int
    metrics: dict[str, float] = field(default_factory=dict)
    resumed_from: int = 0


def check_env(dataset: Dataset, expected_env: str | None) -> None:
    if dataset.env_id not in KNOWN_ENV_IDS:
        raise GapError(
            f"dataset is from env {dataset.env_id!r}; the models train on"
            f" {' or '.join(KNOWN_ENV_IDS)}"
        )
    if expected_env is not None and dataset.env_id != expected_env:
        raise GapError(
            f"dataset is from env {dataset.env_id!r}, but {expected_env!r} was asked for"
        )


def make_adam(model: torch.nn.Module, lr: float, eps: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one pass over all parameters; CPU and CUDA), else foreach."""
    try:
        return torch.optim.Adam(model.parameters(), lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(model.parameters(), lr=lr, eps=eps, foreach=True)


class Trainer:
    """Trains one model on one dataset into one run directory (resuming what is there)."""

    def __init__(
        self,
        config: TrainConfig,
        dataset: Dataset,
        run_dir: str | Path,
        *,
        data_path: str | None = None,
        expected_env: str | None = None,
        progress: bool = True,
        distributed: DistributedContext | None = None,
    ) -> None:
        self.config = config
        self.distributed = distributed  # None: one process; else this rank of `gap train --nproc`
        self.is_main = distributed is None or distributed.is_main
        self.run_dir = Path(run_dir)
        self.progress = progress
        check_env(dataset, expected_env)
        validate_dataset(dataset, config.chunk_length)
        if config.episodes is not None and config.episodes < dataset.num_episodes:
            dataset = dataset.subset(np.arange(config.episodes))
        if dataset.num_episodes < 2:
            raise GapError("dataset needs at least 2 episodes (one is held out for evaluation)")
        self.dataset = dataset
        train, held_out = dataset.split(config.held_out_fraction, seed=HELD_OUT_SPLIT_SEED)
        self.runtime: Runtime = resolve_runtime(config.device, config.precision)
        device = self.runtime.device

        torch.manual_seed(config.seed)
        model = build_model(config.model, config.model_config)
        self.model: LatentModel = model.to(device, memory_format=torch.channels_last)
        # `gap train --nproc`: model.loss through DistributedDataParallel
        self._parallel_loss = None if distributed is None else distributed.data_parallel(model)
        self.optimizer = make_adam(self.model, config.lr, config.adam_eps)
        self.rng = np.random.default_rng(config.seed)
        self.noise = torch.Generator(device=device)
        self.noise.manual_seed(config.seed)
        history = config.model_config.action_history
        self.sampler = SubTrajectorySampler(
            train, config.chunk_length, history, config.episode_goal_fraction
        )
        self.max_horizon = self.model.max_horizon(config.chunk_length)
        self.evaluator = HeldOutEvaluator(
            held_out,
            self.model,
            config.chunk_length,
            config.eval_horizon,
            config.eval_samples,
            device,
            self.runtime.autocast,
        )
        self.iteration = 0
        self.metrics: dict[str, float] = {}
        self._plateau_noted = False
        self._stop_requested = False
        self._stop_reason: str | None = None
        self._data_info = {
            "path": data_path,
            "env_id": dataset.env_id,
            "episodes": dataset.num_episodes,
            "steps": dataset.steps,
            "train_episodes": train.num_episodes,
            "held_out_episodes": held_out.num_episodes,
            "fingerprint": fingerprint(dataset.env_id, dataset.frames, dataset.actions),
        }
        if distributed is None:
            self.resumed_from = self._prepare_run_dir()
        else:
            with distributed.main_first():
                self.resumed_from = self._prepare_run_dir()
            distributed.reseed(self.noise, config.seed, self.iteration)

    # ---- run directory -----------------------------------------------------------------------

    def _prepare_run_dir(self) -> int:
        def differences(stored: dict[str, Any]) -> list[str]:
            found = config_differences(TrainConfig.from_dict(stored["config"]), self.config)
            data = stored.get("data", {})
            if data.get("fingerprint") != self._data_info["fingerprint"]:
                found.append(f"data: {data.get('path')} -> {self._data_info['path']}")
            return found

        record = {
            "config": self.config.to_dict(),
            "runtime": self.runtime.describe(),
            "data": self._data_info,
        }
        stored = ckpt.prepare_run_dir(self.run_dir, differences, record, {}, write=False)
        resumed_from = 0
        if stored is not None and (self.run_dir / ckpt.CHECKPOINT).exists():
            self._load(self.run_dir / ckpt.CHECKPOINT)
            resumed_from = self.iteration
        if not self.is_main:  # rank 0 writes the run directory
            return resumed_from
        entry = {"from_iteration": resumed_from, "iterations": self.config.iterations}
        ckpt.prepare_run_dir(self.run_dir, differences, record, entry)
        self._truncate_metrics_log(resumed_from)
        return resumed_from

    def _truncate_metrics_log(self, iteration: int) -> None:
        """Drop held-out lines written after the checkpoint that the run resumes from."""
        path = self.run_dir / ckpt.METRICS_LOG
        if not path.exists():
            return
        kept = [
            line
            for line in path.read_text().splitlines()
            if line.strip() and json.loads(line)["iteration"] <= iteration
        ]
        path.write_text("".join(line + "\n" for line in kept))

    def _state(self) -> dict[str, Any]:
        return {
            **self._model_header(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": ckpt.rng_state(self.rng, self.noise),
            "metrics": self.metrics,
            "train_config": self.config.to_dict(),
        }

    def save(self) -> None:
        ckpt.save_checkpoint(self.run_dir / ckpt.CHECKPOINT, self._state())

    def save_snapshot(self) -> None:
        """The planning weights of this iteration, alone: what `registry.load_model` reads."""
        snapshot = {**self._model_header(), "model": self.model.state_dict()}
        ckpt.save_checkpoint(ckpt.snapshot_path(self.run_dir, self.iteration), snapshot)

    def _model_header(self) -> dict[str, Any]:
        """What a checkpoint and a snapshot both say of their model besides its weights."""
        return {
            "iteration": self.iteration,
            "model_name": self.config.model,
            "model_config": self.config.model_config.to_dict(),
        }

    def _load(self, path: Path) -> None:
        state = ckpt.load_checkpoint(path, self.runtime.device)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        ckpt.restore_rng_state(state["rng"], self.rng, self.noise)
        self.iteration = int(state["iteration"])
        self.metrics = dict(state.get("metrics", {}))

    # ---- stopping ----------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Stop at the next iteration boundary: save the checkpoint, then raise
        TrainingInterrupted. Safe to call from a signal handler or a callback."""
        self._stop_requested = True
        self._stop_reason = getattr(self, "_stop_reason", None) or "requested"

    def _signal_stop(self, name: str) -> None:
        self._stop_reason = name
        self.request_stop()

    # ---- training ----------------------------------------------------------------------------

    def train_step(self, horizon: int) -> dict[str, torch.Tensor]:
        """One optimiser step at the given horizon; returns the detached loss terms."""
        config = self.config
        every_offset = config.start_offsets == "every"
        # every start offset: whole chunks (a window of chunk_length - 1 actions starts at 0)
        window = config.chunk_length - 1 if every_offset else self.model.actions_needed(horizon)
        batch = self.sampler.sample(config.batch_size, window, self.rng)
        if self.distributed is not None:  # every rank drew the global batch: take a share
            batch = self.distributed.shard(batch)
        batch = to_device(batch, self.runtime.device, float_frames=False)
        loss = self.model.loss if self._parallel_loss is None else self._parallel_loss
        with self.runtime.autocast():
            out = loss(
                LossInputs(
                    batch.frames,
                    batch.actions,
                    batch.goal,
                    batch.start,
                    horizon,
                    self.noise,
                    kl_scale=config.kl_scale(self.iteration),
                    history=batch.history,
                    every_offset=every_offset,
                )
            )
        total = out.total.detach()
        if not bool(torch.isfinite(total)):
            raise GapError(
                f"the loss became {float(total)} at iteration {self.iteration + 1}; training"
                f" stopped and the last good checkpoint ({self._last_saved_description()})"
                " is kept. Try a lower --lr."
            )
        self.optimizer.zero_grad(set_to_none=True)
        out.total.backward()
        self.optimizer.step()
        return {"total": total, **out.terms}

    def _last_saved_description(self) -> str:
        path = self.run_dir / ckpt.CHECKPOINT
        if not path.exists():
            return "none written yet"
        return f"{path}, iteration {self._saved_iteration}"

    def run(self, on_iteration: Callable[[Trainer], None] | None = None) -> TrainResult:
        """Train to ``config.iterations``; ``on_iteration(self)`` runs after every step."""
        config = self.config
        from torch.utils.tensorboard import SummaryWriter  # slow import, only when training

        self._saved_iteration = self.iteration if self.resumed_from else 0
        purge_step = self.iteration if self.resumed_from else None
        tb_dir = str(self.run_dir / "tb")
        writer = SummaryWriter(tb_dir, purge_step=purge_step) if self.is_main else NullWriter()
        bar = tqdm(
            total=config.iterations,
            initial=self.iteration,
            desc=f"train {config.model}",
            disable=not (self.progress and self.is_main),
            dynamic_ncols=True,
            unit="it",
        )
        sums: dict[str, torch.Tensor] = {}
        count, train_seconds = 0, 0.0
        self.model.train()
        try:
            with stop_signals(self._signal_stop, lambda: self._stop_requested):
                while self.iteration < config.iterations:
                    if self._stop_now():
                        self._finish(writer)
                        bar.close()
                        print(
                            f"stopped ({self._stop_reason}) at iteration {self.iteration};"
                            " checkpoint saved. Re-run the same command to resume.",
                            file=sys.stderr,
                        )
                        raise TrainingInterrupted
                    horizon = config.horizon(self.iteration, self.max_horizon)
                    started = time.perf_counter()
                    terms = self.train_step(horizon)
                    train_seconds += time.perf_counter() - started
                    self.iteration += 1
                    for key, value in terms.items():
                        sums[key] = sums[key] + value if key in sums else value
                    count += 1
                    bar.update(1)
                    if (
                        self.iteration % config.log_every == 0
                        or self.iteration == config.iterations
                    ):
                        means = {k: float(v) / count for k, v in sums.items()}
                        for key, value in means.items():
                            writer.add_scalar(f"loss/{key}", value, self.iteration)
                        rate = count / max(train_seconds, 1e-9)
                        writer.add_scalar("perf/iterations_per_s", rate, self.iteration)
                        writer.add_scalar("curriculum/horizon", horizon, self.iteration)
                        bar.set_postfix(loss=f"{means['total']:.4g}", H=horizon, refresh=False)
                        sums, count, train_seconds = {}, 0, 0.0
                    self._periodic(writer)
                    if on_iteration is not None:
                        on_iteration(self)
                self._finish(writer)
        finally:
            bar.close()
            writer.close()
        return TrainResult(self.run_dir, self.iteration, dict(self.metrics), self.resumed_from)

    def _stop_now(self) -> bool:
        if self.distributed is None:
            return self._stop_requested
        return self.distributed.any_stop(self._stop_requested, self.runtime.device)

    def _periodic(self, writer: Any) -> None:
        config, it = self.config, self.iteration
        if not self.is_main:
            return
        if it % config.eval_every == 0:
            self._evaluate(writer)
        if it % config.image_every == 0:
            self._images(writer)
        if config.snapshot_every and it % config.snapshot_every == 0:
            self.save_snapshot()
        if it % config.checkpoint_every == 0:
            self.save()
            self._saved_iteration = it

    def _finish(self, writer: Any) -> None:
        """Final evaluation, images and checkpoint at the current iteration."""
        if not self.is_main:
            return
        if self.metrics.get("iteration") != self.iteration:
            self._evaluate(writer)
            self._images(writer)
        if self._saved_iteration != self.iteration or not (self.run_dir / ckpt.CHECKPOINT).exists():
            self.save()
            self._saved_iteration = self.iteration

    def _evaluate(self, writer: Any) -> None:
        metrics = self.evaluator.evaluate(self.model)
        for key, value in metrics.items():
            writer.add_scalar(key, value, self.iteration)
        writer.flush()
        self.metrics = {"iteration": self.iteration, **metrics}
        final = self.iteration >= self.config.iterations
        warning = collapse_warning(metrics, self.iteration, final)
        if warning and (final or not self._plateau_noted):
            tqdm.write(warning, file=sys.stderr)
            self._plateau_noted = True
        elif self._plateau_noted and not on_goal_plateau(metrics):
            tqdm.write(f"iteration {self.iteration}: left the goal-image plateau", file=sys.stderr)
            self._plateau_noted = False
        with open(self.run_dir / ckpt.METRICS_LOG, "a") as file:
            file.write(json.dumps(self.metrics, sort_keys=True) + "\n")
        ckpt.write_json(self.run_dir / ckpt.METRICS, self.metrics)

    def _images(self, writer: Any) -> None:
        grid = self.evaluator.image_grid(self.model)
        if grid is not None:
            writer.add_image("predictions", grid.clamp(0, 1), self.iteration)

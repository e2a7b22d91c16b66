"""The resumable training loop of `gap train`: relabelled batches, the horizon curriculum, Adam.

A run directory (docs/models.md) holds ``config.json``, ``checkpoint.pt`` (model, optimiser
and every RNG state, written atomically every ``checkpoint_every`` iterations and on exit),
``snapshots/`` (weights only, with ``snapshot_every``), ``tb/``, ``metrics.jsonl`` (one line
per held-out evaluation) and ``metrics.json`` (the latest). A Trainer on a directory holding
a run of the same configuration resumes it; on CPU an interrupted-and-resumed run ends
bit-identical to an uninterrupted one: every random draw comes from generators the
checkpoint stores, and evaluation consumes none.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import gap.runs as ckpt
from gap.data.dataset import Dataset, fingerprint
from gap.env_ids import KNOWN_ENV_IDS
from gap.errors import GapError
from gap.files import write_text
from gap.models.base import LatentModel, LossInputs
from gap.models.registry import build_model
from gap.training.batches import SubTrajectorySampler, to_device, validate_dataset
from gap.training.config import TrainConfig, config_differences
from gap.training.distributed import DistributedContext
from gap.training.evaluation import HeldOutEvaluator, collapse_warning, on_goal_plateau
from gap.training.loop import TrainingLoop
from gap.training.runtime import Runtime, resolve_runtime
from gap.training.signals import TrainingInterrupted as TrainingInterrupted  # re-exported

HELD_OUT_SPLIT_SEED = 0  # one split for every model and seed, so their errors compare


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


class Trainer(TrainingLoop):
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
        self.label = config.model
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
        self.noise = torch.Generator(device=device).manual_seed(config.seed)
        history = config.model_config.action_history
        self.sampler = SubTrajectorySampler(train, config.chunk_length, history)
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
        resumed_from = self._resume(differences, record)
        log = self.run_dir / ckpt.METRICS_LOG
        if self.is_main and log.exists():  # drop held-out lines after the resumed checkpoint
            rows = [line for line in log.read_text().splitlines() if line.strip()]
            kept = [row for row in rows if json.loads(row)["iteration"] <= resumed_from]
            write_text(log, "".join(row + "\n" for row in kept))  # atomically
        return resumed_from

    def save(self) -> None:
        """Write the checkpoint (atomically) at the current iteration."""
        state = {
            **self._model_header(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": ckpt.rng_state(self.rng, self.noise),
            "metrics": self.metrics,
            "train_config": self.config.to_dict(),
        }
        ckpt.save_checkpoint(self.run_dir / ckpt.CHECKPOINT, state)
        self._saved_iteration = self.iteration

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
            saved, path = "none written yet", self.run_dir / ckpt.CHECKPOINT
            if path.exists():
                saved = f"{path}, iteration {self._saved_iteration}"
            raise GapError(
                f"the loss became {float(total)} at iteration {self.iteration + 1}; training"
                f" stopped and the last good checkpoint ({saved})"
                " is kept. Try a lower --lr."
            )
        self.optimizer.zero_grad(set_to_none=True)
        out.total.backward()
        self.optimizer.step()
        return {"total": total, **out.terms}

    def _step(self) -> tuple[dict[str, torch.Tensor], int]:
        horizon = self.config.horizon(self.iteration, self.max_horizon)
        return self.train_step(horizon), horizon

    def _stop_now(self) -> bool:
        if self.distributed is None:
            return super()._stop_now()
        return self.distributed.any_stop(super()._stop_now(), self.runtime.device)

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

"""Training one SVG-LP variant into a resumable run directory, like `gap train` does.

A run directory holds ``config.json`` (``"kind": "video"``, the VideoTrainConfig, the git
commit, the runtime, the data fingerprints, the command history), ``checkpoint.pt`` (model,
optimiser, every RNG state, the iteration; written atomically every ``checkpoint_every``
iterations and on exit, Ctrl-C and SIGTERM included), ``metrics.json`` (the latest held-out
error) and ``tb/`` (TensorBoard: each loss term, iterations/s, the held-out MSE).

Rerunning with the same configuration resumes; on CPU an interrupted and resumed run ends
bit-identical to an uninterrupted one: the batch (NumPy) and posterior-noise (torch) generators
are checkpointed, and the held-out evaluation (eval mode, its own fixed-seed generator) changes
neither them nor the model. Batches are ``batch_size`` windows drawn uniformly with replacement
(the official code shuffles an epoch at a time; the distribution of each batch is the same).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import gap.runs as ckpt
from gap.data.dataset import fingerprint
from gap.errors import GapError
from gap.training.config import DEVICES, PRECISIONS, config_differences
from gap.training.runtime import Runtime, resolve_runtime
from gap.training.signals import stop_signals
from gap.training.trainer import TrainingInterrupted
from gap.video.datasets import VideoSequences, WindowSpec
from gap.video.svg import SVGConfig, SVGModel, build_svg, make_optimizer

RUN_KIND = "video"


@dataclass(frozen=True)
class VideoTrainConfig:
    """Everything that determines a video training run (config.json stores it); the
    defaults of the schedule are the paper's (`paper`)."""

    svg: SVGConfig
    preset: str
    iterations: int = 180_000
    seed: int = 0
    eval_every: int = 3_000
    eval_windows: int = 256  # held-out windows scored (one prior sample each) for the TB MSE
    checkpoint_every: int = 3_000
    log_every: int = 100
    device: str = "auto"
    precision: str = "auto"  # auto: bf16 autocast where the hardware has bf16, else fp32

    def __post_init__(self) -> None:
        for name in ("iterations", "eval_every", "eval_windows", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise GapError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.device not in DEVICES:
            raise GapError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.precision not in PRECISIONS:
            raise GapError(f"precision must be one of {', '.join(PRECISIONS)}")

    @property
    def window(self) -> WindowSpec:
        return WindowSpec(self.svg.context, self.svg.predict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> VideoTrainConfig:
        unknown = set(values) - {f.name for f in fields(cls)}
        svg_fields = {f.name for f in fields(SVGConfig)}
        unknown |= {f"svg.{k}" for k in set(values.get("svg", {})) - svg_fields}
        if unknown:
            raise GapError(f"unknown video training config fields: {', '.join(sorted(unknown))}")
        return cls(**{**values, "svg": SVGConfig(**values.get("svg", {}))})


# --- presets --------------------------------------------------------------------------------


def paper(variant: str, window: WindowSpec) -> VideoTrainConfig:
    """The official SVG-LP BAIR configuration (edenton/svg README: vgg, g_dim 128, z_dim 64,
    beta 1e-4, Adam lr 2e-3, beta1 0.9) at batch 32, for a GPU. 180,000 iterations: the
    official ``train_svg_lp.py`` runs ``niter`` 300 epochs of ``epoch_size`` 600 iterations."""
    svg = SVGConfig(variant=variant, encoder="vgg", context=window.context, predict=window.predict)
    return VideoTrainConfig(svg=svg, preset="paper")


def quick(variant: str, window: WindowSpec) -> VideoTrainConfig:
    """The CPU budget: the DCGAN pair with smaller latents, batch 8, the three variants in
    about 30 minutes of the 2-core CPU together, training and scoring (9 minutes each)."""
    svg = SVGConfig(
        variant=variant,
        encoder="dcgan",
        g_dim=64,
        z_dim=16,
        rnn_size=128,
        context=window.context,
        predict=window.predict,
        batch_size=8,
    )
    return VideoTrainConfig(
        svg=svg,
        preset="quick",
        # Measured on the idle 2-core CPU (`seconds_per_iteration`, BAIR's 12-frame window):
        # 0.63 s an iteration with this DCGAN pair, 3.0 s with the VGG pair at these sizes.
        # 900 iterations took 10-11 minutes a variant in `gap reproduce` and scoring 3.6 with
        # 10 samples a window: 42 minutes for the three. 600 iterations and 5 samples fit 30.
        iterations=600,
        eval_every=150,
        eval_windows=32,
        checkpoint_every=150,
        log_every=10,
    )


def smoke(variant: str, window: WindowSpec) -> VideoTrainConfig:
    """A few iterations of a tiny model predicting 2 frames after the format's context."""
    svg = SVGConfig(
        variant=variant,
        encoder="dcgan",
        g_dim=8,
        z_dim=2,
        rnn_size=8,
        predictor_layers=1,
        context=window.context,
        predict=2,
        lr=1e-3,
        batch_size=2,
    )
    return VideoTrainConfig(
        svg=svg,
        preset="smoke",
        iterations=4,
        eval_every=2,
        eval_windows=2,
        checkpoint_every=2,
        log_every=1,
    )


PRESETS = {"paper": paper, "quick": quick, "smoke": smoke}


def with_data(config: VideoTrainConfig, train: VideoSequences) -> VideoTrainConfig:
    """The config with the SVG action size taken from the training windows."""
    return replace(config, svg=replace(config.svg, action_dim=int(train.actions.shape[2])))


# --- batches and steps ----------------------------------------------------------------------


def to_tensors(
    sequences: VideoSequences, indices: np.ndarray, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames (B, T, 3, 64, 64) float in [0, 1] and actions (B, T - 1, A) of some windows."""
    frames = torch.from_numpy(sequences.frames[indices]).to(device)
    actions = torch.from_numpy(sequences.actions[indices]).to(device)
    return frames.permute(0, 1, 4, 2, 3).float().div_(255.0), actions


def train_step(
    model: SVGModel,
    optimizer: torch.optim.Optimizer,
    frames: torch.Tensor,
    actions: torch.Tensor,
    noise: torch.Generator,
    runtime: Runtime,
) -> dict[str, torch.Tensor]:
    """One Adam step on the negative ELBO; returns the detached loss terms."""
    with runtime.autocast():
        total, terms = model.loss(frames, actions, noise)
    if not bool(torch.isfinite(total)):
        raise GapError(f"the loss became {float(total)}; the last checkpoint is kept")
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    return {"total": total.detach(), **terms}


@torch.no_grad()
def held_out_mse(
    model: SVGModel, test: VideoSequences, windows: int, seed: int, device: torch.device
) -> float:
    """Mean per-pixel MSE of the predicted frames of the first ``windows`` held-out windows,
    one learned-prior sample each from a generator seeded with ``seed`` (eval mode)."""
    was_training = model.training
    model.eval()
    generator = torch.Generator(device=device).manual_seed(seed)
    context, total, count = model.config.context, 0.0, 0
    batch = model.config.batch_size
    for start in range(0, min(windows, len(test)), batch):
        indices = np.arange(start, min(start + batch, windows, len(test)))
        frames, actions = to_tensors(test, indices, device)
        predicted = model.predict(frames, actions, generator)
        error = (predicted[:, context:] - frames[:, context:]).square().mean(dim=(1, 2, 3, 4))
        total, count = total + float(error.sum()), count + len(indices)
    model.train(was_training)
    return total / count


# --- run directories ------------------------------------------------------------------------


def read_run(run_dir: str | Path) -> dict[str, Any]:
    """The config.json of a video run, with its ``config`` parsed to a VideoTrainConfig."""
    path = Path(run_dir) / ckpt.CONFIG
    if not path.is_file():
        raise GapError(f"{run_dir} is not a video training run (no {ckpt.CONFIG})")
    stored = ckpt.read_json(path)
    if stored.get("kind") != RUN_KIND:
        raise GapError(f"{run_dir} holds a run that is not a video run (`gap video train`)")
    return {**stored, "config": VideoTrainConfig.from_dict(stored["config"])}


def load_model(run_dir: str | Path, device: torch.device) -> tuple[dict[str, Any], SVGModel]:
    """A video run's config.json (as ``read_run``) and its checkpointed model, in eval mode."""
    stored = read_run(run_dir)
    path = Path(run_dir) / ckpt.CHECKPOINT
    if not path.is_file():
        raise GapError(f"{run_dir} has no {ckpt.CHECKPOINT} yet; train it first")
    model = build_svg(stored["config"].svg).to(device)
    model.load_state_dict(ckpt.load_checkpoint(path, device)["model"])
    return stored, model.eval()


@dataclass
class VideoTrainResult:
    run_dir: Path
    iteration: int
    metrics: dict[str, float] = field(default_factory=dict)
    resumed_from: int = 0


class VideoTrainer:
    """Trains one SVG-LP variant on training windows into one run directory (resuming it)."""

    def __init__(
        self,
        config: VideoTrainConfig,
        train: VideoSequences,
        test: VideoSequences,
        run_dir: str | Path,
        *,
        data_path: str | None = None,
        data_format: str | None = None,
        progress: bool = True,
    ) -> None:
        for name, part in (("training", train), ("held-out", test)):
            shape = (part.frames.shape[1], part.actions.shape[2])
            if len(part) == 0 or shape != (config.svg.length, config.svg.action_dim):
                raise GapError(
                    f"{config.preset} {config.svg.variant} needs {name} windows of"
                    f" {config.svg.length} frames with {config.svg.action_dim}-dimensional"
                    f" actions, got {len(part)} of {shape[0]} frames with {shape[1]}"
                )
        self.config, self.train, self.test = config, train, test
        self.run_dir = Path(run_dir)
        self.progress = progress
        self.runtime = resolve_runtime(config.device, config.precision)
        device = self.runtime.device
        torch.manual_seed(config.seed)
        self.model = build_svg(config.svg).to(device)
        self.optimizer = make_optimizer(self.model, config.svg)
        self.rng = np.random.default_rng(config.seed)
        self.noise = torch.Generator(device=device).manual_seed(config.seed)
        self.iteration = 0
        self.metrics: dict[str, float] = {}
        self.stop_reason: str | None = None
        self._data = {
            "path": data_path,
            "format": data_format,
            "source": train.source,
            "train_windows": len(train),
            "test_windows": len(test),
            "train_fingerprint": fingerprint(train.source, train.frames, train.actions),
            "test_fingerprint": fingerprint(test.source, test.frames, test.actions),
        }
        self.resumed_from = self._prepare_run_dir()
        self._saved_iteration = self.resumed_from

    def _prepare_run_dir(self) -> int:
        def differences(stored: dict[str, Any]) -> list[str]:
            if stored.get("kind") != RUN_KIND:
                raise GapError(f"{self.run_dir} holds a run that is not a video run")
            found = config_differences(VideoTrainConfig.from_dict(stored["config"]), self.config)
            if stored["data"]["train_fingerprint"] != self._data["train_fingerprint"]:
                found.append(f"data: {stored['data']['path']} -> {self._data['path']}")
            return found

        record = {
            "kind": RUN_KIND,
            "config": self.config.to_dict(),
            "runtime": self.runtime.describe(),
            "data": self._data,
        }
        stored = ckpt.prepare_run_dir(self.run_dir, differences, record, {}, write=False)
        checkpoint = self.run_dir / ckpt.CHECKPOINT
        if stored is not None and checkpoint.exists():
            self._load(checkpoint)
        entry = {"from_iteration": self.iteration, "iterations": self.config.iterations}
        ckpt.prepare_run_dir(self.run_dir, differences, record, entry)
        return self.iteration

    def save(self) -> None:
        """Write the checkpoint (atomically) at the current iteration."""
        state = {
            "iteration": self.iteration,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": ckpt.rng_state(self.rng, self.noise),
            "metrics": self.metrics,
            "config": self.config.to_dict(),
        }
        ckpt.save_checkpoint(self.run_dir / ckpt.CHECKPOINT, state)
        self._saved_iteration = self.iteration

    def _load(self, path: Path) -> None:
        state = ckpt.load_checkpoint(path, self.runtime.device)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        ckpt.restore_rng_state(state["rng"], self.rng, self.noise)
        self.iteration = int(state["iteration"])
        self.metrics = dict(state["metrics"])

    def step(self) -> dict[str, torch.Tensor]:
        """One training iteration on a uniformly drawn batch of training windows."""
        indices = self.rng.integers(len(self.train), size=self.config.svg.batch_size)
        frames, actions = to_tensors(self.train, indices, self.runtime.device)
        return train_step(self.model, self.optimizer, frames, actions, self.noise, self.runtime)

    def run(self, on_iteration: Callable[[VideoTrainer], None] | None = None) -> VideoTrainResult:
        """Train to ``config.iterations``; ``on_iteration(self)`` runs after every step."""
        from torch.utils.tensorboard import SummaryWriter  # slow import, only when training

        config = self.config
        purge = self.iteration if self.resumed_from else None
        writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=purge)
        bar = tqdm(
            total=config.iterations,
            initial=self.iteration,
            desc=f"train {config.svg.variant}",
            disable=not self.progress,
            dynamic_ncols=True,
            unit="it",
        )
        sums: dict[str, float] = {}
        count, started = 0, time.perf_counter()
        self.model.train()
        try:
            with stop_signals(
                lambda name: setattr(self, "stop_reason", name),
                lambda: self.stop_reason is not None,
            ):
                while self.iteration < config.iterations:
                    if self.stop_reason is not None:
                        self._finish(writer)
                        bar.close()
                        print(
                            f"stopped ({self.stop_reason}) at iteration {self.iteration};"
                            " checkpoint saved. Re-run the same command to resume.",
                            file=sys.stderr,
                        )
                        raise TrainingInterrupted
                    terms = self.step()
                    self.iteration += 1
                    bar.update(1)
                    for key, value in terms.items():
                        sums[key] = sums.get(key, 0.0) + float(value)
                    count += 1
                    if (
                        self.iteration % config.log_every == 0
                        or self.iteration == config.iterations
                    ):
                        for key, value in sums.items():
                            writer.add_scalar(f"loss/{key}", value / count, self.iteration)
                        rate = count / max(time.perf_counter() - started, 1e-9)
                        writer.add_scalar("perf/iterations_per_s", rate, self.iteration)
                        bar.set_postfix(loss=f"{sums['total'] / count:.4g}", refresh=False)
                        sums, count, started = {}, 0, time.perf_counter()
                    if self.iteration % config.eval_every == 0:
                        self._evaluate(writer)
                    if self.iteration % config.checkpoint_every == 0:
                        self.save()
                    if on_iteration is not None:
                        on_iteration(self)
                self._finish(writer)
        finally:
            bar.close()
            writer.close()
        return VideoTrainResult(self.run_dir, self.iteration, dict(self.metrics), self.resumed_from)

    def _finish(self, writer: Any) -> None:
        """The held-out error and the checkpoint at the current iteration, unless done."""
        if self.metrics.get("iteration") != self.iteration:
            self._evaluate(writer)
        if self._saved_iteration != self.iteration or not (self.run_dir / ckpt.CHECKPOINT).exists():
            self.save()

    def _evaluate(self, writer: Any) -> None:
        config, device = self.config, self.runtime.device
        mse = held_out_mse(self.model, self.test, config.eval_windows, config.seed, device)
        writer.add_scalar("held_out/mse", mse, self.iteration)
        writer.flush()
        self.metrics = {"iteration": self.iteration, "held_out/mse": mse}
        ckpt.write_json(self.run_dir / ckpt.METRICS, self.metrics)

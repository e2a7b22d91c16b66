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

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import gap.runs as ckpt
from gap.data.dataset import fingerprint
from gap.errors import GapError
from gap.training.config import DEVICES, PRECISIONS, config_differences
from gap.training.evaluation import eval_mode
from gap.training.loop import TrainingLoop
from gap.training.runtime import resolve_runtime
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
        # Measured on the idle 2-core CPU (BAIR's 12-frame window):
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
    """A few iterations of a tiny `quick` model predicting 2 frames after the format's context."""
    config = quick(variant, window)
    svg = replace(
        config.svg,
        g_dim=8,
        z_dim=2,
        rnn_size=8,
        predictor_layers=1,
        predict=2,
        lr=1e-3,
        batch_size=2,
    )
    return replace(
        config,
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


# --- batches and the held-out error ---------------------------------------------------------


def to_tensors(
    sequences: VideoSequences, indices: np.ndarray, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames (B, T, 3, 64, 64) float in [0, 1] and actions (B, T - 1, A) of some windows."""
    frames = torch.from_numpy(sequences.frames[indices]).to(device)
    actions = torch.from_numpy(sequences.actions[indices]).to(device)
    return frames.permute(0, 1, 4, 2, 3).float().div_(255.0), actions


@torch.no_grad()
def held_out_mse(
    model: SVGModel, test: VideoSequences, windows: int, seed: int, device: torch.device
) -> float:
    """Mean per-pixel MSE of the predicted frames of the first ``windows`` held-out windows,
    one learned-prior sample each from a generator seeded with ``seed`` (eval mode)."""
    generator = torch.Generator(device=device).manual_seed(seed)
    context, total, count = model.config.context, 0.0, 0
    batch = model.config.batch_size
    with eval_mode(model):
        for start in range(0, min(windows, len(test)), batch):
            indices = np.arange(start, min(start + batch, windows, len(test)))
            frames, actions = to_tensors(test, indices, device)
            predicted = model.predict(frames, actions, generator)
            error = (predicted[:, context:] - frames[:, context:]).square().mean(dim=(1, 2, 3, 4))
            total, count = total + float(error.sum()), count + len(indices)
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


class VideoTrainer(TrainingLoop):
    """Trains one SVG-LP variant on training windows into one run directory (resuming it)."""

    wall_rate = True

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
        self.label = config.svg.variant
        self.runtime = resolve_runtime(config.device, config.precision)
        device = self.runtime.device
        torch.manual_seed(config.seed)
        self.model = build_svg(config.svg).to(device)
        self.optimizer = make_optimizer(self.model, config.svg)
        self.rng = np.random.default_rng(config.seed)
        self.noise = torch.Generator(device=device).manual_seed(config.seed)
        self.iteration = 0
        self.metrics: dict[str, float] = {}
        self._data = {
            "path": data_path,
            "format": data_format,
            "source": train.source,
            "train_windows": len(train),
            "test_windows": len(test),
            "train_fingerprint": fingerprint(train.source, train.frames, train.actions),
            "test_fingerprint": fingerprint(test.source, test.frames, test.actions),
        }

        def differences(stored: dict[str, Any]) -> list[str]:
            if stored.get("kind") != RUN_KIND:
                raise GapError(f"{self.run_dir} holds a run that is not a video run")
            found = config_differences(VideoTrainConfig.from_dict(stored["config"]), config)
            if stored["data"]["train_fingerprint"] != self._data["train_fingerprint"]:
                found.append(f"data: {stored['data']['path']} -> {self._data['path']}")
            return found

        record = {
            "kind": RUN_KIND,
            "config": config.to_dict(),
            "runtime": self.runtime.describe(),
            "data": self._data,
        }
        self.resumed_from = self._resume(differences, record)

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

    def _step(self) -> tuple[dict[str, float], None]:
        """One Adam step on the negative ELBO of a uniformly drawn batch of training windows."""
        indices = self.rng.integers(len(self.train), size=self.config.svg.batch_size)
        frames, actions = to_tensors(self.train, indices, self.runtime.device)
        with self.runtime.autocast():
            total, terms = self.model.loss(frames, actions, self.noise)
        if not bool(torch.isfinite(total)):
            raise GapError(f"the loss became {float(total)}; the last checkpoint is kept")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        return {key: float(value) for key, value in {"total": total, **terms}.items()}, None

    def _periodic(self, writer: Any) -> None:
        if self.iteration % self.config.eval_every == 0:
            self._evaluate(writer)
        if self.iteration % self.config.checkpoint_every == 0:
            self.save()

    def _evaluate(self, writer: Any) -> None:
        config, device = self.config, self.runtime.device
        mse = held_out_mse(self.model, self.test, config.eval_windows, config.seed, device)
        writer.add_scalar("held_out/mse", mse, self.iteration)
        writer.flush()
        self.metrics = {"iteration": self.iteration, "held_out/mse": mse}
        ckpt.write_json(self.run_dir / ckpt.METRICS, self.metrics)

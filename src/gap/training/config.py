"""The typed training configuration; presets (training/presets.py) build complete instances."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from gap.errors import GapError
from gap.models.config import ModelConfig

GOAL_SOURCES = ("episode", "past")  # where episode goals come from (training/batches.py)

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16")
# Fields a re-run may change on an existing run directory without refusing to resume.
# The learning-rate decay is one of them, so that a decay can branch off any checkpoint of a
# run trained at a constant rate (docs/models.md, "A learning-rate decay at the end").
RESUMABLE_FIELDS = frozenset(
    {
        "iterations",
        "device",
        "checkpoint_every",
        "log_every",
        "image_every",
        "eval_every",
        "lr_decay_iterations",
        "snapshot_every",
    }
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (the run directory stores it as JSON)."""

    model: str
    preset: str
    iterations: int
    batch_size: int
    lr: float
    adam_eps: float
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"  # auto: bf16 autocast where the hardware has bf16, else fp32
    chunk_length: int = 30  # sub-trajectory length; its last frame is the relabelled goal
    # Beyond the paper (0): the fraction of samples whose goal is a frame drawn uniformly from
    # the whole episode instead of the chunk's last (training/batches.py; docs/models.md)
    episode_goal_fraction: float = 0.0
    # Where those goals come from: "episode" (any frame) or "past" (a frame at or before the
    # window's first; docs/models.md, "Goals from the past")
    episode_goals_from: str = "episode"
    # Beyond the paper (0): the fraction of samples that start an episode sharing its reset
    # with others (`gap collect --branches`) and take a sibling's chunk-end frame as the goal
    sibling_goal_fraction: float = 0.0
    # Beyond the paper (0): the fraction of samples whose window starts the episode (chunk 0,
    # offset 0) with the chunk-end goal, the relabelled sample of the states planning starts in
    start_window_fraction: float = 0.0
    # Beyond the paper (0): the fraction of samples whose window pushes a block more than
    # push_threshold along +x, -x, +y or -y, the four equally often (training/push_windows.py)
    push_window_fraction: float = 0.0
    push_threshold: float = 0.1
    horizon_every: int = 50_000  # K: the horizon grows by one every K iterations ...
    horizon_cap: int = 10  # ... up to this cap: H = min(iteration // K, cap)
    kl_warmup: int = 1_000  # the KL weight ramps linearly from 0 over this many iterations
    # Beyond the paper (0: full weight from the start): the latent consistency weight ramps
    # linearly from 0 over this many iterations (docs/models.md, "The goal-image plateau")
    consistency_warmup: int = 0
    episodes: int | None = None  # use only the first N episodes of the dataset (None: all)
    held_out_fraction: float = 0.1  # episodes kept out of training for the held-out error
    eval_every: int = 2_000
    eval_samples: int = 64
    eval_horizon: int = 15  # held-out error is measured over this many predicted steps
    checkpoint_every: int = 5_000
    # Every N iterations a weights-only file snapshots/iter-NNNNNNN.pt that `gap eval
    # --iteration` plans with (0: none, every preset's), kept beside the one checkpoint
    snapshot_every: int = 0
    log_every: int = 50
    image_every: int = 5_000
    # Exponential moving average of the weights (not in the paper; 0 = off): the held-out
    # metrics, the images and every planner use the average, training the raw weights.
    ema_decay: float = 0.0
    # Beyond the paper (0: a constant rate): the learning rate falls from lr to 0 along a
    # half cosine over the last N of the run's iterations
    lr_decay_iterations: int = 0
    model_config: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        positive = (
            "iterations",
            "batch_size",
            "chunk_length",
            "horizon_every",
            "eval_every",
            "eval_samples",
            "checkpoint_every",
            "log_every",
            "image_every",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise GapError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.snapshot_every < 0:
            raise GapError(f"snapshot_every must be at least 0, got {self.snapshot_every}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise GapError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.lr <= 0 or self.adam_eps <= 0:
            raise GapError("lr and adam_eps must be positive")
        if not 0 <= self.lr_decay_iterations <= self.iterations:
            raise GapError(
                f"lr_decay_iterations must be in [0, iterations = {self.iterations}],"
                f" got {self.lr_decay_iterations}"
            )
        non_negative = (
            self.horizon_cap,
            self.eval_horizon,
            self.kl_warmup,
            self.consistency_warmup,
        )
        if min(non_negative) < 0:
            raise GapError(
                "horizon_cap, eval_horizon, kl_warmup and consistency_warmup must be non-negative"
            )
        if self.chunk_length < 2:
            raise GapError("chunk_length must be at least 2")
        if not 0.0 <= self.episode_goal_fraction <= 1.0:
            raise GapError(
                f"episode_goal_fraction must be in [0, 1], got {self.episode_goal_fraction}"
            )
        if not 0.0 <= self.sibling_goal_fraction <= 1.0:
            raise GapError(
                f"sibling_goal_fraction must be in [0, 1], got {self.sibling_goal_fraction}"
            )
        if not 0.0 <= self.start_window_fraction <= 1.0:
            raise GapError(
                f"start_window_fraction must be in [0, 1], got {self.start_window_fraction}"
            )
        if not 0.0 <= self.push_window_fraction <= 1.0:
            raise GapError(
                f"push_window_fraction must be in [0, 1], got {self.push_window_fraction}"
            )
        if self.push_threshold <= 0:
            raise GapError(f"push_threshold must be positive, got {self.push_threshold}")
        if self.episode_goals_from not in GOAL_SOURCES:
            raise GapError(
                f"episode_goals_from must be one of {', '.join(GOAL_SOURCES)},"
                f" got {self.episode_goals_from!r}"
            )
        if not 0 < self.held_out_fraction < 1:
            raise GapError("held_out_fraction must be between 0 and 1")
        if self.episodes is not None and self.episodes < 2:
            raise GapError("episodes must be at least 2 (one is held out)")
        if self.device not in DEVICES:
            raise GapError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.precision not in PRECISIONS:
            raise GapError(f"precision must be one of {', '.join(PRECISIONS)}")

    def horizon(self, iteration: int, max_horizon: int) -> int:
        """The curriculum: H = min(iteration // K, cap), never beyond what the model allows."""
        return min(iteration // self.horizon_every, self.horizon_cap, max_horizon)

    def learning_rate(self, iteration: int) -> float:
        """The rate of the step from ``iteration``: lr, then a half cosine to 0 over the last
        ``lr_decay_iterations`` of the run."""
        start = self.iterations - self.lr_decay_iterations
        if self.lr_decay_iterations == 0 or iteration < start:
            return self.lr
        progress = (iteration - start) / self.lr_decay_iterations
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * progress))

    def kl_scale(self, iteration: int) -> float:
        """KL warm-up: the fraction of beta applied at this iteration (0 -> 1)."""
        return _ramp(iteration, self.kl_warmup)

    def consistency_scale(self, iteration: int) -> float:
        """Consistency warm-up: the fraction of the consistency weight applied (0 -> 1)."""
        return _ramp(iteration, self.consistency_warmup)

    def with_overrides(self, **overrides: Any) -> TrainConfig:
        """A copy with the given non-None fields replaced."""
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["model_config"] = self.model_config.to_dict()
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        values = dict(values)
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise GapError(f"unknown training config fields: {', '.join(sorted(unknown))}")
        values["model_config"] = ModelConfig.from_dict(values.get("model_config", {}))
        return cls(**values)


def config_differences(old: TrainConfig, new: TrainConfig) -> list[str]:
    """Fields (outside RESUMABLE_FIELDS) whose values differ, as 'name: old -> new'."""
    a, b = _flatten(old.to_dict()), _flatten(new.to_dict())
    return [
        f"{key}: {a.get(key)!r} -> {b.get(key)!r}"
        for key in sorted(set(a) | set(b))
        if key not in RESUMABLE_FIELDS and a.get(key) != b.get(key)
    ]


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _ramp(iteration: int, length: int) -> float:
    """A linear warm-up from 0 at iteration 0 to 1 at ``length`` (1 throughout when 0)."""
    return 1.0 if length == 0 else min(1.0, iteration / length)

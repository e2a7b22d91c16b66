"""The typed training configuration; presets (training/presets.py) build complete instances."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from gap.errors import GapError
from gap.models.config import ModelConfig
from gap.removed_options import TRAIN_FIELDS, refuse_removed_fields

DEVICES = ("auto", "cpu", "cuda")
# Which windows of a chunk are rollouts: "random", one uniform start offset per sample (the
# quick presets'), or "every" start offset whose H steps fit (the authors' train_gap.py L138)
START_OFFSETS = ("random", "every")
PRECISIONS = ("auto", "fp32", "bf16")
# Fields a re-run may change on an existing run directory without refusing to resume.
RESUMABLE_FIELDS = frozenset(
    {"iterations", "device", "checkpoint_every", "log_every", "image_every", "eval_every"}
    | {"snapshot_every"}
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (the run directory stores it as JSON); the
    defaults of the schedule are the paper's (`presets.paper`)."""

    model: str
    preset: str
    iterations: int = 300_000
    batch_size: int = 32
    lr: float = 1e-4
    adam_eps: float = 1e-4
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"  # auto: bf16 autocast where the hardware has bf16, else fp32
    chunk_length: int = 30  # sub-trajectory length; its last frame is the relabelled goal
    # "every": each sample is a whole chunk and every start offset a rollout, 30 - H per
    # chunk (the authors'); "random": one offset per sample (training/batches.py)
    start_offsets: str = "random"
    horizon_every: int = 50_000  # K: the horizon grows by one every K iterations ...
    horizon_cap: int = 10  # ... up to this cap: H = min(iteration // K, cap)
    kl_warmup: int = 1_000  # the KL weight ramps linearly from 0 over this many iterations
    episodes: int | None = None  # use only the first N episodes of the dataset (None: all)
    held_out_fraction: float = 0.1  # episodes kept out of training for the held-out error
    eval_every: int = 5_000
    eval_samples: int = 128
    eval_horizon: int = 15  # held-out error is measured over this many predicted steps
    checkpoint_every: int = 10_000
    # Every N iterations a weights-only file snapshots/iter-NNNNNNN.pt that `gap eval
    # --iteration` plans with (0: none, every preset's), kept beside the one checkpoint
    snapshot_every: int = 0
    log_every: int = 100
    image_every: int = 10_000
    model_config: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        positive = ("iterations", "batch_size", "chunk_length", "horizon_every", "eval_every")
        positive += ("eval_samples", "checkpoint_every", "log_every", "image_every")
        for name in positive:
            if getattr(self, name) < 1:
                raise GapError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.snapshot_every < 0:
            raise GapError(f"snapshot_every must be at least 0, got {self.snapshot_every}")
        if self.lr <= 0 or self.adam_eps <= 0:
            raise GapError("lr and adam_eps must be positive")
        if min(self.horizon_cap, self.eval_horizon, self.kl_warmup) < 0:
            raise GapError("horizon_cap, eval_horizon and kl_warmup must be non-negative")
        if self.chunk_length < 2:
            raise GapError("chunk_length must be at least 2")
        if not 0 < self.held_out_fraction < 1:
            raise GapError("held_out_fraction must be between 0 and 1")
        if self.episodes is not None and self.episodes < 2:
            raise GapError("episodes must be at least 2 (one is held out)")
        if self.start_offsets not in START_OFFSETS:
            raise GapError(
                f"start_offsets must be one of {', '.join(START_OFFSETS)},"
                f" got {self.start_offsets!r}"
            )
        model = self.model_config
        if self.start_offsets == "every" and (
            model.action_history or model.consistency_weight or model.prediction_weight != 1
        ):
            raise GapError(
                "start_offsets 'every' is the authors' objective: it needs action_history 0,"
                " consistency 0 and prediction_weight 1"
            )
        if self.device not in DEVICES:
            raise GapError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.precision not in PRECISIONS:
            raise GapError(f"precision must be one of {', '.join(PRECISIONS)}")

    def horizon(self, iteration: int, max_horizon: int) -> int:
        """The curriculum: H = min(iteration // K, cap), never beyond what the model allows."""
        return min(iteration // self.horizon_every, self.horizon_cap, max_horizon)

    def kl_scale(self, iteration: int) -> float:
        """KL warm-up: the fraction of beta applied at this iteration, linear from 0 at
        iteration 0 to 1 at ``kl_warmup`` (1 throughout when that is 0)."""
        return 1.0 if self.kl_warmup == 0 else min(1.0, iteration / self.kl_warmup)

    def with_overrides(self, **overrides: Any) -> TrainConfig:
        """A copy with the given non-None fields replaced."""
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["model_config"] = self.model_config.to_dict()
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The config a run folder stored (fields of removed options at their off values are
        dropped; `gap.removed_options`)."""
        values = refuse_removed_fields(values, TRAIN_FIELDS, "training config")
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise GapError(f"unknown training config fields: {', '.join(sorted(unknown))}")
        values["model_config"] = ModelConfig.from_dict(values.get("model_config", {}))
        return cls(**values)


def config_differences(
    old: Any, new: Any, resumable: frozenset[str] = RESUMABLE_FIELDS
) -> list[str]:
    """The fields (outside ``resumable``) of two configs' ``to_dict()`` whose values differ,
    as 'name: old -> new' (nested fields as 'outer.inner')."""
    a, b = _flatten(old.to_dict()), _flatten(new.to_dict())
    return [
        f"{key}: {a.get(key)!r} -> {b.get(key)!r}"
        for key in sorted(set(a) | set(b))
        if key not in resumable and a.get(key) != b.get(key)
    ]


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat

"""RIG's typed configuration and its three presets (`paper`, `quick`, `smoke`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from gap.errors import GapError

# Fields a rerun may change on an existing RIG run without refusing to resume.
RESUMABLE_FIELDS = frozenset(
    {"steps", "device", "eval_every", "checkpoint_every", "plateau_patience"}
)


@dataclass(frozen=True)
class RigConfig:
    """Everything that determines a RIG run: the VAE's training preset and the SAC run
    (``rollout_goals`` and ``prior_goals``: the replay goal shares of `ImaginedGoalBuffer`)."""

    preset: str
    steps: int  # environment steps over all workers
    vae_preset: str  # the training preset (gap.training.presets) of the VAE
    vae_iterations: int | None = None  # None: the VAE preset's own
    workers: int = 2  # environment processes; their frames are encoded as one batch
    episode_steps: int = 50  # training episodes (the dataset's length); evaluation runs 30
    batch_size: int = 256
    buffer_size: int = 1_000_000
    learning_starts: int = 10_000
    updates_per_step: float = 1.0  # SAC gradient steps per environment step
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    net: tuple[int, ...] = (256, 256)
    rollout_goals: float = 0.2
    prior_goals: float = 0.5
    eval_every: int = 50_000
    eval_trials: int = 20  # per task of the scene, on seeds other than `gap eval`'s
    checkpoint_every: int = 50_000
    # Stop before `steps` after this many evaluations in a row without a new best success
    # or final latent distance (gap.rig.plateau); 0: always run all `steps`.
    plateau_patience: int = 0
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        positive = ("steps", "workers", "episode_steps", "batch_size", "buffer_size")
        for name in (*positive, "eval_every", "checkpoint_every", "eval_trials"):
            if getattr(self, name) < 1:
                raise GapError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.plateau_patience < 0:
            raise GapError(f"plateau_patience must be at least 0, got {self.plateau_patience}")
        if self.rollout_goals <= 0 or self.prior_goals < 0:
            raise GapError("rollout_goals must be positive and prior_goals non-negative")
        if self.rollout_goals + self.prior_goals > 1:
            raise GapError("rollout_goals + prior_goals must be at most 1")
        if self.updates_per_step <= 0:
            raise GapError("updates_per_step must be positive")

    @property
    def gradient_steps(self) -> int:
        """SAC updates after each vectorised step (``workers`` environment steps)."""
        return max(1, round(self.updates_per_step * self.workers))

    def with_overrides(self, **overrides: Any) -> RigConfig:
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "net": list(self.net)}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RigConfig:
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise GapError(f"unknown RIG config fields: {', '.join(sorted(unknown))}")
        return cls(**{**values, "net": tuple(values.get("net", (256, 256)))})


def paper() -> RigConfig:
    """The paper's RIG (appendix): 3,000,000 environment steps of SAC with RLkit's defaults,
    two hidden layers of 256, lr 3e-4, gamma 0.99, tau 0.005, batch 256, automatic entropy
    tuning, a 1e6-transition buffer, one update per step, 50-step episodes; the VAE of the
    `paper` training preset."""
    return RigConfig(preset="paper", steps=3_000_000, vae_preset="paper")


def quick() -> RigConfig:
    """About 30 minutes of the 2-core CPU after the VAE's quick training (4-5 minutes): one
    update per two environment steps runs 54 steps/s there (docs/rig.md, measured)."""
    return RigConfig(
        preset="quick",
        steps=90_000,
        vae_preset="quick",
        buffer_size=90_000,
        learning_starts=2_000,
        updates_per_step=0.5,
        eval_every=10_000,
        eval_trials=10,
        checkpoint_every=10_000,
    )


def plateau() -> RigConfig:
    """The quick RIG run until its curve flattens (5 evaluations of 20 trials a task, 50,000
    steps, without a new best), capped at 300,000 steps: `gap reproduce --preset compare`."""
    return replace(
        quick(),
        preset="plateau",
        steps=300_000,
        buffer_size=300_000,
        eval_trials=20,
        plateau_patience=5,
    )


def smoke() -> RigConfig:
    """A few hundred steps on the smoke VAE, so that tests train, checkpoint and resume."""
    return RigConfig(
        preset="smoke",
        steps=200,
        vae_preset="smoke",
        episode_steps=20,
        batch_size=32,
        buffer_size=1_000,
        learning_starts=50,
        net=(32, 32),
        eval_every=100,
        eval_trials=2,
        checkpoint_every=100,
    )


PRESETS = {"paper": paper, "quick": quick, "plateau": plateau, "smoke": smoke}

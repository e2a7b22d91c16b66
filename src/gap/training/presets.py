"""Named training presets: `paper`, `quick` and `smoke`, each a function of the model name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from gap.models.config import ModelConfig
from gap.training.config import TrainConfig

# The authors' objective (train_gap.py, model.py): every rolled latent decoded against its
# frame's target, no consistency term; a plain MLP z' = f(z, a) with PyTorch's default init.
AUTHORS_MODEL = ModelConfig(dynamics_init="default")


def paper(model: str) -> TrainConfig:
    """The paper's schedule (section 4, appendix A), and the authors' code where the paper
    is silent (docs/departures.md).

    300,000 iterations of Adam (lr 1e-4, eps 1e-4) at batch 32 chunks on all 2,000
    episodes; every start offset of each chunk is a rollout, every rolled latent decoded
    (32 x (30 - H) rollouts an iteration); the horizon starts at 0 and grows by one every
    K = 50,000 iterations (so it reaches 5; the cap of 10 is the authors' code's); a plain
    MLP dynamics with PyTorch's default init; goals the chunk's last frame (every preset's).
    Beyond the authors', as in every preset: He init of the encoder and decoder, a posterior
    starting at std 0.05, beta = 1e-3 reached by a 1,000-iteration KL warm-up
    (docs/models.md: without them training stalls on the mean target), and bf16 autocast
    where the hardware has it.
    """
    return TrainConfig(model, "paper", start_offsets="every", model_config=AUTHORS_MODEL)


# The objective of the quick preset, beyond the paper (docs/history.md, "Dynamics a planner
# can use"): the rollout is tied to the encoder by the latent consistency term instead of
# decoded predictions, scored on 3 random steps of each sample; the dynamics is residual,
# sees the last 8 actions, and starts as the identity (its last layer zero-initialised:
# docs/history.md, "Zero-initialised dynamics over training seeds").
QUICK_MODEL = ModelConfig(
    consistency_weight=1.0,
    consistency_steps=3,
    prediction_weight=0.0,
    residual_dynamics=True,
    action_history=8,
    dynamics_init_scale=0.0,
)


def quick(model: str) -> TrainConfig:
    """The quick reproduction's schedule, every model alike: 5,000 iterations at batch 32,
    lr 3e-4, on the first 400 episodes, the horizon growing by one every 150 iterations to
    15 (the planning horizon), with the objective `QUICK_MODEL` and the chunk-end goals.
    `gap reproduce --preset quick` sets its own budget per scene. Each choice's
    measurement: docs/models.md, "Why the quick preset is what it is".
    """
    return TrainConfig(
        model=model,
        preset="quick",
        iterations=5_000,
        lr=3e-4,
        horizon_every=150,
        horizon_cap=15,
        episodes=400,
        eval_every=500,
        checkpoint_every=500,
        log_every=25,
        image_every=1_000,
        model_config=QUICK_MODEL,
    )


AUTHORS_HORIZON_CAP = 5  # the authors' 300,000 iterations end at H = 5


def authors(model: str) -> TrainConfig:
    """The authors' objective at the quick budget: `AUTHORS_MODEL` and their curriculum
    scaled to the budget (H = 0 for the first sixth of the iterations, then one more step
    each sixth, to 5; `at_budget` keeps the scaling for other budgets).
    The quick budget's schedule otherwise: lr 3e-4, 400 episodes, batch 32 with one random
    start offset per chunk (every offset would be 26-30 x the compute: docs/departures.md).
    """
    config = replace(
        quick(model),
        preset="authors",
        horizon_cap=AUTHORS_HORIZON_CAP,
        model_config=AUTHORS_MODEL,
    )
    return at_budget(config, config.iterations)


def at_budget(config: TrainConfig, iterations: int) -> TrainConfig:
    """``config`` trained for ``iterations``: the `authors` preset's curriculum scales with
    the budget (the horizon grows every iterations / 6); every other preset keeps its own."""
    if config.preset == "authors":
        horizon_every = max(1, iterations // (AUTHORS_HORIZON_CAP + 1))
        return replace(config, iterations=iterations, horizon_every=horizon_every)
    return replace(config, iterations=iterations)


def smoke(model: str) -> TrainConfig:
    """A few iterations on tiny data so that tests run the whole pipeline in seconds."""
    return TrainConfig(
        model=model,
        preset="smoke",
        iterations=6,
        batch_size=4,
        lr=1e-3,
        horizon_every=2,
        horizon_cap=2,
        kl_warmup=3,
        held_out_fraction=0.25,
        eval_every=3,
        eval_samples=4,
        eval_horizon=3,
        checkpoint_every=3,
        log_every=1,
        image_every=3,
    )


PRESETS: dict[str, Callable[[str], TrainConfig]] = {
    preset.__name__: preset for preset in (paper, quick, authors, smoke)
}

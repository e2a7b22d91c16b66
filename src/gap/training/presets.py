"""Named training presets: `paper`, `quick` and `smoke`, each a function of the model name."""

from __future__ import annotations

from collections.abc import Callable

from gap.models.config import ModelConfig
from gap.training.config import TrainConfig


def paper(model: str) -> TrainConfig:
    """The paper's schedule (section 4, appendix A; the authors' code for eps and the cap).

    300,000 iterations of Adam (lr 1e-4, eps 1e-4) at batch 32 on all 2,000 episodes; the
    horizon starts at 0 and grows by one every K = 50,000 iterations (so it reaches 5;
    the cap of 10 is the authors' code's). Beyond the paper, as in every preset: He init,
    a posterior starting at std 0.05, beta = 1e-3 reached by a 1,000-iteration KL warm-up
    (docs/models.md: without them training stalls on the mean target), and bf16 autocast
    where the hardware has it.
    """
    return TrainConfig(
        model=model,
        preset="paper",
        iterations=300_000,
        batch_size=32,
        lr=1e-4,
        adam_eps=1e-4,
        horizon_every=50_000,
        horizon_cap=10,
        eval_every=5_000,
        eval_samples=128,
        checkpoint_every=10_000,
        log_every=100,
        image_every=10_000,
        model_config=ModelConfig(),
    )


def quick(model: str) -> TrainConfig:
    """The quick reproduction's schedule: about 7 minutes per model on the 2-core CPU.

    Chosen before planning existed, by the held-out image error of multi-step predictions
    (mean over 15 predicted steps, 128 fixed held-out sub-trajectories) on 400 collected
    block-scene episodes, batch 32, bf16 (single seeds; the CPU was shared, so the minutes
    are provisional):

    - GAP, K = 400, cap 6: 0.0150 at 500 iterations, 0.0106 at 1,500, 0.0088 at 2,500,
      0.0087 at 3,000, 0.0086 at 3,500, 0.0088 at 4,000 (414 s); flat after 2,500.
      Standard: 0.0197 at 1,000, 0.0109 at 2,500, 0.0102 at 4,000 (433 s), still falling a
      little. 4,000 keeps a margin for the slower Standard and the door scene (unmeasured).
    - A faster curriculum (K = 300, cap 8) was no better: 0.0087 at 3,000 and 3,376.
    - lr 3e-4: the encoder leaves the "mean target" plateau after 300-400 iterations (see
      docs/models.md); at 1e-3 most ReLUs of the encoder's middle layers died within a few
      hundred iterations (measured before He init was in place); 1e-4 (the paper's) was
      not run in the final setting.
    - Data: the first 400 episodes (what `gap reproduce --preset quick` collects); the
      effect of fewer or more episodes was not measured.

    For scale: copying s_t to every future step scores 0.0078 and outputting the goal image
    0.0106 on the same batch: at this budget the models are still far from converged (the
    paper trains 300,000 iterations).
    """
    return TrainConfig(
        model=model,
        preset="quick",
        iterations=4_000,
        batch_size=32,
        lr=3e-4,
        adam_eps=1e-4,
        horizon_every=400,
        horizon_cap=6,
        episodes=400,
        eval_every=500,
        eval_samples=128,
        checkpoint_every=500,
        log_every=25,
        image_every=1_000,
        model_config=ModelConfig(),
    )


def smoke(model: str) -> TrainConfig:
    """A few iterations on tiny data so that tests run the whole pipeline in seconds."""
    return TrainConfig(
        model=model,
        preset="smoke",
        iterations=6,
        batch_size=4,
        lr=1e-3,
        adam_eps=1e-4,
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
        model_config=ModelConfig(),
    )


PRESETS: dict[str, Callable[[str], TrainConfig]] = {"paper": paper, "quick": quick, "smoke": smoke}

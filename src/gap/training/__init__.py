"""Training: relabelled sub-trajectory batches, presets, the resumable trainer and `gap train`.

`gap.training.trainer.Trainer` is the loop; it is not imported here so that `gap --help`
stays fast.
"""

from gap.training.config import TrainConfig
from gap.training.presets import PRESETS

__all__ = ["PRESETS", "TrainConfig"]

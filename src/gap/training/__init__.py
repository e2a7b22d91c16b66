"""Training: relabelled sub-trajectory batches, presets, held-out evaluation and the
resumable trainer (`gap.training.trainer.Trainer`)."""

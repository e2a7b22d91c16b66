"""The code after the removal of the options that measured no gain (docs/history.md) trains
as the code before it did: values recorded at the git tag ``options-archive``.

tests/data/equivalence/ holds what that code gave, on one thread as each pytest-xdist
worker has here: a short quick-preset GAP training's held-out metrics on the session's tiny
block dataset, and (tests/test_pipeline.py) the smoke reproduction's trials and success
table.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from gap.training.presets import quick
from gap.training.trainer import Trainer

RECORDED = Path(__file__).parent / "data" / "equivalence"


def test_a_short_quick_training_gives_the_held_out_metrics_recorded_before_the_cleanup(
    tiny_blocks_dataset, tmp_path
):
    # 12 iterations with the horizon growing every iteration: the quick objective's
    # consistency steps, action history, residual zero-initialised dynamics, episode goals
    config = replace(
        quick("gap"),
        iterations=12,
        horizon_every=1,
        eval_every=6,
        eval_samples=8,
        checkpoint_every=6,
        image_every=12,
        log_every=6,
        device="cpu",
        precision="fp32",
    )
    result = Trainer(config, tiny_blocks_dataset, tmp_path / "run", progress=False).run()
    recorded = json.loads((RECORDED / "quick_training_metrics.json").read_text())
    assert set(result.metrics) == set(recorded)
    for name, value in recorded.items():
        # to the digit on this kind of host; float32 kernels of other CPUs may differ in the
        # last place
        assert result.metrics[name] == pytest.approx(value, rel=1e-5, abs=1e-9), name

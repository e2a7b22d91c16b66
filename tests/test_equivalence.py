"""The code after the removal of the options that measured no gain (docs/history.md) trains
as the code before it did: values recorded at commit 92fc029, the parent of the removal.

tests/data/equivalence/ holds what that code gave, on one thread as each pytest-xdist
worker has here: a short quick-preset GAP training's held-out metrics on a tiny
`gap/Blocks-v0` dataset, and (tests/test_pipeline.py) the smoke reproduction's trials and success
table. Float32 kernels differ between kinds of CPU (on another one the same training's
metrics moved by up to 4 %, and CEM then plans other trials), so the values hold on the kind
of host named in ``host.json`` and the tests skip elsewhere.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from gap.training.presets import quick
from gap.training.runtime import cpu_name
from gap.training.trainer import Trainer

RECORDED = Path(__file__).parent / "data" / "equivalence"


def skip_on_another_kind_of_host() -> None:
    """Skip, naming both, where this CPU is not the kind the values were recorded on."""
    recorded = json.loads((RECORDED / "host.json").read_text())
    here = {"cpu": cpu_name(), "cpu_capability": torch.backends.cpu.get_cpu_capability()}
    if {key: recorded[key] for key in here} != here:
        pytest.skip(f"recorded on {recorded['cpu']} ({recorded['cpu_capability']}), this is {here}")


def test_a_short_quick_training_gives_the_held_out_metrics_recorded_before_the_cleanup(
    tiny_blocks_v0_dataset, tmp_path
):
    skip_on_another_kind_of_host()
    # 12 iterations with the horizon growing every iteration: the quick objective's
    # consistency steps, action history, residual zero-initialised dynamics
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
    result = Trainer(config, tiny_blocks_v0_dataset, tmp_path / "run", progress=False).run()
    recorded = json.loads((RECORDED / "quick_training_metrics.json").read_text())
    assert set(result.metrics) == set(recorded)
    for name, value in recorded.items():
        assert result.metrics[name] == pytest.approx(value, rel=1e-5, abs=1e-9), name

"""Shared fixtures: small real datasets collected once per test session."""

from __future__ import annotations

import os

import pytest

from gap.data.collect import CollectConfig, collect
from gap.scaleout.threads import share_threads

if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    # each pytest-xdist worker takes its share of the cores: two 2-thread torch processes
    # on 2 cores spin-wait for each other (gap.scaleout.threads)
    share_threads(int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))


@pytest.fixture(scope="session")
def tiny_blocks_path(tmp_path_factory):
    """A real block-scene dataset: 6 random-policy episodes of 35 steps (chunks of 30 fit)."""
    out = tmp_path_factory.mktemp("data") / "blocks"
    return collect(CollectConfig(env="blocks", episodes=6, steps=35, workers=2, seed=0), out)


@pytest.fixture(scope="session")
def tiny_blocks_v0_dataset(tmp_path_factory):
    """The same in gap/Blocks-v0, one physics step an action (the equivalence values')."""
    from gap.data import load

    out = tmp_path_factory.mktemp("data") / "blocks-v0"
    config = CollectConfig(env="gap/Blocks-v0", episodes=6, steps=35, workers=2, seed=0)
    return load(collect(config, out))


@pytest.fixture(scope="session")
def tiny_blocks_dataset(tiny_blocks_path):
    from gap.data import load

    return load(tiny_blocks_path)

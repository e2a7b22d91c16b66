"""RIG checkpoints: SAC's weights and optimisers with its replay buffer, crash-safe.

Each checkpoint is a folder ``policy/step-N/`` (``sac.zip``, ``replay_buffer.pkl``) written
under a temporary name and renamed when complete; ``policy/latest.json``, replaced
atomically, names the newest one. A kill at any moment leaves the previous checkpoint
intact and named; older folders are removed once a newer one is named.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import gap.runs as ckpt

POLICY = "policy"
LATEST = "latest.json"


@dataclass(frozen=True)
class Checkpoint:
    step: int
    folder: Path

    @property
    def sac(self) -> Path:
        return self.folder / "sac.zip"

    @property
    def buffer(self) -> Path:
        return self.folder / "replay_buffer.pkl"


def latest_checkpoint(run: Path) -> Checkpoint | None:
    """The newest complete checkpoint of a RIG run, or None."""
    pointer = run / POLICY / LATEST
    if not pointer.is_file():
        return None
    values = ckpt.read_json(pointer)
    return Checkpoint(int(values["step"]), run / POLICY / values["folder"])


def save_checkpoint(run: Path, sac) -> Checkpoint:
    """Write SAC and its replay buffer at ``sac.num_timesteps``, then name it the latest."""
    step = int(sac.num_timesteps)
    policy = run / POLICY
    name = f"step-{step:09d}"
    temporary = policy / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    sac.save(temporary / "sac.zip")
    sac.save_replay_buffer(temporary / "replay_buffer.pkl")
    final = policy / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(temporary, final)
    ckpt.write_json(policy / LATEST, {"step": step, "folder": name})
    for old in policy.iterdir():  # earlier checkpoints and leftovers of killed writes
        if old.is_dir() and old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return Checkpoint(step, final)

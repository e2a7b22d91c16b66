"""Atomic checkpoint files, weight snapshots and the run directory's metadata (resolved
config, git commit)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gap.errors import GapError

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"
# weights only, one file per snapshot iteration (TrainConfig.snapshot_every)
SNAPSHOTS = "snapshots"


def atomic_write_bytes(path: Path, write: Any) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` with torch.save so that a crash never leaves a half-written file."""
    atomic_write_bytes(path, lambda file: torch.save(payload, file))


def load_checkpoint(path: Path, device: torch.device) -> dict[str, Any]:
    try:
        return torch.load(path, map_location=device, weights_only=False)
    except Exception as error:  # truncated, foreign or from an incompatible version
        raise GapError(f"cannot read checkpoint {path}: {error}") from error


def snapshot_path(run_dir: Path, iteration: int) -> Path:
    """The weights-only file of ``iteration`` in a run directory (it may not exist)."""
    return Path(run_dir) / SNAPSHOTS / f"iter-{iteration:07d}.pt"


def snapshot_iterations(run_dir: Path) -> list[int]:
    """The iterations of a run directory's weight snapshots, ascending."""
    folder = Path(run_dir) / SNAPSHOTS
    if not folder.is_dir():
        return []
    return sorted(
        int(file.stem.removeprefix("iter-"))
        for file in folder.glob("iter-*.pt")
        if file.stem.removeprefix("iter-").isdigit()
    )


def model_file(run_dir: Path, iteration: int | None = None) -> Path:
    """The file a planner loads: the run's checkpoint, or the snapshot of ``iteration``
    (a clear error naming the snapshots there are when it has none of that iteration)."""
    run_dir = Path(run_dir)
    if iteration is None:
        return run_dir / CHECKPOINT
    file = snapshot_path(run_dir, iteration)
    if not file.is_file():
        have = snapshot_iterations(run_dir)
        listed = ", ".join(map(str, have)) if have else "none (train with --snapshot-every N)"
        raise GapError(
            f"{run_dir} has no weight snapshot of iteration {iteration}; it has {listed}"
        )
    return file


def write_json(path: Path, values: dict[str, Any]) -> None:
    text = json.dumps(values, indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(path, lambda file: file.write(text.encode()))


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise GapError(f"cannot read {path}: {error}") from error


def git_commit() -> str:
    """The commit of the checkout this package runs from ("unknown" outside a git repo)."""
    here = Path(__file__).resolve().parent
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = result.stdout.strip()
    return commit if result.returncode == 0 and commit else "unknown"


def rng_state(rng: np.random.Generator, noise: torch.Generator) -> dict[str, Any]:
    """Every random state training consumes, for a bit-identical resume."""
    state: dict[str, Any] = {
        "numpy": rng.bit_generator.state,
        "noise": noise.get_state(),
        "torch_cpu": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any], rng: np.random.Generator, noise: torch.Generator):
    rng.bit_generator.state = state["numpy"]
    noise.set_state(state["noise"].cpu())
    torch.set_rng_state(state["torch_cpu"].cpu())
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["torch_cuda"]])

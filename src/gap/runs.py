"""The run folder's format: file names, atomic writes, checkpoints, weight snapshots, the
resolved config with the git commit (`prepare_run_dir`), and one clear line on a damaged file.

A `gap train` run holds ``config.json``, ``checkpoint.pt``, ``metrics.json``, ``metrics.jsonl``
(held-out evaluations), ``snapshots/`` and ``tb/``; RIG and video runs share the first two.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gap.errors import GapError
from gap.files import atomic_open, write_text

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"
METRICS = "metrics.json"  # the latest held-out evaluation
METRICS_LOG = "metrics.jsonl"  # one line per held-out evaluation
# weights only, one file per snapshot iteration (TrainConfig.snapshot_every)
SNAPSHOTS = "snapshots"


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` with torch.save so that a crash never leaves a half-written file."""
    with atomic_open(path, binary=True) as file:
        torch.save(payload, file)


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
    write_text(path, json.dumps(values, indent=2, sort_keys=True) + "\n")


def read_json(path: Path) -> dict[str, Any]:
    """A run folder's JSON file, or one line naming it when it is missing or damaged."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise GapError(f"cannot read {path}: {error}") from error


def read_table(path: Path) -> list[dict[str, str]]:
    """A CSV table of a run or reproduction folder (``trials.csv``), or one line naming it
    when it is missing or damaged (a row cut short or too long, as a killed write leaves)."""
    try:
        with open(path, newline="") as file:
            rows = list(csv.DictReader(file))
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise GapError(f"cannot read {path}: {error}") from error
    for number, row in enumerate(rows, start=2):
        if None in row or None in row.values():
            raise GapError(f"cannot read {path}: line {number} does not have the header's fields")
    return rows


def stored_json(path: Path) -> dict[str, Any] | None:
    """What a stage stored in ``path``: None where the file is missing or damaged (said in
    one line), so that the stage that wrote it runs again."""
    return _stored(read_json, path)


def stored_table(path: Path) -> list[dict[str, str]] | None:
    """A stage's CSV table as `stored_json` reads its JSON: None where missing or damaged."""
    return _stored(read_table, path)


def _stored(read: Callable[[Path], Any], path: Path) -> Any:
    if not path.is_file():
        return None
    try:
        return read(path)
    except GapError as error:
        print(f"{error}; running the stage that writes it again", file=sys.stderr)
        return None


def prepare_run_dir(
    run_dir: Path,
    differences: Callable[[dict[str, Any]], list[str]],
    record: dict[str, Any],
    entry: dict[str, Any],
    write: bool = True,
) -> dict[str, Any] | None:
    """Start or resume the run in ``run_dir``; returns the stored record (None: a new run).

    A folder that holds a run is resumed only when ``differences(stored)`` is empty (else
    one line lists them); any other non-empty folder is refused. With ``write`` the folder's
    ``config.json`` becomes ``record`` plus the git commit and the history of starts, the
    last of them ``entry`` with the time, the commit and the command line.
    """
    config_path = Path(run_dir) / CONFIG
    stored, history = None, []
    if config_path.exists():
        stored = read_json(config_path)
        found = differences(stored)
        if found:
            raise GapError(
                f"{run_dir} holds a run with other settings ({'; '.join(found)}); use another --out"
            )
        history = stored.get("history", [])
    elif Path(run_dir).exists() and any(Path(run_dir).iterdir()):
        raise GapError(f"{run_dir} exists and is not a training run directory")
    if write:
        commit = git_commit()
        history.append(
            {
                "started": datetime.now(UTC).isoformat(timespec="seconds"),
                **entry,
                "git_commit": commit,
                "command": " ".join(sys.argv),
            }
        )
        write_json(config_path, {**record, "git_commit": commit, "history": history})
    return stored


def git_commit() -> str:
    """The commit of the checkout this package runs from ("unknown" outside a git repo)."""
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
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

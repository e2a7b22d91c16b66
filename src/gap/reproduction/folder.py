"""A reproduction folder: where each stage writes, and the one rule that says whether what
a stage wrote earlier still stands (its outputs present, no model it used trained further
since, the same protocol)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from gap.rig.checkpoint import LATEST, POLICY
from gap.runs import CHECKPOINT, CONFIG


def run_name(scene: str, model: str, seed: int) -> str:
    """A training's folder under ``runs/``: scene-model, and -seedN beyond the first."""
    return f"{scene}-{model}" + (f"-seed{seed}" if seed else "")


def eval_name(model: str, seed: int) -> str:
    """A planner's folder under ``eval/``: the model, and -seedN beyond the first."""
    return model + (f"-seed{seed}" if seed else "")


DATA = "data"  # the datasets' folder
TIMINGS_RUNNING = "timings-running.json"  # the seconds so far of the stages in progress


def _below(*parts: str) -> property:
    """A `ReproductionFolder` path: ``root`` joined with ``parts``."""
    return property(lambda self: self.root.joinpath(*parts))


@dataclass(frozen=True)
class ReproductionFolder:
    """Every path of a reproduction below ``root``."""

    root: Path
    preset = _below("preset.json")
    timings = _below("timings.json")
    timings_running = _below(TIMINGS_RUNNING)
    report = _below("report.md")
    runs = _below("runs")
    theorem = _below("theorem")
    model_error = _below("model-error")
    video_error = _below("video", "error")

    def data(self, scene: str, collection: int | None = None) -> Path:
        """A scene's dataset; ``collection``: one of the per-seed collections, ``scene-cN``."""
        return self.root / DATA / (scene if collection is None else f"{scene}-c{collection}")

    def run(self, scene: str, model: str, seed: int = 0) -> Path:
        return self.runs / run_name(scene, model, seed)

    def video_run(self, variant: str) -> Path:
        return self.root / "video" / "runs" / variant

    def evaluation(self, planner: str, task: int, seed: int = 0) -> Path:
        return self.root / "eval" / eval_name(planner, seed) / f"task{task}"

    def trials(self, planner: str, task: int, seeds: int) -> list[Path]:
        """The trial tables of a planner's first ``seeds`` training seeds on ``task``."""
        return [self.evaluation(planner, task, seed) / "trials.csv" for seed in range(seeds)]

    def diagnosis(self, task: int) -> Path:
        return self.root / "diagnose" / f"task{task}"

    def figure(self, name: str) -> Path:
        return self.root / f"{name}.png"


def staleness(
    outputs: Iterable[Path], runs: Iterable[Path | None] = (), differs: str | None = None
) -> str | None:
    """Why a stage must run (again), or None where its earlier outputs stand: they are all
    present, no run of ``runs`` trained further after they were written, and the stored
    protocol is this one (``differs``: how it is not, None where it is)."""
    outputs = list(outputs)
    missing = [path for path in outputs if not path.is_file()]
    if missing:
        return "missing" if len(missing) == len(outputs) else f"{missing[0].name} is missing"
    if trained_since(outputs[0], runs):
        return "its models trained further since"
    return differs


def trained_since(output: Path, runs: Iterable[Path | None]) -> bool:
    """Whether a run's model trained further after ``output`` was written (a preset with a
    larger budget resumes the training), so ``output`` is out of date. A missing ``output``
    is not out of date: there is nothing to redo."""
    if not output.is_file():
        return False
    written = output.stat().st_mtime_ns
    return any(_continued_after(Path(run), written) for run in runs if run is not None)


def _continued_after(run: Path, written_ns: int) -> bool:
    """Whether ``run`` trained on after ``written_ns``. A latent model's starts in its
    config.json tell: a start that took up a finished training (from the budget of a start
    before it) to a larger budget continued it, while one from iteration 0 trained the
    same configuration again (on another machine, say, after `gap reproduce --tables`
    brought its outputs) and one from below that budget resumed a cut-off training. Runs
    without those records (RIG, older folders) compare the time of their checkpoint."""
    starts = _starts(run)
    if starts is None:
        checkpoint = _checkpoint_file(run)
        return checkpoint.is_file() and checkpoint.stat().st_mtime_ns > written_ns
    written = written_ns // 1_000_000_000  # the starts are recorded to the second
    budget = 0
    for started, from_iteration, iterations in starts:
        if started >= written and 0 < budget <= from_iteration < iterations:
            return True
        budget = max(budget, iterations)
    return False


def recorded_budget(run: Path) -> int | None:
    """The iterations a latent model's run was last started to train to (its config.json,
    which `gap reproduce --tables` carries without the checkpoint); None: no such record."""
    try:
        return int(json.loads((run / CONFIG).read_text())["config"]["iterations"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _starts(run: Path) -> list[tuple[int, int, int]] | None:
    """(start in Unix seconds, iteration it started from, its budget) of each start of a
    latent model's run, from its config.json; None where the run records none."""
    try:
        history = json.loads((run / CONFIG).read_text())["history"]
        return [
            (
                int(datetime.fromisoformat(entry["started"]).timestamp()),
                int(entry["from_iteration"]),
                int(entry["iterations"]),
            )
            for entry in history
        ]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _checkpoint_file(run: Path) -> Path:
    """The file a run rewrites whenever its model trains further: a latent model's
    checkpoint, or the pointer to a RIG run's newest policy checkpoint."""
    checkpoint = run / CHECKPOINT
    return checkpoint if checkpoint.is_file() else run / POLICY / LATEST

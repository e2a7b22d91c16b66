"""A reproduction folder: where each stage writes, and the one rule that says whether what
a stage wrote earlier still stands (its outputs present, no model it used trained further
since, the same protocol)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gap.rig.checkpoint import LATEST, POLICY
from gap.runs import CHECKPOINT


def run_name(scene: str, model: str, seed: int) -> str:
    """A training's folder under ``runs/``: scene-model, and -seedN beyond the first."""
    return f"{scene}-{model}" + (f"-seed{seed}" if seed else "")


def eval_name(model: str, seed: int) -> str:
    """A planner's folder under ``eval/``: the model, and -seedN beyond the first."""
    return model + (f"-seed{seed}" if seed else "")


def _below(*parts: str) -> property:
    """A `ReproductionFolder` path: ``root`` joined with ``parts``."""
    return property(lambda self: self.root.joinpath(*parts))


@dataclass(frozen=True)
class ReproductionFolder:
    """Every path of a reproduction below ``root``."""

    root: Path
    preset = _below("preset.json")
    timings = _below("timings.json")
    timings_running = _below("timings-running.json")
    report = _below("report.md")
    runs = _below("runs")
    theorem = _below("theorem")
    model_error = _below("model-error")
    video_error = _below("video", "error")

    def data(self, scene: str, collection: int | None = None) -> Path:
        """A scene's dataset; ``collection``: one of the per-seed collections, ``scene-cN``."""
        return self.root / "data" / (scene if collection is None else f"{scene}-c{collection}")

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
    """Whether a run's checkpoint was written after ``output``: its model trained further
    (a preset with a larger budget resumes the training), so ``output`` is out of date.
    A missing ``output`` is not out of date: there is nothing to redo."""
    if not output.is_file():
        return False
    written = output.stat().st_mtime_ns
    checkpoints = [_checkpoint_file(Path(run)) for run in runs if run is not None]
    return any(c.is_file() and c.stat().st_mtime_ns > written for c in checkpoints)


def _checkpoint_file(run: Path) -> Path:
    """The file a run rewrites whenever its model trains further: a latent model's
    checkpoint, or the pointer to a RIG run's newest policy checkpoint."""
    checkpoint = run / CHECKPOINT
    return checkpoint if checkpoint.is_file() else run / POLICY / LATEST

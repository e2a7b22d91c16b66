"""`gap reproduce`: the paper's pipeline in one resumable command, ending in a report.

The stages (`gap.reproduction.stages`: the Theorem 1 study, then scene by scene the data,
the latent models' first seeds with their Experiment 2, Experiment 1 and the diagnosis, RIG,
the other seeds and the rivals' seeds; then Experiment 3, the figures and ``report.md``) are each
skipped where their outputs stand (`gap.reproduction.folder.staleness`), so a rerun resumes
where it stopped. A training runs only where a stage still to run needs its model, so a
reproduction that `gap.reproduction.tables` carried to another machine trains again only
what it must. With ``--ray ADDRESS`` the collections, the trainings, the theorem study,
Experiment 1 and the evaluations run on the cluster (`gap.scaleout.ray_cluster`); the
diagnosis, Experiment 3 and the report run here.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from gap.files import write_text
from gap.models.registry import MODELS
from gap.reproduction.folder import ReproductionFolder, recorded_budget
from gap.reproduction.presets import SCENE_TASKS, ReproducePreset, train_config
from gap.reproduction.report import write_report
from gap.reproduction.stage_clock import StageClock
from gap.reproduction.stages import (
    VideoData,
    collect_stage,
    diagnose_stage,
    diagnosis_stands,
    evaluate_stage,
    evaluation_stands,
    figures_stage,
    model_error_stage,
    model_error_stands,
    theorem_stage,
    train_stage,
    video_stage,
)
from gap.reproduction.tables import bring, keep
from gap.scaleout.ray_cluster import Job, cluster, fan_out

Cell = tuple[str, str, int]  # (scene, model, training seed)

# A rival whose first seed's rate lies this close to GAP's gets GAP's seeds: one training
# seed moved GAP's Task 1 by up to 33 points (docs/history.md), so one seed could flip it.
CLOSE_POINTS = 0.10
# ... unless both stay below this rate: two systems that both fail (random actions solve
# 1-3 % of Tasks 2-4, docs/history.md) are a tie that another seed would not break.
FAILING_RATE = 0.05


def _stage(name: str) -> None:
    print(f"\n=== {time.strftime('%H:%M:%S')} {name}", flush=True)


def reproduce(
    preset: ReproducePreset,
    out: Path,
    device: str = "auto",
    video: VideoData | None = None,
    ray: str | None = None,
    tables: Path | None = None,
) -> Path:
    """Run (or resume) every stage into ``out``; returns the report's path. ``video``: run
    Experiment 3 on that data as well; ``ray``: fan the stages out on that Ray cluster;
    ``tables``: keep each finished stage's small outputs there too, and start from those
    (`gap.reproduction.tables`)."""
    if ray is None:
        return _Reproduction(preset, out, device, None, tables).run(video)
    with cluster(ray):
        return _Reproduction(preset, out, device, ray, tables).run(video)


class _Reproduction:
    """One run of the pipeline into ``out``: its stage clock, its tables folder, and the
    summaries of Experiment 2 and the diagnoses gathered for the report."""

    def __init__(
        self, preset: ReproducePreset, out: Path, device: str, ray: str | None, tables
    ) -> None:
        self.preset, self.out, self.device, self.ray, self.tables = preset, out, device, ray, tables
        self.folder = ReproductionFolder(out)
        out.mkdir(parents=True, exist_ok=True)
        if tables is not None and (brought := bring(tables, out, preset.name)):
            print(f"{brought} finished outputs brought from {tables}")
        write_text(self.folder.preset, json.dumps(asdict(preset), indent=2))
        self.clock = StageClock(self.folder.timings, self.folder.timings_running)
        self.collected: dict[tuple[str, int | None], Path] = {}
        self.results: dict[tuple[str, int], dict[int, dict]] = {}  # (model, task): by seed
        self.diagnoses: dict[int, list[str]] = {}

    def run(self, video: VideoData | None) -> Path:
        """Every stage, scene by scene, then Experiment 3 and the report; its path."""
        preset, folder = self.preset, self.folder
        self.run_jobs([(Job("theorem study", theorem_stage, (preset, self.out)), folder.theorem)])
        for scene in [s for s in SCENE_TASKS if any(t in preset.tasks for t in SCENE_TASKS[s])]:
            self.scene(scene, [t for t in preset.tasks if t in SCENE_TASKS[scene]])
        if video is not None:
            self.timed(
                "experiment 3: video models",
                lambda: video_stage(preset, self.out, video, self.device),
                folder.root / "video",
            )
        _stage("figures and report")
        by_seed = _by_seed(self.results)
        figures = figures_stage(self.out, by_seed, list(preset.tasks))
        report = write_report(
            self.out, preset, by_seed, self.clock.finished, self.diagnoses, figures
        )
        self.keep_tables(report, *(folder.figure(name) for name in figures))
        return report

    def scene(self, scene: str, tasks: list[int]) -> None:
        """A scene's cells: the first seeds the studies use, the studies, RIG, the other
        seeds, then GAP's closest rivals' seeds, again while the seeds change who they are."""
        preset = self.preset
        latent = [m for m in preset.models if m in MODELS]
        self.play([((scene, m, 0), t) for m in latent for t in tasks])
        self.studies(scene, tasks)
        self.play([((scene, m, 0), t) for m in preset.models if m not in latent for t in tasks])
        more = [(scene, m, seed) for m in preset.models for seed in preset.seeds_of(m)[1:]]
        self.play([(cell, t) for cell in more for t in tasks])
        while preset.rival_seeds and (extra := _rival_cells(preset, _by_seed(self.results), tasks)):
            self.play(extra)

    def keep_tables(self, *parts: Path) -> None:
        if self.tables is not None:
            keep(self.out, self.tables, self.folder.preset, self.folder.timings, *parts)

    def timed(self, name: str, fn, *outputs: Path):
        """``fn()`` as the stage ``name``, timed; its ``outputs`` kept in the tables."""
        _stage(name)
        result = self.clock.timed(name, fn)
        self.keep_tables(*outputs)
        return result

    def run_jobs(self, jobs: list[tuple[Job, Path]], desc: str = "studies") -> dict:
        """Each (job, its outputs) here, one after another, or side by side on the cluster."""
        if self.ray is None:
            return {
                job.name: self.timed(job.name, lambda j=job: j.fn(*j.args), outputs)
                for job, outputs in jobs
            }
        if not jobs:
            return {}
        _stage(f"{len(jobs)} {desc} on the Ray cluster")
        done = fan_out(self.ray, [job for job, _ in jobs], desc)
        self.clock.record({name: seconds for name, (_, seconds) in done.items()})
        self.keep_tables(*(outputs for _, outputs in jobs))
        return {name: result for name, (result, _) in done.items()}

    def dataset(self, scene: str, seed: int) -> Path:
        """The data training ``seed`` of ``scene`` trains on, collected on first use."""
        key = (scene, self.preset.collection(seed))
        if key not in self.collected:
            name = f"collect {scene}" + ("" if key[1] is None else f", collection {key[1]}")
            self.collected[key] = self.timed(
                name, lambda: collect_stage(self.preset, self.out, key[0], self.ray, key[1])
            )
        return self.collected[key]

    def train(self, cells: list[Cell]) -> None:
        """Train each (scene, model, seed) of ``cells`` to its budget, on its own data."""
        jobs = []
        for scene, model, seed in dict.fromkeys(cells):
            data = self.dataset(scene, seed)
            args = (self.preset, self.out, scene, model, data, self.device, self.ray is None, seed)
            job = Job(_cell_name("train", model, scene, seed), train_stage, args, gpu=True)
            jobs.append((job, self.folder.run(scene, model, seed)))
        self.run_jobs(jobs, "trainings")

    def evaluate(self, evaluations: list[tuple[str, int, int, Path | None]]) -> None:
        """Experiment 2 of each (planner, task, seed, run) into ``results``."""
        jobs = {}
        for model, task, seed, run in evaluations:
            name = (
                f"oracle on task {task}"
                if run is None
                else _cell_name("experiment 2:", model, f"task {task}", seed)
            )
            args = (self.preset, self.out, run, model, task, self.device, seed)
            jobs[name] = (model, task, seed, Job(name, evaluate_stage, args))
        done = self.run_jobs(
            [(job, self.folder.evaluation(m, t, s)) for m, t, s, job in jobs.values()],
            "evaluations",
        )
        for name, (model, task, seed, _) in jobs.items():
            self.results.setdefault((model, task), {})[seed] = done[name]

    def play(self, evaluations: list[tuple[Cell, int]]) -> None:
        """Experiment 2 of each (cell, task), its cell trained first only where one of its
        evaluations still needs the model: cell by cell here, so that each training's tables
        are written before the next one starts; in two batches on the cluster."""
        by_cell: dict[Cell, list[int]] = {}
        for cell, task in evaluations:
            by_cell.setdefault(cell, []).append(task)
        for group in [[cell] for cell in by_cell] if self.ray is None else [list(by_cell)]:
            self.train([c for c in group if _needs_training(self.preset, self.out, c, by_cell[c])])
            self.evaluate(
                [
                    (m, t, seed, self.folder.run(s, m, seed))
                    for s, m, seed in group
                    for t in by_cell[s, m, seed]
                ]
            )

    def studies(self, scene: str, tasks: list[int]) -> None:
        """Experiment 1 (on the blocks), the oracle's rows and `gap diagnose`, with the first
        seed's models, trained again only where one of these still needs them."""
        preset, out = self.preset, self.out
        first = {(scene, m): self.folder.run(scene, m) for m in preset.models}
        diagnosed = [
            first[scene, m] for m in preset.models if m in MODELS and MODELS[m].has_dynamics
        ]
        diagnose_tasks = [t for t in preset.diagnose_tasks if t in tasks] if diagnosed else []
        measured = scene == "blocks"
        pending = (measured and not model_error_stands(preset, out, first)) or any(
            not diagnosis_stands(preset, out, diagnosed, t) for t in diagnose_tasks
        )
        if pending:
            self.train([(scene, m, 0) for m in preset.models if m in MODELS])
        if measured:
            args = (preset, out, first, self.device)
            job = Job("experiment 1: model error", model_error_stage, args)
            self.run_jobs([(job, self.folder.model_error)])
        if preset.oracle_trials:
            self.evaluate([("oracle", t, 0, None) for t in tasks])
        for task in diagnose_tasks:
            self.diagnoses[task] = self.timed(
                f"diagnose task {task}",
                lambda t=task: diagnose_stage(preset, out, diagnosed, t, self.device),
                self.folder.diagnosis(task),
            )


def _needs_training(preset: ReproducePreset, out: Path, cell: Cell, tasks: list[int]) -> bool:
    """Whether ``cell`` must train (on) before its evaluations on ``tasks``: one of them does
    not stand, or its run records a smaller budget than the preset's (which resumes it)."""
    scene, model, seed = cell
    run = ReproductionFolder(out).run(scene, model, seed)
    budget = recorded_budget(run) if model in MODELS else None
    if budget is not None and budget < train_config(preset, scene, model, seed=seed).iterations:
        return True
    return not all(evaluation_stands(preset, out, run, model, task, seed) for task in tasks)


def _by_seed(results: dict) -> dict[tuple[str, int], list[dict]]:
    """Each (model, task)'s summaries in order of seed."""
    return {key: [seeds[s] for s in sorted(seeds)] for key, seeds in results.items()}


def _cell_name(verb: str, model: str, where: str, seed: int) -> str:
    """A stage's name: 'train gap on door', 'train gap on door, seed 1', ..."""
    return f"{verb} {model} on {where}" + (f", seed {seed}" if seed else "")


def _rival_cells(preset, results: dict, tasks: list[int]) -> list[tuple[Cell, int]]:
    """The ((scene, model, seed), task) cells GAP's rivals still need: on each of ``tasks``
    the best rival by its mean rate, and each rival within CLOSE_POINTS of GAP (where one
    seed could flip the verdict) unless both are below FAILING_RATE, get GAP's seeds."""
    extra = []
    for task in tasks:
        rates = {
            model: float(np.mean([summary["rate"] for summary in results[model, task]]))
            for model in preset.models
            if (model, task) in results
        }
        if "gap" not in rates or len(rates) < 2:
            continue
        rivals = {model: rate for model, rate in rates.items() if model != "gap"}
        best = max(rivals, key=rivals.get)
        for model, rate in rivals.items():
            close = abs(rate - rates["gap"]) <= CLOSE_POINTS
            if model == best or (close and max(rate, rates["gap"]) >= FAILING_RATE):
                have = len(results[model, task])
                cell = (preset.scene_of_task(task), model)
                extra += [((*cell, seed), task) for seed in range(have, preset.seeds)]
    return extra

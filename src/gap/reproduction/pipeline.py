"""`gap reproduce`: the paper's pipeline in one resumable command, ending in a report.

The stages (`gap.reproduction.stages`: the data, the trainings, the Theorem 1 study,
Experiments 1-3, the diagnosis, the figures, then ``report.md``) are each skipped where
their outputs stand (`gap.reproduction.folder.staleness`), so a rerun resumes where it
stopped. With ``--ray ADDRESS`` the collections, every training, the theorem study,
Experiment 1 and every evaluation run on the cluster (`gap.scaleout.ray_cluster`); the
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
from gap.reproduction.folder import ReproductionFolder
from gap.reproduction.presets import SCENE_TASKS, ReproducePreset
from gap.reproduction.report import write_report
from gap.reproduction.stage_clock import StageClock
from gap.reproduction.stages import (
    VideoData,
    collect_stage,
    diagnose_stage,
    evaluate_stage,
    figures_stage,
    model_error_stage,
    theorem_stage,
    train_stage,
    video_stage,
)
from gap.scaleout.ray_cluster import Job, cluster, fan_out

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
) -> Path:
    """Run (or resume) every stage into ``out``; returns the report's path. ``video``: run
    Experiment 3 on that data as well; ``ray``: fan the stages out on that Ray cluster."""
    if ray is None:
        return _reproduce(preset, out, device, video, None)
    with cluster(ray):
        return _reproduce(preset, out, device, video, ray)


def _reproduce(
    preset: ReproducePreset, out: Path, device: str, video: VideoData | None, ray: str | None
) -> Path:
    folder = ReproductionFolder(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(folder.preset, json.dumps(asdict(preset), indent=2))
    clock = StageClock(folder.timings, folder.timings_running)

    def timed(name, fn):
        _stage(name)
        return clock.timed(name, fn)

    def run_jobs(jobs: list[Job], desc: str) -> dict:
        """Each job here, one after another, or all of them side by side on the cluster."""
        if ray is None:
            return {job.name: timed(job.name, lambda j=job: j.fn(*j.args)) for job in jobs}
        _stage(f"{len(jobs)} {desc} on the Ray cluster")
        done = fan_out(ray, jobs, desc)
        clock.record({name: seconds for name, (_, seconds) in done.items()})
        return {name: result for name, (result, _) in done.items()}

    collected: dict[tuple[str, int | None], Path] = {}

    def dataset(scene: str, seed: int) -> Path:
        """The data training ``seed`` of ``scene`` trains on, collected on first use."""
        key = (scene, preset.collection(seed))
        if key not in collected:
            name = f"collect {scene}" + ("" if key[1] is None else f", collection {key[1]}")
            collected[key] = timed(name, lambda: collect_stage(preset, out, key[0], ray, key[1]))
        return collected[key]

    scenes = [s for s in SCENE_TASKS if any(t in preset.tasks for t in SCENE_TASKS[s])]
    cells = [
        (scene, model, seed)
        for scene in scenes
        for model in preset.models
        for seed in preset.seeds_of(model)
    ]
    runs = _train_cells(preset, out, dataset, device, ray, cells, run_jobs)
    first = {(s, m): run for (s, m, seed), run in runs.items() if seed == 0}
    studies = [Job("theorem study", theorem_stage, (preset, out))]
    if "blocks" in scenes:
        error_args = (preset, out, first, device)
        studies.append(Job("experiment 1: model error", model_error_stage, error_args))
    evaluations = [
        (m, t, seed) for t in preset.tasks for s, m, seed in cells if t in SCENE_TASKS[s]
    ]
    results = _evaluate_cells(preset, out, runs, device, evaluations, run_jobs, studies)
    # GAP's closest rivals get GAP's seeds too, again while the seeds change who they are
    while preset.rival_seeds and (extra := _rival_cells(preset, results)):
        cells = [cell for cell, _ in extra]
        runs.update(_train_cells(preset, out, dataset, device, ray, cells, run_jobs))
        more = [(model, task, seed) for (_, model, seed), task in extra]
        results = _evaluate_cells(preset, out, runs, device, more, run_jobs, [], results)
    diagnosed = [m for m in preset.models if m in MODELS and MODELS[m].has_dynamics]
    diagnoses = {}
    for task in preset.diagnose_tasks if diagnosed else ():  # only RIG: none to diagnose
        scene_runs = [first[preset.scene_of_task(task), m] for m in diagnosed]
        diagnoses[task] = timed(
            f"diagnose task {task}",
            lambda t=task, r=scene_runs: diagnose_stage(preset, out, r, t, device),
        )
    if video is not None:
        timed("experiment 3: video models", lambda: video_stage(preset, out, video, device))
    _stage("figures and report")
    figures = figures_stage(out, results, list(preset.tasks))
    return write_report(out, preset, results, clock.finished, diagnoses, figures)


def _train_cells(preset, out: Path, dataset, device: str, ray, cells, run_jobs) -> dict:
    """Train every (scene, model, seed) of ``cells`` on ``dataset(scene, seed)``; their run
    folders by cell."""
    jobs = {_cell_name("train", m, s, seed): (s, m, seed) for s, m, seed in dict.fromkeys(cells)}
    args = {
        n: (preset, out, s, m, dataset(s, seed), device, ray is None, seed)
        for n, (s, m, seed) in jobs.items()
    }
    done = run_jobs([Job(n, train_stage, a, gpu=True) for n, a in args.items()], "trainings")
    return {jobs[name]: run for name, run in done.items()}


def _evaluate_cells(preset, out, runs, device, cells, run_jobs, studies, results=None) -> dict:
    """Experiment 2 on every (model, task, seed) of ``cells`` (and ``studies`` in the same
    batch of jobs), added to ``results``: each (model, task)'s summaries in order of seed.
    The oracle rows (`oracle_trials`) go with the first batch, where ``results`` is None."""
    jobs = {}
    for model, task, seed in cells:
        run = runs[preset.scene_of_task(task), model, seed]
        args = (preset, out, run, model, task, device, seed)
        jobs[_cell_name("experiment 2:", model, f"task {task}", seed)] = (model, task, seed, args)
    if preset.oracle_trials and results is None:
        for task in preset.tasks:
            args = (preset, out, None, "oracle", task, device)
            jobs[f"oracle on task {task}"] = ("oracle", task, 0, args)
    done = run_jobs(
        [*studies, *(Job(name, evaluate_stage, job[3]) for name, job in jobs.items())],
        "studies and evaluations",
    )
    by_seed = {key: dict(enumerate(summaries)) for key, summaries in (results or {}).items()}
    for name, (model, task, seed, _) in jobs.items():
        by_seed.setdefault((model, task), {})[seed] = done[name]
    return {key: [seeds[s] for s in sorted(seeds)] for key, seeds in by_seed.items()}


def _cell_name(verb: str, model: str, where: str, seed: int) -> str:
    """A stage's name: 'train gap on door', 'train gap on door, seed 1', ..."""
    return f"{verb} {model} on {where}" + (f", seed {seed}" if seed else "")


def _rival_cells(preset, results: dict) -> list[tuple[tuple[str, str, int], int]]:
    """The ((scene, model, seed), task) cells GAP's rivals still need: on each task the best
    rival by its mean rate, and each rival within CLOSE_POINTS of GAP (where one seed could
    flip the verdict) unless both are below FAILING_RATE, get as many seeds as GAP has."""
    extra = []
    for task in preset.tasks:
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

"""`gap reproduce`: the paper's pipeline in one resumable command, ending in a report.

Stages: collect the two datasets, train every model of the preset on each scene, the
Theorem 1 study, Experiment 1 (model error on Task 1), Experiment 2 (success on Tasks 1-4;
optionally the oracle), then ``report.md``. Each is skipped when its output exists, so a
rerun resumes where it stopped; an output older than the checkpoint of a model it used (a
larger budget resumed that training) is made again. With ``--ray ADDRESS`` the collections
run on the cluster, every training is a task of its own, and then the theorem study,
Experiment 1 and every evaluation run side by side (`gap.scaleout.ray_cluster`); the
diagnosis, Experiment 3 and the report run here.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from gap.data import load
from gap.data.collect import CollectConfig, collect
from gap.env_ids import SCENE_VERSIONS, TASK_ENV
from gap.errors import GapError
from gap.experiments.diagnose import DiagnoseConfig, diagnose
from gap.experiments.evaluate import (
    EvalConfig,
    as_played,
    build_planner,
    evaluate,
    stored_eval_config,
)
from gap.experiments.model_error import (
    ModelErrorConfig,
    model_label,
    run_experiment,
    write_outputs,
)
from gap.experiments.theorem import StudyConfig, plot_study, run_study, write_csv
from gap.files import write_text
from gap.models.registry import MODELS
from gap.planning.cem import CEMConfig
from gap.planning.episodes import MPCConfig
from gap.removed_options import DIAGNOSE_FIELDS, EVAL_FIELDS, drop_fields_left_off
from gap.reproduction.presets import (
    SCENE_TASKS,
    ReproducePreset,
    eval_name,
    run_name,
    train_config,
)
from gap.reproduction.report import FOUND_DONE_SECONDS, write_report
from gap.rig.checkpoint import LATEST, POLICY
from gap.rig.config import PRESETS as RIG_PRESETS
from gap.rig.policy import is_rig_run
from gap.rig.train import RigTrainer
from gap.runs import CHECKPOINT, read_json, stored_json
from gap.scaleout.ray_cluster import Job, cluster, fan_out
from gap.training.trainer import Trainer
from gap.video.error import CSV_NAME, GRID_NAME, PLOT_NAME, per_step_errors
from gap.video.sources import FORMAT_WINDOWS, load_sequences
from gap.video.svg import VARIANTS
from gap.video.train import PRESETS as VIDEO_PRESETS
from gap.video.train import VideoTrainer, with_data


@dataclass(frozen=True)
class VideoData:
    """Where Experiment 3 takes its video from: a `gap collect` dataset, BAIR or RoboNet."""

    path: Path
    format: str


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
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "preset.json", json.dumps(asdict(preset), indent=2))
    log = out / "timings.json"
    timings: dict[str, float] = stored_json(log) or {}

    def record(times: dict[str, float]) -> None:
        """Keep each finished stage's minutes on disk at once, so that a run killed later
        keeps them; a stage found done keeps the time of the run that did it."""
        for name, seconds in times.items():
            if seconds > FOUND_DONE_SECONDS or name not in timings:
                timings[name] = seconds
        write_text(log, json.dumps(timings, indent=2))

    def timed(name, fn):
        began = time.perf_counter()
        _stage(name)
        result = fn()
        record({name: time.perf_counter() - began})
        return result

    def run_jobs(jobs: list[Job], desc: str) -> dict:
        """Each job here, one after another, or all of them side by side on the cluster."""
        if ray is None:
            return {job.name: timed(job.name, lambda j=job: j.fn(*j.args)) for job in jobs}
        _stage(f"{len(jobs)} {desc} on the Ray cluster")
        done = fan_out(ray, jobs, desc)
        record({name: seconds for name, (_, seconds) in done.items()})
        return {name: result for name, (result, _) in done.items()}

    datasets = {
        scene: timed(f"collect {scene}", lambda s=scene: _collect(preset, out, s, ray))
        for scene in SCENE_TASKS
        if any(t in preset.tasks for t in SCENE_TASKS[scene])
    }
    cells = [
        (scene, model, seed)
        for scene in datasets
        for model in preset.models
        for seed in preset.seeds_of(model)
    ]
    runs = _train_cells(preset, out, datasets, device, ray, cells, run_jobs)
    first = {(s, m): run for (s, m, seed), run in runs.items() if seed == 0}
    studies = [Job("theorem study", _theorem, (preset, out))]
    if "blocks" in datasets:
        error_args = (preset, out, first, device)
        studies.append(Job("experiment 1: model error", _model_error, error_args))
    evaluations = [
        (m, t, seed) for t in preset.tasks for s, m, seed in cells if t in SCENE_TASKS[s]
    ]
    results = _evaluate_cells(preset, out, runs, device, evaluations, run_jobs, studies)
    # GAP's closest rivals get GAP's seeds too, again while the seeds change who they are
    while preset.rival_seeds and (extra := _rival_cells(preset, results)):
        cells = [cell for cell, _ in extra]
        runs.update(_train_cells(preset, out, datasets, device, ray, cells, run_jobs))
        more = [(model, task, seed) for (_, model, seed), task in extra]
        results = _evaluate_cells(preset, out, runs, device, more, run_jobs, [], results)
    diagnoses = {}
    for task in preset.diagnose_tasks:
        scene = preset.scene_of_task(task)
        scene_runs = [
            first[scene, m] for m in preset.models if m in MODELS and MODELS[m].has_dynamics
        ]
        if not scene_runs:  # only RIG: no model to diagnose
            continue
        diagnoses[task] = timed(
            f"diagnose task {task}",
            lambda t=task, r=scene_runs: _diagnose(preset, out, r, t, device),
        )
    if video is not None:
        timed("experiment 3: video models", lambda: _video(preset, out, video, device))
    _stage("report")
    return write_report(out, preset, results, timings, diagnoses)


def _train_cells(preset, out: Path, datasets: dict, device: str, ray, cells, run_jobs) -> dict:
    """Train every (scene, model, seed) of ``cells``; their run folders by cell."""
    jobs = {_cell_name("train", m, s, seed): (s, m, seed) for s, m, seed in dict.fromkeys(cells)}
    args = {
        n: (preset, out, s, m, datasets[s], device, ray is None, seed)
        for n, (s, m, seed) in jobs.items()
    }
    done = run_jobs([Job(n, _train, a, gpu=True) for n, a in args.items()], "trainings")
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
        [*studies, *(Job(name, _evaluate, job[3]) for name, job in jobs.items())],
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


def _video(preset: ReproducePreset, out: Path, video: VideoData, device: str) -> None:
    """Train the three SVG variants on the same windows, then score them side by side."""
    configs = {v: VIDEO_PRESETS[preset.video](v, FORMAT_WINDOWS[video.format]) for v in VARIANTS}
    train, test = load_sequences(video.path, video.format, configs["svg"].window)
    runs = []
    for variant, config in configs.items():
        config = with_data(replace(config, device=device), train)
        run_dir = out / "video" / "runs" / variant
        VideoTrainer(
            config,
            train,
            test,
            run_dir,
            data_path=str(video.path.resolve()),
            data_format=video.format,
        ).run()
        runs.append(run_dir)
    target = out / "video" / "error"
    outputs = [target / name for name in (CSV_NAME, PLOT_NAME, GRID_NAME)]
    if all(path.is_file() for path in outputs) and not _trained_since(outputs[0], runs):
        print(f"{target} exists")
        return
    per_step_errors(runs, test, target, samples=preset.video_samples, progress=True)


def _collect(preset: ReproducePreset, out: Path, scene: str, ray: str | None = None) -> Path:
    path = out / "data" / scene
    if (path / "metadata.json").is_file():
        stored = read_json(path / "metadata.json")
        episodes = preset.episodes_for(scene)
        expected = episodes * preset.steps
        if stored.get("env_id") != preset.env_ids[scene]:
            raise GapError(
                f"{path} holds {stored.get('env_id')} data, the reproduction collects in"
                f" {preset.env_ids[scene]}; use another --out"
            )
        if (stored.get("total_episodes"), stored.get("total_steps")) != (episodes, expected):
            raise GapError(
                f"{path} holds {stored.get('total_episodes')} episodes"
                f" ({stored.get('total_steps')} steps), the {preset.name!r} preset"
                f" {episodes} x {preset.steps}; use another --out"
            )
        print(f"{path} exists")
        return path
    config = CollectConfig(
        env=preset.env_ids[scene],
        episodes=preset.episodes_for(scene),
        steps=preset.steps,
        workers=preset.workers,
        seed={"blocks": 0, "door": 1}[scene],
    )
    return collect(config, path, ray=ray)


def _train(
    preset,
    out: Path,
    scene: str,
    model: str,
    data_path: Path,
    device: str,
    progress: bool = True,
    seed: int = 0,
) -> Path:
    run_dir = out / "runs" / run_name(scene, model, seed)
    if model == "rig":  # the VAE, then SAC in the scene (gap.rig)
        return _train_rig(preset, run_dir, data_path, preset.env_ids[scene], device, progress, seed)
    config = train_config(preset, scene, model, device, seed)
    done = run_dir / CHECKPOINT
    if done.exists() and _trained_iterations(run_dir) >= config.iterations:
        print(f"{run_dir} is trained")
        return run_dir
    trainer = Trainer(
        config,
        load(data_path),
        run_dir,
        data_path=str(data_path),
        expected_env=preset.env_ids[scene],
        progress=progress,
    )
    trainer.run()
    return run_dir


def _train_rig(
    preset, run_dir: Path, data_path: Path, env_id: str, device: str, progress: bool, seed: int
) -> Path:
    rig = RIG_PRESETS[preset.rig or preset.train]()
    config = rig.with_overrides(device=device, seed=seed or None)
    RigTrainer(config, data_path, run_dir, expected_env=env_id, progress=progress).run()
    return run_dir


def _trained_iterations(run_dir: Path) -> int:
    try:
        payload = torch.load(run_dir / CHECKPOINT, map_location="cpu", weights_only=True)
        return int(payload["iteration"])
    except Exception:
        return -1


def _theorem(preset: ReproducePreset, out: Path) -> None:
    target = out / "theorem"
    if (target / "theorem.csv").is_file():
        print(f"{target} exists")
        return
    target.mkdir(parents=True, exist_ok=True)
    rows = run_study(StudyConfig(trials=preset.theorem_trials), threads=1)
    write_csv(rows, target / "theorem.csv")
    plot_study(rows, target / "theorem.png")


def _model_error(preset: ReproducePreset, out: Path, runs: dict, device: str) -> None:
    target = out / "model-error"
    blocks_runs = {
        m: runs["blocks", m] for m in preset.models if ("blocks", m) in runs and m in MODELS
    }
    labels = {model_label(m, run) for m, run in blocks_runs.items() if MODELS[m].has_decoder}
    table = target / "model_error.csv"
    if _table_models(table) >= labels and not _trained_since(table, blocks_runs.values()):
        print(f"{target} exists")
        return
    config = ModelErrorConfig(
        task=1,
        sequences=preset.error_sequences,
        starts=preset.error_starts,
        seed=0,
        groups=(0, 100, 10) if preset.error_sequences >= 100 else (0, 10),
    )
    write_outputs(
        run_experiment([str(r) for r in blocks_runs.values()], config, device), config, target
    )


def _trained_since(output: Path, runs) -> bool:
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


def _table_models(table: Path) -> set[str]:
    """The models an earlier Experiment 1 table holds (an extra model reruns it)."""
    if not table.is_file():
        return set()
    with open(table) as file:
        return {row["model"] for row in csv.DictReader(file)}


def _diagnose(preset, out: Path, runs: list[Path], task: int, device: str) -> list[str]:
    """`gap diagnose` of the scene's models on ``task``; reuses the verdict when done."""
    target = out / "diagnose" / f"task{task}"
    summary = target / "summary.json"
    names = sorted(run.name for run in runs)
    config = replace(preset.diagnose, task=task, cost=preset.cost, env_id=preset.task_env(task))
    stored = stored_json(summary)
    if stored is not None:
        stored_values = drop_fields_left_off(stored.get("config", {}), DIAGNOSE_FIELDS)
        stored_config = {**asdict(DiagnoseConfig()), **stored_values}
        same = sorted(stored["probes"]) == names and stored_config == asdict(config)
        same = same and "reading" in stored  # older diagnoses stored no `Reading`
        if same and not _trained_since(summary, runs):
            print(f"{target} exists")
            return stored["verdict"]
        print(f"{target}: other models, settings or checkpoints, diagnosing again")
    return diagnose([str(r) for r in runs], config, target, device)


def _evaluate(preset, out: Path, run_dir, name: str, task: int, device: str, seed: int = 0) -> dict:
    target = out / "eval" / eval_name(name, seed) / f"task{task}"
    summary_file = target / "summary.json"
    trials = preset.oracle_trials if name == "oracle" else preset.eval_trials
    config = EvalConfig(
        task=task,
        trials=trials,
        seed=0,
        cost=preset.cost,
        env_id=preset.task_env(task),
        cem=preset.cem,
        mpc=MPCConfig(replan_every=preset.replan_every),
        batch=10 if name == "oracle" else 50,
    )
    config = as_played(config, run_dir is not None and is_rig_run(run_dir))
    stored = stored_json(summary_file)
    if stored is not None:
        if _trained_since(summary_file, [run_dir]):
            print(f"{target}: its model trained further since, evaluating again")
        elif _same_protocol(stored.get("config", {}), config):
            print(f"{target} exists")
            return stored
        else:
            print(f"{target}: planned with other settings, evaluating again")
    planner, _ = build_planner(
        None if run_dir is None else str(run_dir),
        name == "oracle",
        device,
        preset.cem,
        cost=preset.cost,
    )
    evaluate(planner, name, config, target)
    return read_json(summary_file)


def _same_protocol(stored: dict, config) -> bool:
    """Whether a stored evaluation's config plans as ``config`` does (trials, seed, cost,
    CEM and replanning; a summary from before a field existed has that field's default, and
    one from before a planner option was removed plans as now only where it was off)."""
    stored = stored_eval_config(stored)
    if any(name in stored for name in EVAL_FIELDS):  # a removed option was on
        return False
    expected = asdict(config)
    stored_mpc = {**asdict(MPCConfig()), **stored.get("mpc", {})}
    stored_cem = {**asdict(CEMConfig()), **stored.get("cem", {})}
    keys = ("task", "trials", "seed", "cost")
    same_planner = stored_mpc == expected["mpc"] and stored_cem == expected["cem"]
    # an evaluation from before env_id was recorded played the scene's first version
    scene = SCENE_VERSIONS[TASK_ENV[config.task]]
    same_scene = stored.get("env_id") or scene[0]
    return (
        same_planner
        and same_scene == expected["env_id"]
        and all(stored.get(k) == expected[k] for k in keys)
    )

"""`gap eval`: success rate of latent MPC (or the oracle) on one of Tasks 1-4.

Trials are planned in batches of episodes (one CEM call per batch). Writes a per-trial CSV,
a summary JSON and an animated GIF (goal | actual | the model's predicted frame).
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gap.env_ids import ENV_IDS, SCENE_VERSIONS, TASK_ENV
from gap.envs import make_task_env
from gap.errors import GapError
from gap.files import atomic_open, write_text
from gap.models.registry import load_model
from gap.planning.cem import CEMConfig, make_generator
from gap.planning.episodes import EpisodeRecord, MPCConfig, run_episodes, trial_seed
from gap.planning.latent_mpc import LatentPlanner
from gap.planning.oracle import OraclePlanner
from gap.removed_options import CEM_FIELDS, EVAL_FIELDS, drop_fields_left_off
from gap.rig.policy import is_rig_run, load_rig_policy
from gap.runs import CONFIG, model_file, read_json
from gap.stats import wilson_interval
from gap.training.runtime import resolve_device
from gap.viz.files import save_gif

TASKS = (1, 2, 3, 4)


@dataclass(frozen=True)
class EvalConfig:
    task: int
    trials: int = 200
    seed: int = 0
    batch: int = 50  # episodes planned together
    videos: int = 3
    cost: str = "latent"  # the latent planner's cost (gap.planning.latent_mpc.COSTS)
    env_id: str | None = None  # the scene version played (None: the task's current one)
    cem: CEMConfig = CEMConfig()
    mpc: MPCConfig = MPCConfig()


def stored_eval_config(stored: dict) -> dict:
    """A summary.json's ``config`` as if written now: the removed options' fields dropped
    where their option was off (`gap.removed_options`), in it and in its ``cem``."""
    config = drop_fields_left_off(stored, EVAL_FIELDS)
    if isinstance(config.get("cem"), dict):
        config["cem"] = drop_fields_left_off(config["cem"], CEM_FIELDS)
    return config


@dataclass(frozen=True)
class EvalSummary:
    task: int
    planner: str
    trials: int
    successes: int
    rate: float
    low: float
    high: float
    mean_final_distance: float
    mean_planning_seconds: float
    # the success rate under the task's other thresholds, by name (the door: the authors')
    other_rates: dict[str, float] = field(default_factory=dict)


def validate(config: EvalConfig) -> None:
    """Refuse an unknown task or no trials, with one clear line."""
    if config.task not in TASKS:
        raise GapError(f"unknown task {config.task!r}; tasks are 1, 2, 3 and 4")
    if config.trials < 1:
        raise GapError(f"--trials must be at least 1, got {config.trials}")


def evaluate(
    planner,
    planner_name: str,
    config: EvalConfig,
    out: Path,
    progress: bool = True,
    source: dict | None = None,
):
    """Run ``config.trials`` episodes of ``config.task``; write CSV, JSON and GIF into ``out``
    (the JSON records ``source``, the model's run and iteration, when given)."""
    validate(config)
    config = as_played(config, getattr(planner, "acts_per_step", False))
    out.mkdir(parents=True, exist_ok=True)
    generator = make_generator(config.seed)
    batches = batch_seeds(config)
    envs = [make_task_env(config.task, config.env_id) for _ in batches[0]]
    records: list[EpisodeRecord] = []
    try:
        with trial_bar(config, planner_name, progress) as bar:
            for seeds in batches:
                record = max(0, config.videos - len(records))
                records += run_episodes(
                    envs[: len(seeds)], planner, seeds, config.mpc, generator, record=record
                )
                bar.update(len(seeds))
                bar.set_postfix(success=f"{np.mean([r.success for r in records]):.2f}")
    finally:
        for env in envs:
            env.close()
    summary = summarise(records, config.task, planner_name)
    write_outputs(records, summary, config, out, source)
    return summary


def batch_seeds(config: EvalConfig) -> list[list[int]]:
    """The trials' reset seeds, in the batches of ``config.batch`` that are planned together."""
    batch = min(config.batch, config.trials)
    trials = [trial_seed(config.seed, t) for t in range(config.trials)]
    return [trials[first : first + batch] for first in range(0, config.trials, batch)]


def trial_bar(config: EvalConfig, planner_name: str, progress: bool) -> tqdm:
    """The progress bar over the trials of one evaluation."""
    return tqdm(
        total=config.trials,
        desc=f"task {config.task} {planner_name}",
        unit="trial",
        disable=not progress,
    )


def summarise(records: list[EpisodeRecord], task: int, planner_name: str) -> EvalSummary:
    successes = sum(r.success for r in records)
    low, high = wilson_interval(successes, len(records))
    return EvalSummary(
        task=task,
        planner=planner_name,
        trials=len(records),
        successes=successes,
        rate=successes / len(records),
        low=low,
        high=high,
        mean_final_distance=float(np.mean([r.final_distance for r in records])),
        mean_planning_seconds=float(np.mean([r.planning_seconds for r in records])),
        other_rates={
            name: float(np.mean([r.successes[name] for r in records]))
            for name in records[0].successes
        },
    )


def model_source(run: str | None, oracle: bool, iteration: int | None) -> dict | None:
    """What summary.json records of the model planned with: its run directory (resolved) and
    the snapshot iteration (None: the run's checkpoint); `gap compare --against` averages
    the evaluations of one run's snapshots into one observation."""
    if run is None or oracle:
        return None
    return {"run": str(Path(run).resolve()), "iteration": iteration}


def write_outputs(
    records, summary: EvalSummary, config: EvalConfig, out: Path, source: dict | None = None
) -> None:
    extra = list(records[0].distances)[1:]  # the first is final_distance
    thresholds = list(records[0].successes)
    with atomic_open(out / "trials.csv") as file:
        writer = csv.writer(file)
        header = ["trial", "seed", "success", *thresholds, "final_distance", *extra]
        writer.writerow([*header, "planning_seconds"])
        for trial, r in enumerate(records):
            successes = (int(r.successes[name]) for name in thresholds)
            distances = (f"{r.distances[name]:.5f}" for name in extra)
            row = [trial, r.seed, int(r.success), *successes, f"{r.final_distance:.5f}", *distances]
            writer.writerow([*row, f"{r.planning_seconds:.4f}"])
    values = {**asdict(summary), "config": asdict(config)}
    if source is not None:
        values["model"] = source
    write_text(out / "summary.json", json.dumps(values, indent=2))
    frames = [f for r in records for f in r.frames]
    if frames:
        save_gif(frames, out / "episodes.gif")


def build_planner(
    run: str | None,
    oracle: bool,
    device: str,
    cem_config: CEMConfig,
    precision: str = "fp32",
    cost: str = "latent",
    iteration: int | None = None,
):
    """The oracle, latent MPC with the model trained in ``run`` (its checkpoint, or the
    weight snapshot of ``iteration``; rolled out at ``precision``, scored by ``cost``, see
    `gap.planning.latent_mpc`), or the policy of a RIG run; and its name."""
    if oracle:
        return OraclePlanner(cem_config), "oracle"
    if run is None:
        raise GapError("give --run RUN_DIR (a trained model) or --oracle")
    torch_device = resolve_device(device)
    if is_rig_run(run):  # a policy, not a model to plan with: acts on every step
        if iteration is not None:
            raise GapError(f"{run} is a RIG run: --iteration plans with a model's snapshots")
        policy = load_rig_policy(run, torch_device)
        return policy, policy.name
    model = load_model(run if iteration is None else model_file(run, iteration), torch_device)
    return LatentPlanner(model, cem_config, torch_device, precision, cost), model.name


def run_env_id(run: str | Path, task: int) -> str | None:
    """The scene version a run was trained on (None: its folder records none); refuses a
    model trained on the other scene's data, in one line."""
    config_file = Path(run) / CONFIG
    if not config_file.is_file():
        return None
    env_id = read_json(config_file).get("data", {}).get("env_id")
    versions = SCENE_VERSIONS[TASK_ENV[task]]
    if env_id is not None and env_id not in versions:
        raise GapError(f"{run} was trained on {env_id} data; task {task} needs {versions[-1]}")
    return env_id


def task_env_id(run: str | None, task: int, asked: str | None) -> str:
    """The scene version to play ``task`` in: ``asked`` (`--env`), else the run's, else the
    task's current one; a run and an ``asked`` version that differ are refused."""
    trained = run_env_id(run, task) if run is not None else None
    if asked is not None:
        if asked not in SCENE_VERSIONS[TASK_ENV[task]]:
            versions = " or ".join(SCENE_VERSIONS[TASK_ENV[task]])
            raise GapError(f"--env {asked}: task {task} is played in {versions}")
        if trained is not None and trained != asked:
            raise GapError(f"--env {asked}, but {run} was trained on {trained} data")
        return asked
    return trained or ENV_IDS[TASK_ENV[task]]


def as_played(config: EvalConfig, acts_per_step: bool) -> EvalConfig:
    """The protocol a planner plays: a policy (RIG) acts, and so replans, after every step."""
    return replace(config, mpc=replace(config.mpc, replan_every=1)) if acts_per_step else config


def check_replan_every(value: int, horizon: int = CEMConfig.horizon) -> None:
    """Refuse a `--replan-every` outside 1 .. the plan's horizon, with one clear line."""
    if not 1 <= value <= horizon:
        raise GapError(
            f"--replan-every must be between 1 and the plan's {horizon} steps, got {value}"
        )

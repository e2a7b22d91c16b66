"""The stages of a reproduction, one function each. Every stage returns at once where
`folder.staleness` finds its earlier outputs standing, and says why it runs again where not."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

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
from gap.models.registry import MODELS
from gap.planning.cem import CEMConfig
from gap.planning.episodes import MPCConfig
from gap.removed_options import DIAGNOSE_FIELDS, EVAL_FIELDS, drop_fields_left_off
from gap.reproduction.folder import ReproductionFolder, staleness
from gap.reproduction.presets import SHARED_COLLECTION, ReproducePreset, train_config
from gap.reproduction.seed_analysis import FIGURES, plot_success
from gap.rig.config import PRESETS as RIG_PRESETS
from gap.rig.policy import is_rig_run
from gap.rig.train import RigTrainer
from gap.runs import CHECKPOINT, read_json, stored_json, stored_table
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


def _stands(target: Path, reason: str | None) -> bool:
    """Say whether a stage's outputs in ``target`` stand, or why the stage runs again."""
    if reason is None:
        print(f"{target} exists")
    elif reason != "missing":
        print(f"{target}: {reason}, running it again")
    return reason is None


def collect_stage(
    preset: ReproducePreset,
    out: Path,
    scene: str,
    ray: str | None = None,
    collection: int | None = None,
) -> Path:
    """The scene's random-policy dataset (``collection``: that seed's own, else the shared
    one); data of another scene or size is refused."""
    path = ReproductionFolder(out).data(scene, collection)
    episodes = preset.episodes_for(scene)
    if (path / "metadata.json").is_file():
        stored = read_json(path / "metadata.json")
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
        episodes=episodes,
        steps=preset.steps,
        workers=preset.workers,
        seed=SHARED_COLLECTION[scene] if collection is None else collection,
    )
    return collect(config, path, ray=ray)


def train_stage(
    preset,
    out: Path,
    scene: str,
    model: str,
    data_path: Path,
    device: str,
    progress: bool = True,
    seed: int = 0,
) -> Path:
    """Train (or resume) one (scene, model, seed) cell to its budget; its run folder."""
    run_dir = ReproductionFolder(out).run(scene, model, seed)
    env_id = preset.env_ids[scene]
    if model == "rig":  # the VAE, then SAC in the scene (gap.rig)
        rig = RIG_PRESETS[preset.rig or preset.train]()
        config = rig.with_overrides(device=device, seed=seed or None)
        RigTrainer(config, data_path, run_dir, expected_env=env_id, progress=progress).run()
        return run_dir
    config = train_config(preset, scene, model, device, seed)
    iterations = _trained_iterations(run_dir)
    short = f"trained to {iterations:,} of {config.iterations:,} iterations"
    differs = None if iterations >= config.iterations else short
    if _stands(run_dir, staleness([run_dir / CHECKPOINT], differs=differs)):
        return run_dir
    data = load(data_path)
    Trainer(
        config, data, run_dir, data_path=str(data_path), expected_env=env_id, progress=progress
    ).run()
    return run_dir


def _trained_iterations(run_dir: Path) -> int:
    try:
        payload = torch.load(run_dir / CHECKPOINT, map_location="cpu", weights_only=True)
        return int(payload["iteration"])
    except Exception:
        return -1


def theorem_stage(preset: ReproducePreset, out: Path) -> None:
    """The Theorem 1 study: its table and figure."""
    target = ReproductionFolder(out).theorem
    if _stands(target, staleness([target / "theorem.csv"])):
        return
    target.mkdir(parents=True, exist_ok=True)
    rows = run_study(StudyConfig(trials=preset.theorem_trials), threads=1)
    write_csv(rows, target / "theorem.csv")
    plot_study(rows, target / "theorem.png")


def _model_error(preset: ReproducePreset, out: Path, runs: dict) -> tuple[dict, str | None]:
    """Experiment 1's blocks models of ``runs`` (by (scene, model)) and why it must run
    (None: its table stands, or no model of them predicts images)."""
    target = ReproductionFolder(out).model_error
    blocks_runs = {
        m: runs["blocks", m] for m in preset.models if ("blocks", m) in runs and m in MODELS
    }
    labels = {model_label(m, run) for m, run in blocks_runs.items() if MODELS[m].has_decoder}
    if not labels:  # no model that predicts images (the inverse model, RIG)
        return blocks_runs, None
    table = target / "model_error.csv"
    rows = stored_table(table)  # a damaged table is said in one line and made again
    held = set() if rows is None else {row["model"] for row in rows}  # an extra model reruns it
    differs = None if held >= labels else "other models"
    return blocks_runs, staleness([table], blocks_runs.values(), differs)


def model_error_stands(preset: ReproducePreset, out: Path, runs: dict) -> bool:
    """Whether Experiment 1 with these runs has nothing to do."""
    return _model_error(preset, out, runs)[1] is None


def model_error_stage(preset: ReproducePreset, out: Path, runs: dict, device: str) -> None:
    """Experiment 1 on Task 1 with the blocks models of ``runs`` (by (scene, model))."""
    target = ReproductionFolder(out).model_error
    blocks_runs, reason = _model_error(preset, out, runs)
    if _stands(target, reason):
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


def _diagnosis(preset, out: Path, runs: list[Path], task: int):
    """Where `gap diagnose` of ``runs`` on ``task`` writes, its config, its stored summary
    and why it must run (None: it stands)."""
    target = ReproductionFolder(out).diagnosis(task)
    summary = target / "summary.json"
    config = replace(preset.diagnose, task=task, cost=preset.cost, env_id=preset.task_env(task))
    stored = stored_json(summary)
    same = stored is not None and "reading" in stored  # older diagnoses stored no `Reading`
    if same:
        stored_values = drop_fields_left_off(stored.get("config", {}), DIAGNOSE_FIELDS)
        stored_config = {**asdict(DiagnoseConfig()), **stored_values}
        names = sorted(run.name for run in runs)
        same = sorted(stored["probes"]) == names and stored_config == asdict(config)
    differs = None if same else "other models or settings"
    return target, config, stored, staleness([summary], runs, differs)


def diagnosis_stands(preset, out: Path, runs: list[Path], task: int) -> bool:
    """Whether the diagnosis of ``runs`` on ``task`` has nothing to do."""
    return _diagnosis(preset, out, runs, task)[3] is None


def diagnose_stage(preset, out: Path, runs: list[Path], task: int, device: str) -> list[str]:
    """`gap diagnose` of the scene's models on ``task``; reuses the verdict when done."""
    target, config, stored, reason = _diagnosis(preset, out, runs, task)
    if _stands(target, reason):
        return stored["verdict"]
    return diagnose([str(r) for r in runs], config, target, device)


def _evaluation(preset, out: Path, run_dir, name: str, task: int, seed: int):
    """Where Experiment 2 of one planner on ``task`` writes, its config, its stored summary
    and why it must run (None: its outputs stand)."""
    target = ReproductionFolder(out).evaluation(name, task, seed)
    summary_file = target / "summary.json"
    config = EvalConfig(
        task=task,
        trials=preset.oracle_trials if name == "oracle" else preset.eval_trials,
        seed=0,
        cost=preset.cost,
        env_id=preset.task_env(task),
        cem=preset.cem,
        mpc=MPCConfig(replan_every=preset.replan_every),
        batch=10 if name == "oracle" else 50,
    )
    config = as_played(config, run_dir is not None and is_rig_run(run_dir))
    stored = stored_json(summary_file)
    same = stored is not None and same_protocol(stored.get("config", {}), config)
    differs = None if same else "planned with other settings"
    table = stored_table(target / "trials.csv") if same else None
    if same and table is not None and len(table) != config.trials:
        differs = f"trials.csv holds {len(table)} of its {config.trials} trials"
    elif same and table is None and (target / "trials.csv").is_file():
        differs = "trials.csv is damaged"
    reason = staleness([summary_file, target / "trials.csv"], [run_dir], differs)
    return target, config, stored, reason


def evaluation_stands(preset, out: Path, run_dir, name: str, task: int, seed: int = 0) -> bool:
    """Whether Experiment 2 of ``name`` on ``task`` has nothing to do (its model may be gone)."""
    return _evaluation(preset, out, run_dir, name, task, seed)[3] is None


def evaluate_stage(
    preset, out: Path, run_dir, name: str, task: int, device: str, seed: int = 0
) -> dict:
    """Experiment 2: one planner (a run, or the oracle) on one task; its summary."""
    target, config, stored, reason = _evaluation(preset, out, run_dir, name, task, seed)
    if _stands(target, reason):
        return stored
    model = None if run_dir is None else str(run_dir)
    planner, _ = build_planner(model, name == "oracle", device, preset.cem, cost=preset.cost)
    evaluate(planner, name, config, target)
    return read_json(target / "summary.json")


def same_protocol(stored: dict, config) -> bool:
    """Whether a stored evaluation's config plans as ``config`` does (trials, seed, cost,
    CEM and replanning; a summary from before a field existed has that field's default, and
    one from before a planner option was removed plans as now only where it was off)."""
    stored = stored_eval_config(stored)
    if any(name in stored for name in EVAL_FIELDS):  # a removed option was on
        return False
    expected = asdict(config)
    # an evaluation from before env_id was recorded played the scene's first version
    played = stored.get("env_id") or SCENE_VERSIONS[TASK_ENV[config.task]][0]
    return (
        {**asdict(MPCConfig()), **stored.get("mpc", {})} == expected["mpc"]
        and {**asdict(CEMConfig()), **stored.get("cem", {})} == expected["cem"]
        and played == expected["env_id"]
        and all(stored.get(k) == expected[k] for k in ("task", "trials", "seed", "cost"))
    )


def video_stage(preset: ReproducePreset, out: Path, video: VideoData, device: str) -> None:
    """Experiment 3: the three SVG variants on the same windows, then scored side by side."""
    folder = ReproductionFolder(out)
    configs = {v: VIDEO_PRESETS[preset.video](v, FORMAT_WINDOWS[video.format]) for v in VARIANTS}
    train, test = load_sequences(video.path, video.format, configs["svg"].window)
    runs = [folder.video_run(variant) for variant in configs]
    data_path = str(video.path.resolve())
    for config, run_dir in zip(configs.values(), runs, strict=True):
        config = with_data(replace(config, device=device), train)
        VideoTrainer(
            config, train, test, run_dir, data_path=data_path, data_format=video.format
        ).run()
    target = folder.video_error
    outputs = [target / name for name in (CSV_NAME, PLOT_NAME, GRID_NAME)]
    if _stands(target, staleness(outputs, runs)):
        return
    per_step_errors(runs, test, target, samples=preset.video_samples, progress=True)


def figures_stage(out: Path, results: dict, tasks: list[int]) -> list[str]:
    """The success bar charts of the report (Figs. 6 and 7); the names of those drawn."""
    folder = ReproductionFolder(out)
    return [
        name
        for name, shown in FIGURES.items()
        if plot_success(results, shown, tasks, folder.figure(name))
    ]

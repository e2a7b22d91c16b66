"""`gap diagnose`: which link of a trained model's planning loop is the weakest?

Latent MPC needs two things of a model: a cost that ranks final states like the task does,
and dynamics that predict where a plan leads. On one task, with the same trial seeds and CEM
settings in every row, this plans with the true simulator scored by the task distance
(``oracle``), by the pixel distance to the goal image (``sim + pixel`` and, after a blur,
``sim + blurred pixel``) and by the model's encoder (``sim + <model> cost``: its cost with
perfect dynamics), and with the model's own dynamics and cost (``<model>``, as `gap eval`).
Beside the rows it probes the dynamics on random action sequences from the task's starts,
and checks on those sequences whether the pixel cost sees the task at all; without ``--run``
only the simulator rows and that check run. Writes ``diagnose.csv``, ``summary.json``,
``diagnose.png`` and ``verdict.txt`` (a few lines on the weakest link); docs/diagnose.md
describes every row and probe.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gap.envs import make_task_env
from gap.errors import GapError
from gap.experiments.evaluate import (
    EvalConfig,
    check_replan_every,
    evaluate,
    stored_eval_config,
    task_env_id,
)
from gap.experiments.model_error import true_rollouts
from gap.experiments.reading import Probes, SceneCheck, read, render
from gap.files import atomic_open, write_text
from gap.models.base import images_to_tensor
from gap.models.diagnostics import latent_rollout_errors, shuffled_action_errors
from gap.models.registry import load_model
from gap.planning.blur import blurred_pixel_frame_cost
from gap.planning.cem import CEMConfig, cem, make_generator
from gap.planning.episodes import MPCConfig, trial_seed
from gap.planning.latent_mpc import LatentPlanner
from gap.planning.oracle import SimulatorPlanner, pixel_frame_cost
from gap.runs import CONFIG, METRICS, read_json, stored_json
from gap.training.runtime import resolve_device
from gap.viz.files import save_figure


@dataclass(frozen=True)
class DiagnoseConfig:
    task: int = 1
    trials: int = 20
    samples: int = 300  # CEM samples in every planning row
    seed: int = 0
    sequences: int = 300  # random action sequences per start for the probes
    starts: int = 5
    cost: str = "latent"  # the learned row's planning cost (gap.planning.latent_mpc.COSTS)
    precision: str = "fp32"
    workers: int = 2  # processes that replay candidates in the simulator rows
    replan_every: int = 15  # actions executed per plan in every row (the paper's: 15)
    env_id: str | None = None  # the scene version (None: the runs', else the current one)

    def validate(self) -> None:
        if self.task not in (1, 2, 3, 4):
            raise GapError(f"unknown task {self.task!r}; tasks are 1, 2, 3 and 4")
        for name in ("trials", "samples", "sequences", "starts", "workers"):
            if getattr(self, name) < 1:
                raise GapError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if self.sequences < 2:
            raise GapError("--sequences must be at least 2 (the probes shuffle actions)")
        check_replan_every(self.replan_every)


GRID_SIDE = 7  # hand positions per axis of the hand's range, and door angles
BLOCK_CLEARANCE = 0.09  # hand positions this near a block are left out of the grid


def scene_grid(models: dict, config: DiagnoseConfig, device) -> dict[str, float] | None:
    """In the door scene, each cost's rank correlation with the angle error over posed
    frames: the hand on a 7 x 7 grid of its range and at the goal image's spot, the door at
    7 angles from -pi/2 to 0, from each of ``config.starts`` task starts (mean over them).
    Random sequences from a start rarely move the door, so their correlation mostly ranks
    the hand; this one asks whether a cost sees the door at all. None in the block scene."""
    env = make_task_env(config.task, config.env_id)
    if not hasattr(env.unwrapped, "pose_frames"):
        env.close()
        return None
    angles = np.linspace(-np.pi / 2, 0.0, GRID_SIDE)
    costs = {
        "pixel": pixel_frame_cost,
        "blurred pixel": blurred_pixel_frame_cost,
        **{label: _latent_frame_cost(model, device) for label, model in models.items()},
    }
    rhos: dict[str, list[float]] = {name: [] for name in costs}
    try:
        for start_index in range(config.starts):
            observation, _ = env.reset(seed=trial_seed(config.seed, start_index))
            scene, goal = env.unwrapped, env.unwrapped.get_sim_state().goal
            low, high = scene.hand_low[:2], scene.hand_high[:2]
            hands = [
                np.array([x, y])
                for x in np.linspace(low[0], high[0], GRID_SIDE)
                for y in np.linspace(low[1], high[1], GRID_SIDE)
            ] + [goal["goal_hand"]]
            frames, errors = [], []
            for hand in hands:
                if np.linalg.norm(scene.block_pos - hand, axis=1).min() < BLOCK_CLEARANCE:
                    continue
                posed = scene.pose_frames(hand, angles)
                for angle, frame in zip(angles, posed, strict=True):
                    if frame is not None:
                        frames.append(frame)
                        errors.append(abs(angle - float(goal["goal_angle"])))
            images = np.stack(frames)[None]
            goal_image = observation["desired_goal"][None]
            start = observation["observation"][None]
            for name, cost in costs.items():
                rhos[name].append(_spearman(cost(images, goal_image, start)[0], np.array(errors)))
    finally:
        env.close()
    return {name: float(np.mean(values)) for name, values in rhos.items()}


def _latent_frame_cost(model, device):
    """A `FrameCost`: the model's latent distance of each final frame to its goal latent."""

    @torch.no_grad()
    def cost(frames: np.ndarray, goals: np.ndarray, starts: np.ndarray) -> np.ndarray:
        goal, start = (images_to_tensor(x, device) for x in (goals, starts))
        z = model.posterior_means(images_to_tensor(frames, device), goal, start)
        distance = (z - model.goal_latent(goal, start)[:, None]).square().mean(-1)
        return distance.cpu().numpy()

    return cost


def _run_row(
    planner,
    name: str,
    config: DiagnoseConfig,
    out: Path,
    batch: int,
    cost: str = "latent",
) -> dict:
    """Success of one planning row; reuses a finished row with the same settings. ``cost``
    is recorded for the learned rows (the simulator rows ignore it)."""
    cem_config = CEMConfig(samples=config.samples, elites=min(CEMConfig.elites, config.samples))
    eval_config = EvalConfig(
        task=config.task,
        trials=config.trials,
        seed=config.seed,
        batch=batch,
        videos=0,
        cost=cost,
        env_id=config.env_id,
        cem=cem_config,
        mpc=MPCConfig(replan_every=config.replan_every),
    )
    summary_file = out / "summary.json"
    stored = stored_json(summary_file)
    if stored is not None:
        # a row stored before a field existed has that field's default; one stored before a
        # planner option was removed, that option's field where it was off
        defaults = json.loads(json.dumps(asdict(EvalConfig(task=config.task))))
        values = {**defaults, **stored_eval_config(stored.get("config", {}))}
        if values == json.loads(json.dumps(asdict(eval_config))):
            return stored
    evaluate(planner, name, eval_config, out)
    return read_json(summary_file)


def planning_rows(models: dict, config: DiagnoseConfig, out: Path, device) -> dict[str, dict]:
    """Row name -> eval summary: the oracle, sim + pixel, and per model its two rows."""
    cem_config = CEMConfig(samples=config.samples, elites=min(CEMConfig.elites, config.samples))
    simulated = {
        ("oracle", "oracle"): None,
        ("sim + pixel", "sim-pixel"): pixel_frame_cost,
        ("sim + blurred pixel", "sim-pixel-blur"): blurred_pixel_frame_cost,
        **{
            (f"sim + {label} cost", f"sim-{label}"): _latent_frame_cost(model, device)
            for label, model in models.items()
        },
    }
    rows = {}
    for (name, folder), frame_cost in simulated.items():
        planner = SimulatorPlanner(cem_config, frame_cost, workers=config.workers)
        try:
            rows[name] = _run_row(planner, name, config, out / folder, 10)
        finally:
            planner.close()
    for label, model in models.items():
        learned = LatentPlanner(model, cem_config, device, config.precision, config.cost)
        rows[label] = _run_row(learned, label, config, out / f"learned-{label}", 50, config.cost)
    return rows


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    finite = np.isfinite(a) & np.isfinite(b)  # an inf or NaN cost ranks nothing
    a, b = a[finite], b[finite]
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:  # constant: no rank correlation
        return 0.0
    value = spearmanr(a, b).statistic
    return float(value) if np.isfinite(value) else 0.0


@torch.no_grad()
def probe_models(
    models: dict, config: DiagnoseConfig, device
) -> tuple[dict[str, Probes], SceneCheck]:
    """Run the dynamics probes of every model on the same random sequences and starts (its
    plans scored as `planning_rows` scores them), and the scene check of the pixel costs on
    those sequences."""
    cem_config = CEMConfig(samples=config.samples, elites=min(CEMConfig.elites, config.samples))
    env = make_task_env(config.task, config.env_id)
    rng = np.random.default_rng(config.seed)
    pixel_rho, blurred_rho = [], []
    horizon = CEMConfig.horizon
    sums: dict[str, dict[str, list]] = {label: {} for label in models}
    planners = {
        label: LatentPlanner(model, CEMConfig(), device, config.precision, config.cost)
        for label, model in models.items()
    }
    try:
        for start_index in tqdm(range(config.starts), desc="diagnose probes", unit="start"):
            observation, _ = env.reset(seed=trial_seed(config.seed, start_index))
            snapshot = env.get_sim_state()
            actions = rng.uniform(-1, 1, (config.sequences, horizon, 4)).astype(np.float32)
            frames, true_costs = true_rollouts(env, snapshot, actions)
            start, goal = observation["observation"], observation["desired_goal"]
            finals = frames[None, :, -1]
            for cost_of_frames, rhos in (
                (pixel_frame_cost, pixel_rho),
                (blurred_pixel_frame_cost, blurred_rho),
            ):
                image_costs = cost_of_frames(finals, goal[None], start[None])[0]
                rhos.append(_spearman(image_costs, true_costs))
            all_frames = np.concatenate(
                [np.broadcast_to(start, (len(actions), 1, *start.shape)), frames], axis=1
            )
            for label, model in models.items():
                cost = planners[label].cost_function(start[None], goal[None], start[None])
                generator = make_generator(config.seed + start_index, device)
                found = {
                    **_sequence_probes(model, cost, actions, all_frames, start, goal, device),
                    **_plan_probe(model, cost, env, snapshot, observation, cem_config, generator),
                }
                found["cost_spearman"] = _spearman(found.pop("predicted"), true_costs)
                found["encoder_spearman"] = _spearman(found.pop("encoder_costs"), true_costs)
                for key, value in found.items():
                    sums[label].setdefault(key, []).append(value)
    finally:
        env.close()
    probes = {}
    for label, found in sums.items():  # each probe's mean over the starts
        space = found.pop("action_space")[0]
        means = {key: np.mean(values, axis=0) for key, values in found.items()}
        spearman = {key: float(means.pop(key)) for key in ("cost_spearman", "encoder_spearman")}
        probes[label] = Probes(action_space=space, **means, **spearman)
    return probes, SceneCheck(float(np.mean(pixel_rho)), float(np.mean(blurred_rho)))


def _sequence_probes(model, cost, actions, all_frames, start, goal, device) -> dict:
    """One model's probes over one start's random sequences: its latent rollout and copy
    errors, its true and shuffled-action errors, its planning cost of every sequence and
    the encoder's latent distance of each true final frame to the goal."""
    predicted = cost(torch.as_tensor(actions, device=device)[None])[0].cpu().numpy()
    latent, action, encoder_costs = [], [], []
    for first in range(0, len(actions), 50):
        block = slice(first, min(first + 50, len(actions)))
        images = images_to_tensor(all_frames[block], device)
        count = images.shape[0]
        goals = images_to_tensor(goal[None], device).expand(count, -1, -1, -1)
        starts = images_to_tensor(start[None], device).expand(count, -1, -1, -1)
        moves = torch.as_tensor(actions[block], device=device)
        latent.append(latent_rollout_errors(model, images, moves, goals, starts))
        if count > 1:
            action.append(shuffled_action_errors(model, images, moves, goals, starts))
        means = model.posterior_means(images[:, -1:], goals, starts)[:, 0]
        z_goal = model.goal_latent(goals[:1], starts[:1])
        encoder_costs.append((means - z_goal).square().mean(-1).cpu().numpy())
    return {
        "latent_rollout": torch.stack([e.rollout for e in latent]).mean(0).numpy(),
        "latent_copy": torch.stack([e.copy for e in latent]).mean(0).numpy(),
        "true_actions": torch.stack([e.true for e in action]).mean(0).numpy(),
        "shuffled_actions": torch.stack([e.shuffled for e in action]).mean(0).numpy(),
        "action_space": action[0].space,
        "predicted": predicted,
        "encoder_costs": np.concatenate(encoder_costs),
    }


def _plan_probe(model, cost, env, snapshot, observation, cem_config, generator) -> dict:
    """The latent rollout and copy errors along the model's own CEM plan from the start."""
    start, goal = observation["observation"], observation["desired_goal"]
    device = generator.device
    low = torch.full((4,), -1.0, device=device)
    plan = cem(cost, low, -low, cem_config, batch=1, generator=generator).actions
    plan_frames, _ = true_rollouts(env, snapshot, plan.cpu().numpy())
    plan_images = np.concatenate([start[None, None], plan_frames], axis=1)
    images, goals, starts = (
        images_to_tensor(x, device) for x in (plan_images, goal[None], start[None])
    )
    planned = latent_rollout_errors(model, images, plan, goals, starts)
    return {"plan_rollout": planned.rollout.numpy(), "plan_copy": planned.copy.numpy()}


def heldout_closeness(run: Path, model) -> dict[str, int]:
    """`Probes.heldout_steps_closer` and `heldout_steps` from a run folder's last held-out
    evaluation; empty where the run logged none (older runs, or a bare checkpoint file)."""
    metrics, config = run / METRICS, run / CONFIG
    if not (metrics.is_file() and config.is_file()):
        return {}
    closer = read_json(metrics).get("heldout/latent_steps_closer")
    if closer is None:
        return {}
    train = read_json(config)["config"]
    steps = min(train["eval_horizon"], model.max_horizon(train["chunk_length"]))
    return {"heldout_steps_closer": int(closer), "heldout_steps": steps}


def write_outputs(
    rows, probes: dict[str, Probes], scene: SceneCheck, config: DiagnoseConfig, out: Path
) -> list[str]:
    """diagnose.csv, summary.json (with the `Reading`), verdict.txt and diagnose.png; returns
    the verdict's lines."""
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "diagnose.csv") as file:
        writer = csv.writer(file)
        writer.writerow(["section", "name", "metric", "step", "value"])
        for name, summary in rows.items():
            for metric in ("rate", "low", "high", "successes", "trials", "mean_final_distance"):
                writer.writerow(["planning", name, metric, "", summary[metric]])
        pixel = {"pixel": scene.pixel_spearman, "blurred pixel": scene.blurred_pixel_spearman}
        for name, value in pixel.items():
            writer.writerow(["scene", name, "cost_spearman", "", f"{value:.4f}"])
        for name, value in (scene.grid or {}).items():
            writer.writerow(["scene", name, "grid_spearman", "", f"{value:.4f}"])
        for label, probe in probes.items():
            for metric, values in (
                ("latent_rollout_mse", probe.latent_rollout),
                ("latent_copy_mse", probe.latent_copy),
                (f"{probe.action_space}_mse_true_actions", probe.true_actions),
                (f"{probe.action_space}_mse_shuffled_actions", probe.shuffled_actions),
                ("plan_latent_rollout_mse", probe.plan_rollout),
                ("plan_latent_copy_mse", probe.plan_copy),
            ):
                for step, value in enumerate(values, start=1):
                    writer.writerow(["probe", label, metric, step, f"{value:.6g}"])
            for metric in ("cost_spearman", "encoder_spearman"):
                writer.writerow(["probe", label, metric, "", f"{getattr(probe, metric):.4f}"])
            if probe.heldout_steps_closer is not None:
                row = ["probe", label, "heldout_steps_closer", "", probe.heldout_steps_closer]
                writer.writerow(row)
    reading = read(rows, probes, scene, config.cost)
    lines = render(reading)
    write_text(out / "verdict.txt", "\n".join(lines) + "\n")
    summary = {
        "config": asdict(config),
        "planning": {name: row["rate"] for name, row in rows.items()},
        "scene": asdict(scene),
        "probes": {
            label: {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in asdict(p).items()}
            for label, p in probes.items()
        },
        "reading": asdict(reading),
        "verdict": lines,
    }
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    _plot(rows, probes, config, out / "diagnose.png")
    return lines


def _plot(rows, probes: dict[str, Probes], config: DiagnoseConfig, path: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.2))
    bars, latent, action = figure.subplots(1, 3)
    names = list(rows)
    rates = [rows[n]["rate"] for n in names]
    # Wilson bounds can sit a hair past the rate at 0 or N successes: clip to zero
    errors = [[max(0.0, r - rows[n]["low"]) for n, r in zip(names, rates, strict=True)]]
    errors.append([max(0.0, rows[n]["high"] - r) for n, r in zip(names, rates, strict=True)])
    bars.barh(np.arange(len(names)), rates, xerr=errors, capsize=3, color="tab:blue")
    bars.set_yticks(np.arange(len(names)), names, fontsize=8)
    bars.invert_yaxis()
    bars.set_xlim(0, 1)
    bars.set_xlabel(f"success, {config.trials} trials [95 % Wilson]")
    bars.set_title(f"Task {config.task}: planner = dynamics + cost")
    for label, probe in probes.items():
        steps = np.arange(1, len(probe.latent_rollout) + 1)
        (line,) = latent.plot(steps, probe.latent_rollout, label=f"{label} rollout")
        latent.plot(steps, probe.latent_copy, "--", color=line.get_color(), label=f"{label} copy")
        latent.plot(steps, probe.plan_rollout, ":", color=line.get_color(), label="its CEM plans")
        (line,) = action.plot(steps, probe.true_actions, label=f"{label} true actions")
        action.plot(steps, probe.shuffled_actions, ":", color=line.get_color(), label="shuffled")
    latent.set(yscale="log", xlabel="step", ylabel="MSE to the encoder's mean of the true frame")
    latent.set_title("rollout vs copying z_t")
    latent.legend(fontsize=7)
    action.set(xlabel="step", ylabel="prediction MSE", title="true vs shuffled actions")
    action.legend(fontsize=7)
    figure.tight_layout()
    save_figure(figure, path, dpi=110)


def diagnose(runs: list[str], config: DiagnoseConfig, out: Path, device: str = "auto") -> list:
    """Every row and probe for the models in ``runs`` (none: the simulator rows and the
    scene check alone); returns the verdict lines."""
    config.validate()
    env_ids = {task_env_id(run, config.task, config.env_id) for run in runs}
    if len(env_ids) > 1:
        raise GapError(f"the runs were trained in different scenes: {', '.join(sorted(env_ids))}")
    config = replace(
        config, env_id=env_ids.pop() if runs else task_env_id(None, config.task, config.env_id)
    )
    torch_device = resolve_device(device)
    models, heldout = {}, {}
    for run in runs:
        model = load_model(run, torch_device)
        if not model.has_dynamics:
            raise GapError(f"{run}: model {model.name!r} has no latent dynamics to diagnose")
        label = Path(run).name
        if label in models:
            raise GapError(f"two runs are named {label!r}; give runs distinct folder names")
        models[label] = model
        heldout[label] = heldout_closeness(Path(run), model)
    rows = planning_rows(models, config, out / "planning", torch_device)
    probes, scene = probe_models(models, config, torch_device)
    scene = replace(scene, grid=scene_grid(models, config, torch_device))
    probes = {label: replace(probe, **heldout[label]) for label, probe in probes.items()}
    return write_outputs(rows, probes, scene, config, out)

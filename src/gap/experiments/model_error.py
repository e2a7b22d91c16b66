"""`gap model-error` (Experiment 1, paper §5.2, Fig. 5): where do the models' errors fall?

From each start state of a task, ``sequences`` uniformly random action sequences of length
``horizon`` run in the true simulator (restored between them) and through each model. Each
model's per-step image MSE (on [0, 1] images, against the true frames) is averaged over all
sequences, the best 100 and the best 10 by true final task cost. Means and standard errors
pool the sequences of a group over the ``starts`` start states. Models without an image
decoder (the inverse model) have no image prediction and are skipped.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gap.envs import make_task_env
from gap.errors import GapError
from gap.experiments.evaluate import task_env_id
from gap.files import atomic_open
from gap.models.base import images_to_tensor
from gap.models.registry import load_model
from gap.stats import standard_error
from gap.training.runtime import resolve_device
from gap.viz.files import save_figure


@dataclass(frozen=True)
class ModelErrorConfig:
    task: int = 1
    sequences: int = 1000
    horizon: int = 15
    starts: int = 1
    seed: int = 0
    groups: tuple[int, ...] = (0, 100, 10)  # 0 = all sequences, else the best k by true cost

    def validate(self) -> None:
        if self.sequences < max(self.groups):
            raise GapError(f"--sequences must be at least {max(self.groups)}")
        if self.horizon < 1 or self.starts < 1:
            raise GapError("--horizon and --starts must be at least 1")


def true_rollouts(env, snapshot, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True frames (N, H, 64, 64, 3) and final task costs (N,) of action sequences."""
    frames = np.empty((*actions.shape[:2], 64, 64, 3), np.uint8)
    costs = np.empty(actions.shape[0])
    for n, sequence in enumerate(actions):
        env.set_sim_state(snapshot)
        for h, action in enumerate(sequence):
            frames[n, h] = env.step(action)[0]["observation"]
        costs[n] = env.task_cost()
    env.set_sim_state(snapshot)
    return frames, costs


@torch.no_grad()
def prediction_errors(
    model, observation, actions: np.ndarray, true_frames: np.ndarray, device, chunk: int = 200
) -> np.ndarray:
    """Per-sequence, per-step image MSE (N, H) of a model's predictions from one state."""
    image = images_to_tensor(observation["observation"][None], device)
    goal = images_to_tensor(observation["desired_goal"][None], device)
    z0 = model.encode(image, goal, image).mean
    errors = np.empty(actions.shape[:2])
    for first in range(0, len(actions), chunk):
        block = torch.as_tensor(actions[first : first + chunk], dtype=torch.float32, device=device)
        count, horizon = block.shape[:2]
        latents = model.rollout(z0.expand(count, -1), block).reshape(count * horizon, -1)
        decoded = model.decode(latents)
        predicted = model.prediction_to_image(
            decoded, goal.expand_as(decoded), image.expand_as(decoded)
        ).float()
        truth = images_to_tensor(true_frames[first : first + count], device).reshape_as(predicted)
        mse = (predicted - truth).square().mean(dim=(1, 2, 3)).reshape(count, horizon)
        errors[first : first + count] = mse.cpu().numpy()
    return errors


def model_label(model_name: str, run: str | Path) -> str:
    """How a run's model is named in the table: "gap (blocks-gap)"."""
    return f"{model_name} ({Path(run).name})"


def run_experiment(runs: list[str], config: ModelErrorConfig, device: str = "auto"):
    """Per model and group: (per-step mean, per-step s.e., overall mean, overall s.e.)."""
    config.validate()
    torch_device = resolve_device(device)
    models = {}
    for run in runs:
        model = load_model(run, torch_device)
        if not model.has_decoder:
            print(f"model-error: skipping {run} ({model.name} has no image decoder)")
            continue
        models[model_label(model.name, run)] = model
    if not models:
        raise GapError("none of the given runs has a model with an image decoder")
    env_ids = {task_env_id(str(run), config.task, None) for run in runs}
    if len(env_ids) > 1:
        raise GapError(f"the runs were trained in different scenes: {', '.join(sorted(env_ids))}")
    env = make_task_env(config.task, env_ids.pop())  # the scene version the runs know
    rng = np.random.default_rng(config.seed)
    errors: dict[str, dict[int, list[np.ndarray]]] = {
        m: {g: [] for g in config.groups} for m in models
    }
    try:
        for _ in tqdm(range(config.starts), desc="model-error starts", unit="start"):
            observation, _ = env.reset(seed=int(rng.integers(2**31)))
            snapshot = env.get_sim_state()
            actions = rng.uniform(-1, 1, (config.sequences, config.horizon, 4))
            frames, costs = true_rollouts(env, snapshot, actions)
            order = np.argsort(costs)
            for name, model in models.items():
                per_sequence = prediction_errors(model, observation, actions, frames, torch_device)
                for group in config.groups:
                    chosen = order if group == 0 else order[:group]
                    errors[name][group].append(per_sequence[chosen])
    finally:
        env.close()
    return {
        name: {group: np.concatenate(values) for group, values in groups.items()}
        for name, groups in errors.items()
    }


def group_label(group: int) -> str:
    return "all" if group == 0 else f"best {group}"


def write_outputs(results, config: ModelErrorConfig, out: Path) -> None:
    """CSV (model, group, step, mean, s.e.; step 'all' is the mean over steps) and a PNG."""
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "model_error.csv") as file:
        writer = csv.writer(file)
        writer.writerow(["model", "group", "step", "sequences", "mse_mean", "mse_se"])
        for name, groups in results.items():
            for group, values in groups.items():
                rows = [("all", values.mean(axis=1))]
                rows += [(str(step), column) for step, column in enumerate(values.T, start=1)]
                for step, v in rows:
                    mean, error = f"{v.mean():.6f}", f"{standard_error(v):.6f}"
                    writer.writerow([name, group_label(group), step, len(v), mean, error])

    figure = Figure(figsize=(11, 4))
    bars, curves = figure.subplots(1, 2)
    width = 0.8 / len(results)
    for i, (name, groups) in enumerate(results.items()):
        means = [v.mean(axis=1).mean() for v in groups.values()]
        ses = [standard_error(v.mean(axis=1)) for v in groups.values()]
        positions = np.arange(len(groups)) + (i - (len(results) - 1) / 2) * width
        bars.bar(positions, means, width, yerr=ses, capsize=3, label=name)
        best = groups[min(g for g in groups if g > 0)]
        steps = np.arange(1, best.shape[1] + 1)
        errors = [standard_error(c) for c in best.T]
        curves.errorbar(steps, best.mean(axis=0), yerr=errors, label=name, capsize=2)
    bars.set_xticks(np.arange(len(config.groups)), [group_label(g) for g in config.groups])
    bars.set_ylabel("image MSE per step (mean over the horizon)")
    bars.set_title(f"Task {config.task}: prediction error by true-cost group")
    bars.legend(fontsize=8)
    curves.set(xlabel="prediction step", ylabel="image MSE")
    curves.set_title(f"best {min(g for g in config.groups if g > 0)} sequences, per step")
    figure.tight_layout()
    save_figure(figure, out / "model_error.png", dpi=120)

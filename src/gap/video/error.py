"""Per-step prediction error of trained video runs on held-out goal-reaching windows.

Experiment 3 of the paper (Fig. 8: per-step error with standard-error bands; Fig. 9: example
predictions). On every held-out window, ``samples`` learned-prior rollouts from the context
frames (a generator seeded with ``seed`` per run) are scored on each predicted frame in [0, 1]:

- ``mse``: mean squared error per pixel;
- ``psnr``: 10 log10(1 / mse), with mse floored at 1e-10 (identical frames score 100 dB);
- ``ssim``: ``skimage.metrics.structural_similarity`` over the three channels, Gaussian
  weights with sigma 1.5 and population covariances (Wang et al. 2004's settings).

CSV suffixes: ``_best`` is the sample with the lowest MSE over all predicted steps (the SVG
papers' "best of N samples"), ``_mean`` the average over the samples; per run and predicted
step (1 = the first after the context), the mean over windows and its standard error.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from skimage.metrics import structural_similarity
from tqdm import tqdm

from gap.errors import GapError
from gap.files import atomic_open
from gap.stats import standard_error
from gap.training.runtime import resolve_device
from gap.video.datasets import VideoSequences
from gap.video.train import load_model, to_tensors
from gap.viz.files import save_figure

METRICS = ("mse", "psnr", "ssim")
SUMMARIES = ("best", "mean")
CSV_NAME = "video_error.csv"
PLOT_NAME = "video_error.png"
GRID_NAME = "video_predictions.png"
SSIM_OPTIONS = {
    "data_range": 1.0,
    "channel_axis": -1,
    "gaussian_weights": True,
    "sigma": 1.5,
    "use_sample_covariance": False,
}


@dataclass(frozen=True)
class RunErrors:
    """One run's per-window, per-step errors and its example prediction."""

    run: str
    variant: str
    values: dict[str, np.ndarray]  # "mse_best", ... -> (windows, predicted steps)
    example: np.ndarray  # (T, 64, 64, 3) in [0, 1]: the best sample on the first window


@dataclass(frozen=True)
class ErrorReport:
    runs: list[RunErrors]
    csv: Path
    plot: Path
    grid: Path


def frame_metrics(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """MSE, PSNR and SSIM of frames (..., 64, 64, 3) in [0, 1] (``truth`` broadcasts to
    ``predicted``): shape (..., 3)."""
    truth = np.broadcast_to(truth, predicted.shape)
    mse = np.square(predicted - truth).mean(axis=(-3, -2, -1))
    psnr = 10.0 * np.log10(1.0 / np.maximum(mse, 1e-10))
    frame = predicted.shape[-3:]
    pairs = zip(predicted.reshape(-1, *frame), truth.reshape(-1, *frame), strict=True)
    ssim = np.array([structural_similarity(p, t, **SSIM_OPTIONS) for p, t in pairs])
    ssim = ssim.reshape(mse.shape)
    return np.stack([mse, psnr, ssim], axis=-1)


def run_errors(
    run_dir: str | Path,
    test: VideoSequences,
    samples: int,
    seed: int,
    device: torch.device,
    progress: bool = False,
) -> RunErrors:
    """Score ``samples`` prior rollouts of one run on every held-out window."""
    stored, model = load_model(run_dir, device)
    svg = stored["config"].svg
    if (test.frames.shape[1], test.actions.shape[2]) != (svg.length, svg.action_dim):
        raise GapError(
            f"{run_dir} predicts windows of {svg.length} frames with {svg.action_dim}-dimensional"
            f" actions; the held-out windows have {test.frames.shape[1]} and"
            f" {test.actions.shape[2]}"
        )
    generator = torch.Generator(device=device).manual_seed(seed)
    per_window, example = [], None
    starts = range(0, len(test), svg.batch_size)
    for start in tqdm(starts, desc=str(run_dir), disable=not progress, leave=False):
        indices = np.arange(start, min(start + svg.batch_size, len(test)))
        frames, actions = to_tensors(test, indices, device)
        rollouts = [model.predict(frames, actions, generator) for _ in range(samples)]
        # samples on axis 1: (B, S, T, H, W, 3)
        predicted = torch.stack(rollouts, 1).permute(0, 1, 2, 4, 5, 3).float().cpu().numpy()
        truth = frames.permute(0, 1, 3, 4, 2).cpu().numpy()[:, None]
        scores = frame_metrics(predicted[:, :, svg.context :], truth[:, :, svg.context :])
        best = scores[..., 0].mean(axis=2).argmin(axis=1)  # (B,): lowest MSE over the steps
        if example is None:
            example = predicted[0, best[0]]
        per_window.append((scores[np.arange(len(best)), best], scores.mean(axis=1)))
    stacked = [np.concatenate(parts) for parts in zip(*per_window, strict=True)]  # best, mean
    values = {
        f"{metric}_{summary}": part[..., m]  # (N, steps)
        for summary, part in zip(SUMMARIES, stacked, strict=True)
        for m, metric in enumerate(METRICS)
    }
    return RunErrors(str(run_dir), svg.variant, values, example)


def write_csv(results: Sequence[RunErrors], path: Path) -> Path:
    """Rows (run, variant, step, metric, mean, se) over every run, step and metric."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as file:
        writer = csv.writer(file)
        writer.writerow(["run", "variant", "step", "metric", "mean", "se"])
        for result in results:
            for name, values in result.values.items():
                for step, column in enumerate(values.T, start=1):
                    mean, se = f"{column.mean():.6g}", f"{standard_error(column):.6g}"
                    writer.writerow([result.run, result.variant, step, name, mean, se])
    return path


def plot_per_step(results: Sequence[RunErrors], path: Path, samples: int) -> Path:
    """Fig. 8: per-step MSE (best of ``samples``) with standard-error bands, a line per run."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6, 4))
    axes = figure.subplots()
    for result in results:
        values = result.values["mse_best"]
        steps = np.arange(1, values.shape[1] + 1)
        mean = values.mean(axis=0)
        se = np.array([standard_error(column) for column in values.T])
        (line,) = axes.plot(
            steps, mean, marker="o", label=f"{result.variant} ({Path(result.run).name})"
        )
        axes.fill_between(steps, mean - se, mean + se, color=line.get_color(), alpha=0.25)
    axes.set(xticks=steps, xlabel="predicted step", ylabel="MSE per pixel")
    axes.set_title(f"held-out prediction error (best of {samples} samples by MSE, ± s.e.)")
    axes.legend(fontsize=8)
    figure.tight_layout()
    return save_figure(figure, path, dpi=120)


def plot_grid(results: Sequence[RunErrors], test: VideoSequences, context: int, path: Path) -> Path:
    """Fig. 9: the first held-out window (top row), then each run's best sample of it."""
    from matplotlib.figure import Figure

    rows = [("ground truth", test.frames[0] / 255.0)]
    for result in results:  # the variant, and the run's folder name where it says more
        name = Path(result.run).name
        label = result.variant if name == result.variant else f"{result.variant}\n{name}"
        rows.append((label, result.example))
    length = len(rows[0][1])
    figure = Figure(figsize=(1.1 * length + 1, 1.2 * len(rows)))
    axes = figure.subplots(len(rows), length, squeeze=False)
    for r, (label, frames) in enumerate(rows):
        for t in range(length):
            axes[r, t].imshow(np.clip(frames[t], 0.0, 1.0))
            axes[r, t].set(xticks=[], yticks=[])
            if r == 0:
                axes[r, t].set_title(
                    "context" if t < context else f"+{t - context + 1}", fontsize=8
                )
        axes[r, 0].set_ylabel(label, fontsize=8)
    figure.tight_layout()
    return save_figure(figure, path, dpi=100)


def per_step_errors(
    runs: Sequence[str | Path],
    test: VideoSequences,
    out: str | Path,
    *,
    samples: int = 10,
    seed: int = 0,
    device: str = "auto",
    progress: bool = False,
) -> ErrorReport:
    """Score every run on the held-out windows and write the CSV, the Fig. 8 plot and the
    Fig. 9 grid into ``out``."""
    if not runs:
        raise GapError("no runs to score")
    if samples < 1:
        raise GapError(f"samples must be at least 1, got {samples}")
    if len(test) == 0:
        raise GapError("there are no held-out windows to score")
    resolved = resolve_device(device)
    results = [run_errors(run, test, samples, seed, resolved, progress) for run in runs]
    out = Path(out)
    context = test.frames.shape[1] - results[0].values["mse_best"].shape[1]
    return ErrorReport(
        runs=results,
        csv=write_csv(results, out / CSV_NAME),
        plot=plot_per_step(results, out / PLOT_NAME, samples),
        grid=plot_grid(results, test, context, out / GRID_NAME),
    )

"""RIG's learning curve: the periodic evaluations of ``eval.jsonl`` against SAC steps."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure  # draws without a backend, so none is set here

from gap.rig.callbacks import read_eval_log
from gap.viz.files import save_figure

CURVE = "learning_curve.png"


def plot_learning_curve(run: Path) -> Path | None:
    """``RUN/learning_curve.png``: each task's success and the training episodes' final
    latent distance against environment steps; None before the first evaluation."""
    history = read_eval_log(run)
    if not history:
        return None
    steps = [row["step"] for row in history]
    figure = Figure(figsize=(7.5, 2.8))
    success, distance = figure.subplots(1, 2)
    for task in sorted(key for key in history[0] if key.startswith("task")):
        success.plot(steps, [100 * row[task] for row in history], marker=".", label=task)
    success.set(xlabel="SAC environment steps", ylabel="success (%)", ylim=(0, 100))
    success.legend(fontsize=7)
    finite = [(s, row["latent_distance"]) for s, row in zip(steps, history, strict=True)]
    finite = [(s, d) for s, d in finite if d != float("inf")]
    if finite:
        distance.plot(*zip(*finite, strict=True), marker=".", color="tab:red")
    distance.set(xlabel="SAC environment steps", ylabel="final latent distance")
    figure.tight_layout()
    return save_figure(figure, run / CURVE, dpi=120)

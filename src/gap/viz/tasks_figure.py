"""`gap show`: one picture of Tasks 1-4: start image, goal image and random-policy frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gap.envs import make_task_env
from gap.viz.files import save_figure

RANDOM_FRAME_STEPS = (5, 10, 20, 30)
TASK_TITLES = {
    1: "Task 1: push one block",
    2: "Task 2: push two blocks",
    3: "Task 3: close the door",
    4: "Task 4: open the door",
}


def task_frames(task: int, seed: int) -> list[tuple[str, np.ndarray]]:
    """(label, image) pairs: start, goal, then frames of one random-action episode."""
    env = make_task_env(task)
    try:
        observation, _ = env.reset(seed=seed)
        frames = [("start", observation["observation"]), ("goal", observation["desired_goal"])]
        rng = np.random.default_rng(seed)
        for step in range(1, max(RANDOM_FRAME_STEPS) + 1):
            observation, *_ = env.step(rng.uniform(-1, 1, 4))
            if step in RANDOM_FRAME_STEPS:
                frames.append((f"random t={step}", observation["observation"]))
    finally:
        env.close()
    return frames


def draw_tasks(out: str | Path, seed: int = 0, scale: int = 4) -> Path:
    """Write the task picture (each 64x64 frame upscaled ``scale`` times, nearest)."""
    from matplotlib.figure import Figure

    rows = {task: task_frames(task, seed) for task in TASK_TITLES}
    columns = len(next(iter(rows.values())))
    inches = 64 * scale / 100
    figure = Figure(figsize=(columns * inches, len(rows) * (inches + 0.35)))
    axes = figure.subplots(len(rows), columns, squeeze=False)
    for row, (task, frames) in enumerate(rows.items()):
        for column, (label, image) in enumerate(frames):
            axis = axes[row, column]
            axis.imshow(np.kron(image, np.ones((scale, scale, 1), np.uint8)))
            axis.set(xticks=[], yticks=[])
            axis.set_title(label, fontsize=9)
        axes[row, 0].set_ylabel(TASK_TITLES[task], fontsize=9)
    figure.tight_layout()
    return save_figure(figure, out, dpi=100)

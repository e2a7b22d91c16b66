"""One row per trained run for the ladder of docs/departures.md: its held-out image MSE
and shuffled-action gap (from `gap train`'s last evaluation), the rollout / copy ratio from
the task starts at step 15 (`gap diagnose`'s probe: the rollout's latent error against the
error of copying z_t, 200 random sequences from 2 starts of each task), and its success on
each task from `gap eval` (RUN/eval/taskN). Probes are cached in RUN/ladder/taskN.json.

    MUJOCO_GL=egl .venv/bin/python scripts/ladder.py --runs RUN [RUN ...] [--out table.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from gap.env_ids import TASK_ENV, scene_of
from gap.errors import GapError
from gap.experiments.diagnose import DiagnoseConfig, probe_models
from gap.files import write_text
from gap.models.registry import load_model
from gap.runs import read_json
from gap.training.runtime import resolve_device

PROBE = DiagnoseConfig(samples=300, sequences=200, starts=2, cost="latent-ramp")


def probe(run: Path, task: int, env_id: str, device) -> dict[str, float]:
    """The step-15 rollout / copy ratio and the shuffled-action gap from ``task``'s starts."""
    cached = run / "ladder" / f"task{task}.json"
    if cached.is_file():
        return read_json(cached)
    config = replace(PROBE, task=task, env_id=env_id)
    probes, _ = probe_models({"model": load_model(run, device)}, config, device)
    found = probes["model"]
    true, shuffled = found.true_actions.mean(), found.shuffled_actions.mean()
    result = {
        "rollout_copy": float(found.latent_rollout[-1] / found.latent_copy[-1]),
        "shuffled_gap": float((shuffled - true) / true),
    }
    write_text(cached, json.dumps(result, indent=2))
    return result


def row(run: Path, device) -> str:
    stored = read_json(run / "config.json")
    config, env_id = stored["config"], stored["data"]["env_id"]
    metrics = read_json(run / "metrics.json")
    cells = [
        run.name,
        config["model"],
        config["preset"],
        env_id,
        f"{metrics['heldout/image_mse']:.4f}",
        f"{metrics['heldout/shuffled_actions_gap']:+.0%}",
    ]
    scene = scene_of(env_id)
    for task in (task for task, name in TASK_ENV.items() if name == scene):
        found = probe(run, task, env_id, device)
        summary = run / "eval" / f"task{task}" / "summary.json"
        rate = f"{read_json(summary)['rate']:.0%}" if summary.is_file() else "-"
        cells += [f"{found['rollout_copy']:.2f}", f"{found['shuffled_gap']:+.0%}", rate]
    return "| " + " | ".join(cells) + " |"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+", required=True, help="run directories")
    parser.add_argument("--out", help="also write the table to this Markdown file")
    args = parser.parse_args()
    device = resolve_device("cpu")
    header = (
        "| run | model | preset | env | held-out image MSE | shuffled gap (held-out) |"
        " first task: rollout / copy | its shuffled gap | success |"
        " second task: rollout / copy | its shuffled gap | success |"
    )
    lines = [header, "|" + "---|" * 12]
    try:
        for run in args.runs:
            lines.append(row(Path(run), device))
            print(lines[-1], flush=True)
    except GapError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.out:
        write_text(Path(args.out), "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

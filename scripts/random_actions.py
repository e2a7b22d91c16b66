"""Success of uniformly random actions on Tasks 1-4, the floor every planner's rate stands
on: 30 steps of U[-1, 1]^4 from the trial seeds `gap eval --seed 0` plays, in each scene
version given (the door tasks' rate under the authors' test in brackets).

    MUJOCO_GL=egl .venv/bin/python scripts/random_actions.py --trials 200 \
        --env gap/Blocks-v1 gap/Door-v3
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from gap.env_ids import scene_of
from gap.envs import make_task_env
from gap.planning.cem import make_generator
from gap.planning.episodes import MPCConfig, run_episodes, trial_seed
from gap.reproduction.presets import SCENE_TASKS
from gap.stats import wilson_interval

EPISODE = MPCConfig(replan_every=30, episode_steps=30)


class RandomPlanner:
    """A planner whose every plan is uniformly random actions (run_episodes' interface)."""

    def plan(self, envs, observations, starts, generator, history=None):
        actions = torch.rand(len(envs), EPISODE.episode_steps, 4, generator=generator) * 2 - 1
        return actions.numpy(), None

    def predict_images(self, observation, start, actions, history) -> list:
        return []


def rates(task: int, env_id: str, trials: int, batch: int = 50) -> str:
    """The task's random-action success over ``trials`` trial seeds, with its interval."""
    envs = [make_task_env(task, env_id) for _ in range(min(batch, trials))]
    generator = make_generator(task)
    records = []
    try:
        for first in range(0, trials, len(envs)):
            seeds = [trial_seed(0, i) for i in range(first, min(first + len(envs), trials))]
            episodes = run_episodes(envs[: len(seeds)], RandomPlanner(), seeds, EPISODE, generator)
            records += episodes
    finally:
        for env in envs:
            env.close()
    hits = sum(record.success for record in records)
    low, high = wilson_interval(hits, len(records))
    text = f"{hits}/{len(records)} = {hits / len(records):.1%} [{low:.1%}, {high:.1%}]"
    authors = [record.successes["success_authors"] for record in records if record.successes]
    return text + (f" ({np.mean(authors):.1%} by the authors' test)" if authors else "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", nargs="+", required=True, help="scene versions to play")
    parser.add_argument("--trials", type=int, default=200)
    args = parser.parse_args()
    for env_id in args.env:
        scene = scene_of(env_id)
        if scene is None:
            print(f"error: {env_id} is not a scene version of gap", file=sys.stderr)
            return 2
        for task in SCENE_TASKS[scene]:
            print(f"| {env_id} | Task {task} | {rates(task, env_id, args.trials)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Split the ladder's step from the old scene versions to the new into its two differences:
a planner plays the authors' goal images with their action repeat (Door-v3, Blocks-v1) and
the same scene with the old version's goal images (Door-v2's hand against the panel where
the push ends; Blocks-v0's hand at its start, which is Blocks-v2), on the same trial seeds.
The old version to the second is the action repeat; the second to the first is the goal
image alone (data collection's reset is the same in both, so a run trained on either's data
plays both).

The planner is a run's latent MPC with the ladder's protocol (`gap eval --trials 100 --cost
latent-ramp --replan-every 3`), or with ``--pixel`` the true simulator scored by the pixel
distance to the goal image (`gap diagnose`'s "sim + pixel" row: CEM 300 x 10 x 3, replanning
after 15).

    MUJOCO_GL=egl .venv/bin/python scripts/goal_image_split.py --runs RUN [RUN ...]
    MUJOCO_GL=egl .venv/bin/python scripts/goal_image_split.py --pixel --tasks 1 2 --trials 20
"""

from __future__ import annotations

import argparse
import sys
from functools import partial

from gap.envs import BlocksV1Env, BlocksV2Env, DoorV2Env, DoorV3Env
from gap.errors import GapError
from gap.experiments.evaluate import EvalConfig, batch_seeds, build_planner, run_env_id
from gap.planning.cem import CEMConfig, make_generator
from gap.planning.episodes import MPCConfig, run_episodes
from gap.planning.oracle import SimulatorPlanner, pixel_frame_cost
from gap.stats import wilson_interval


class DoorV3PanelGoal(DoorV3Env):
    """Door-v3 with Door-v2's goal image."""

    _reset_layout = DoorV2Env._reset_layout
    _pose_goal = DoorV2Env._pose_goal


SCENES = {
    "door": {"Door-v3": DoorV3Env, "Door-v3, Door-v2's goal image": DoorV3PanelGoal},
    "blocks": {
        "Blocks-v1": BlocksV1Env,
        "Blocks-v2 (Blocks-v1 with Blocks-v0's goal images)": BlocksV2Env,
    },
}
SCENE_TASKS = {"blocks": (1, 2), "door": (3, 4)}


def success(planner, env_class, task: int, trials: int, mpc: MPCConfig, batch: int) -> str:
    """The planner's success on ``task`` in ``env_class``, with its Wilson interval."""
    generator = make_generator(0)
    batches = batch_seeds(EvalConfig(task=task, trials=trials, batch=batch))
    envs = [env_class(task=task) for _ in batches[0]]
    records = []
    try:
        for seeds in batches:
            records += run_episodes(envs[: len(seeds)], planner, seeds, mpc, generator)
    finally:
        for env in envs:
            env.close()
    hits = sum(record.success for record in records)
    low, high = wilson_interval(hits, len(records))
    return f"{hits}/{len(records)} [{low:.0%}, {high:.0%}]"


def latent_planner(run: str):
    """The run's latent MPC with the ladder's cost."""
    return build_planner(run, False, "cpu", CEMConfig(), cost="latent-ramp")[0]


def rows(name: str, make_planner, tasks, scenes, trials: int, mpc: MPCConfig, batch: int):
    """One table row per scene variant: the planner's success on each task."""
    for scene in scenes:
        cells = []
        for task in tasks:
            planner = make_planner()
            try:
                cells.append(success(planner, scene[1], task, trials, mpc, batch))
            finally:
                getattr(planner, "close", lambda: None)()
        print(f"| {name} | {scene[0]} | {' | '.join(cells)} |", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+", default=[], help="runs trained on a new version")
    parser.add_argument("--pixel", action="store_true", help="the true simulator + pixel cost")
    parser.add_argument("--tasks", nargs="+", type=int, choices=(1, 2, 3, 4), default=[3, 4])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2, help="simulator processes (--pixel)")
    parser.add_argument("--variant-only", action="store_true", help="skip the new version")
    args = parser.parse_args()
    scene = "blocks" if args.tasks[0] in SCENE_TASKS["blocks"] else "door"
    if any(task not in SCENE_TASKS[scene] for task in args.tasks):
        print("error: --tasks must be of one scene: 1 2 or 3 4", file=sys.stderr)
        return 2
    scenes = list(SCENES[scene].items())[1 if args.variant_only else 0 :]
    versions = sorted({env.env_id for env in SCENES[scene].values()})
    try:
        for run in args.runs:
            if run_env_id(run, args.tasks[0]) not in versions:
                raise GapError(f"{run} was not trained on {' or '.join(versions)} data")
    except GapError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.pixel:
        pixel = partial(SimulatorPlanner, CEMConfig(samples=300), pixel_frame_cost, args.workers)
        rows("sim + pixel", pixel, args.tasks, scenes, args.trials, MPCConfig(), 10)
    for run in args.runs:
        latent = partial(latent_planner, run)
        rows(run, latent, args.tasks, scenes, args.trials, MPCConfig(replan_every=3), 50)
    return 0


if __name__ == "__main__":
    sys.exit(main())

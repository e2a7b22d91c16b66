"""Split the ladder's step from Door-v2 to Door-v3 into its two differences: a Door-v3 run
planned in Door-v3 itself and in Door-v3 with Door-v2's goal image (the hand against the
panel where the push ends), on the trial seeds and the protocol of the ladder's `gap eval
--trials 100 --cost latent-ramp --replan-every 3`. Door-v2 to the second is the action
repeat (data and play); the second to Door-v3 is the goal image alone.

    MUJOCO_GL=egl .venv/bin/python scripts/goal_image_split.py --runs RUN [RUN ...]
"""

from __future__ import annotations

import argparse
import sys

from gap.envs import DoorV2Env, DoorV3Env
from gap.errors import GapError
from gap.experiments.evaluate import build_planner, run_env_id
from gap.planning.cem import CEMConfig, make_generator
from gap.planning.episodes import MPCConfig, run_episodes, trial_seed
from gap.stats import wilson_interval

PROTOCOL = MPCConfig(replan_every=3)
SCENES = {
    "Door-v3": lambda task: DoorV3Env(task=task),
    "Door-v3, Door-v2's goal image": lambda task: DoorV2Env(task=task, action_repeat=2),
}


def success(run: str, task: int, make_env, trials: int, batch: int = 50) -> str:
    """The run's latent-MPC success on ``task`` in the environments ``make_env`` builds."""
    planner, _ = build_planner(run, False, "cpu", CEMConfig(), cost="latent-ramp")
    generator = make_generator(0)
    envs = [make_env(task) for _ in range(min(batch, trials))]
    records = []
    try:
        for first in range(0, trials, len(envs)):
            seeds = [trial_seed(0, i) for i in range(first, min(first + len(envs), trials))]
            records += run_episodes(envs[: len(seeds)], planner, seeds, PROTOCOL, generator)
    finally:
        for env in envs:
            env.close()
    hits = sum(record.success for record in records)
    low, high = wilson_interval(hits, len(records))
    return f"{hits}/{len(records)} [{low:.0%}, {high:.0%}]"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+", required=True, help="runs trained on Door-v3")
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--scenes", nargs="+", choices=list(SCENES), default=list(SCENES))
    args = parser.parse_args()
    try:
        for run in args.runs:
            if run_env_id(run, 3) != DoorV3Env.env_id:
                raise GapError(f"{run} was not trained on {DoorV3Env.env_id} data")
    except GapError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for run in args.runs:
        for scene in args.scenes:
            cells = [success(run, task, SCENES[scene], args.trials) for task in (3, 4)]
            print(f"| {run} | {scene} | {' | '.join(cells)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How much of a door task's pixel cost is the arm: the squared pixel distance to the goal
image of the start frame, of the frame with only the hand moved to the goal image's hand
position, and of the frame with only the door turned to the goal angle (the arm where it
starts), averaged over the first trials' starts of Task 3 or 4 (docs/models.md).

    MUJOCO_GL=egl .venv/bin/python scripts/door_goal_cost.py --task 3 --trials 10
"""

from __future__ import annotations

import argparse
from functools import partial

import mujoco
import numpy as np

import gap.envs  # noqa: F401  (registers the environments)
from gap.envs import make_task_env


def pixel_cost(image: np.ndarray, goal: np.ndarray) -> float:
    """The paper's C on [0, 1] images: the summed squared pixel difference."""
    return float(np.square((image.astype(np.float32) - goal.astype(np.float32)) / 255).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", type=int, choices=(3, 4), default=3)
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args()
    env = make_task_env(args.task)
    costs = []
    for seed in range(args.trials):
        observation, _ = env.reset(seed=seed)
        goal, start = observation["desired_goal"], env.get_sim_state()
        blocks, angle = env.block_pos, env.door_angle
        env._drive_hand(env._goal["goal_hand"], partial(env._hold, angle, blocks))
        hand_only = pixel_cost(env.render(), goal)
        env.set_sim_state(start)
        env._set_door_angle(float(env._goal["goal_angle"]))
        mujoco.mj_forward(env.model, env.data)
        door_only = pixel_cost(env.render(), goal)
        env.set_sim_state(start)
        costs.append((pixel_cost(observation["observation"], goal), hand_only, door_only))
    start_cost, hand_only, door_only = np.mean(costs, axis=0)
    print(f"Task {args.task}, {args.trials} starts: pixel distance to the goal image")
    print(f"  start frame                      {start_cost:7.1f}")
    print(f"  hand at the goal's, door as is   {hand_only:7.1f}")
    print(f"  door at the goal angle, arm as is {door_only:6.1f}")
    env.close()


if __name__ == "__main__":
    main()

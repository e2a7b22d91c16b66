"""The block-pushing scene: three blocks on a table, Tasks 1 and 2 and the data reset."""

from __future__ import annotations

import numpy as np

from gap.envs.sawyer_env import SETTLE_STEPS, SawyerGoalEnv
from gap.envs.scene import BLOCK_CENTRE, BLOCK_NAMES, BLOCK_SLIDE_RANGE

# Task layouts as block offsets from BLOCK_CENTRE (rows: pink, green, blue), SPEC §4.
TASK1_LAYOUT = np.array([[-0.15, 0.0], [0.0, 0.0], [0.15, 0.0]])
TASK2_LAYOUT = np.array([[0.0, 0.0], [0.2, -0.2], [0.0, 0.15]])
TASK2_TARGETS = np.array([0, 2])
TASK2_MOVES = np.array([[0.15, 0.0], [0.0, 0.15]])
PUSH_DISTANCE = 0.15
SUCCESS_THRESHOLD = {None: 0.1, 1: 0.08, 2: 0.1}  # Task 1: the appendix's 0.08
# Where the authors' task goal images pose the hand (block_env.py `_reset_hand(goal=True)`):
# Task 1 at y 0.75 and x -0.2, 0 or 0.2 by the target block, Task 2 at (0.1, 0.9).
AUTHORS_TASK1_GOAL_HAND_X = (-0.2, 0.0, 0.2)
AUTHORS_TASK1_GOAL_HAND_Y = 0.75
AUTHORS_TASK2_GOAL_HAND = (0.1, 0.9)


class BlocksEnv(SawyerGoalEnv):
    """Push blocks to the positions shown in a goal image.

    ``task=None``: random layout (offsets U[-.2, .2]^2, settled 100 steps), a random target
    block and a goal offset U[-.3, .3]^2, as for data collection. ``task=1``: blocks in a row,
    push one random block +0.15 in y; success within 0.08. ``task=2``: push pink +0.15 in x
    and blue +0.15 in y; success when both are within 0.1.

    The hand (mocap) moves by action/10 per step inside x in [-.2, .2], y in [.4, .8]; its z
    range [.05, .10] puts the fingertips between the tabletop and 5 cm above it (the
    Meta-World hand sits about 5 cm above its fingertips). It starts at (0, .42, .05), in
    front of the blocks, so that no layout starts inside the hand.
    """

    scene = "blocks"
    env_id = "gap/Blocks-v0"
    action_scale = 1.0 / 10.0
    hand_low = np.array([-0.2, 0.4, 0.05])
    hand_high = np.array([0.2, 0.8, 0.10])
    hand_start = np.array([0.0, 0.42, 0.05])
    tasks = (None, 1, 2)

    def _reset_layout(self) -> None:
        rng = self.np_random
        centre = np.asarray(BLOCK_CENTRE)
        if self.task is None:
            self.set_block_pos(centre + rng.uniform(-0.2, 0.2, size=(3, 2)))
            self._settle(SETTLE_STEPS)
            targets = np.array([rng.integers(3)])
            goals = centre + rng.uniform(-BLOCK_SLIDE_RANGE, BLOCK_SLIDE_RANGE, size=(1, 2))
        elif self.task == 1:
            self.set_block_pos(centre + TASK1_LAYOUT)
            targets = np.array([rng.integers(3)])
            goals = centre + TASK1_LAYOUT[targets] + np.array([0.0, PUSH_DISTANCE])
        else:
            self.set_block_pos(centre + TASK2_LAYOUT)
            targets = TASK2_TARGETS.copy()
            goals = centre + TASK2_LAYOUT[targets] + TASK2_MOVES
        self._goal = {"target_blocks": targets, "goal_pos": goals}

    def _pose_goal(self) -> None:
        self.set_block_pos(self._goal_blocks())

    def _goal_blocks(self) -> np.ndarray:
        blocks = self.block_pos
        blocks[self._goal["target_blocks"]] = self._goal["goal_pos"]
        return blocks

    def _target_distances(self) -> np.ndarray:
        gaps = self.block_pos[self._goal["target_blocks"]] - self._goal["goal_pos"]
        return np.linalg.norm(gaps, axis=1)

    def _distances(self) -> dict[str, float]:
        """The farthest target block's distance (success); with two targets, each one's."""
        each = self._target_distances()
        distances = {"block_distance": float(each.max())}
        if len(each) > 1:
            for block, distance in zip(self._goal["target_blocks"], each, strict=True):
                distances[f"{BLOCK_NAMES[block]}_distance"] = float(distance)
        return distances

    def task_cost(self) -> float:
        return float(self._target_distances().sum())

    def _success(self, distances: dict[str, float]) -> bool:
        return distances["block_distance"] < SUCCESS_THRESHOLD[self.task]


class BlocksV2Env(BlocksEnv):
    """``gap/Blocks-v2``, the current block scene: `BlocksEnv` with the authors' action repeat
    (each action applied twice) and Blocks-v0's goal images, the hand at its start. Its data
    is Blocks-v1's; only the task goal images differ (docs/envs.md: the authors' hand pose
    fails the pixel-cost scene check, 13/20 and 2/20, where the hand at its start plans
    20/20 and 20/20).
    """

    env_id = "gap/Blocks-v2"
    action_repeat = 2


class BlocksV1Env(BlocksEnv):
    """``gap/Blocks-v1``: the block tasks of `BlocksEnv` with the authors' action repeat and
    task goal images. Each action is applied twice, and the goal images of Tasks 1 and 2
    show the hand where the authors' do (`AUTHORS_TASK1_GOAL_HAND_X`, ...), driven there
    with contacts off; the data reset's goal image keeps the hand at its start (docs/envs.md).
    """

    env_id = "gap/Blocks-v1"
    action_repeat = 2

    def _reset_layout(self) -> None:
        super()._reset_layout()
        if self.task == 1:
            target = int(self._goal["target_blocks"][0])
            hand = (AUTHORS_TASK1_GOAL_HAND_X[target], AUTHORS_TASK1_GOAL_HAND_Y)
            self._goal["goal_hand"] = np.array(hand)
        elif self.task == 2:
            self._goal["goal_hand"] = np.array(AUTHORS_TASK2_GOAL_HAND)

    def _pose_goal(self) -> None:
        blocks = self._goal_blocks()
        self.set_block_pos(blocks)
        if "goal_hand" in self._goal:
            self._drive_hand(self._goal["goal_hand"], lambda: self.set_block_pos(blocks))

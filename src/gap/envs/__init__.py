"""Gymnasium environments of the four Sawyer tabletop tasks; registered on import.

``gap/Blocks-v0`` (``task`` None, 1 or 2) and ``gap/Door-v1`` (``task`` None, 3 or 4).
"""

from __future__ import annotations

import gymnasium as gym

from gap.env_ids import ENV_IDS, TASK_ENV
from gap.envs.blocks import BlocksEnv
from gap.envs.door import DoorEnv
from gap.envs.sawyer_env import SawyerGoalEnv, SimState

if ENV_IDS["blocks"] not in gym.registry:
    gym.register(ENV_IDS["blocks"], entry_point=BlocksEnv, disable_env_checker=True)
    gym.register(ENV_IDS["door"], entry_point=DoorEnv, disable_env_checker=True)


def make_task_env(task: int) -> SawyerGoalEnv:
    """The unwrapped environment of Task 1-4."""
    if task not in TASK_ENV:
        raise ValueError(f"unknown task {task!r}; tasks are 1, 2 (blocks) and 3, 4 (door)")
    return gym.make(ENV_IDS[TASK_ENV[task]], task=task).unwrapped


__all__ = [
    "BlocksEnv",
    "DoorEnv",
    "ENV_IDS",
    "TASK_ENV",
    "SawyerGoalEnv",
    "SimState",
    "make_task_env",
]

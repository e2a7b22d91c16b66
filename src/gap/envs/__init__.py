"""Gymnasium environments of the four Sawyer tabletop tasks; registered on import.

``gap/Blocks-v2`` (``task`` None, 1 or 2) and ``gap/Door-v3`` (``task`` None, 3 or 4) are
the current scenes, with the authors' action repeat 2 (and, on the door, their goal image);
``gap/Blocks-v1`` (the authors' block goal images), ``gap/Blocks-v0``, ``gap/Door-v2`` and
``gap/Door-v1`` (one physics step per action) are kept for their datasets and runs.
"""

from __future__ import annotations

import gymnasium as gym

from gap.env_ids import ENV_IDS, SCENE_VERSIONS, TASK_ENV
from gap.envs.blocks import BlocksEnv, BlocksV1Env, BlocksV2Env
from gap.envs.door import DoorEnv, DoorV2Env, DoorV3Env
from gap.envs.sawyer_env import SawyerGoalEnv

ENV_CLASSES: dict[str, type[SawyerGoalEnv]] = {
    env.env_id: env for env in (BlocksEnv, BlocksV1Env, BlocksV2Env, DoorEnv, DoorV2Env, DoorV3Env)
}
for _env_id, _env_class in ENV_CLASSES.items():
    if _env_id not in gym.registry:
        gym.register(_env_id, entry_point=_env_class, disable_env_checker=True)


def make_task_env(task: int, env_id: str | None = None) -> SawyerGoalEnv:
    """The unwrapped environment of Task 1-4, in the scene version ``env_id`` (None: the
    current one of the task's scene)."""
    if task not in TASK_ENV:
        raise ValueError(f"unknown task {task!r}; tasks are 1, 2 (blocks) and 3, 4 (door)")
    scene = TASK_ENV[task]
    env_id = ENV_IDS[scene] if env_id is None else env_id
    if env_id not in SCENE_VERSIONS[scene]:
        raise ValueError(
            f"task {task} is played in {' or '.join(SCENE_VERSIONS[scene])}, not {env_id}"
        )
    return gym.make(env_id, task=task).unwrapped

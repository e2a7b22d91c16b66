"""The door scene: a hinged door behind the table with the three blocks as distractors."""

from __future__ import annotations

import numpy as np

from gap.envs.sawyer_env import SETTLE_STEPS, SawyerGoalEnv
from gap.envs.scene import BLOCK_CENTRE

SUCCESS_ANGLE = np.pi / 6


class DoorEnv(SawyerGoalEnv):
    """Swing a door to the angle shown in a goal image (0 closed, -pi/2 fully open).

    ``task=None``: goal angle U[-pi/2, 0], start -pi/3 (data collection). ``task=3`` (close):
    goal 0, start U[-pi/2, -pi/3]. ``task=4`` (open): goal -pi/2, start U[-pi/3, 0].
    Success: within pi/6 of the goal angle. The blocks start at offsets x U[-.2, .2],
    y U[-.2, 0] and are settled 100 steps. The hand moves by action/20 per step with its
    height fixed (fingertips at the tabletop), x in [-.3, .3], y in [.4, 1.0]; the door
    opens away from the arm, so closing it means reaching round behind its free end.
    """

    scene = "door"
    action_scale = 1.0 / 20.0
    hand_low = np.array([-0.3, 0.4, 0.05])
    hand_high = np.array([0.3, 1.0, 0.05])
    hand_start = np.array([0.0, 0.6, 0.05])
    tasks = (None, 3, 4)

    @property
    def door_angle(self) -> float:
        return float(self.data.qpos[self.indices.door_qpos])

    def _set_door_angle(self, angle: float) -> None:
        self.data.qpos[self.indices.door_qpos] = angle
        self.data.qvel[self.indices.door_dof] = 0.0

    def _reset_layout(self) -> None:
        rng = self.np_random
        offsets = np.stack([rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.0, 3)], axis=1)
        self.set_block_pos(np.asarray(BLOCK_CENTRE) + offsets)
        if self.task is None:
            goal, start = rng.uniform(-np.pi / 2, 0.0), -np.pi / 3
        elif self.task == 3:
            goal, start = 0.0, rng.uniform(-np.pi / 2, -np.pi / 3)
        else:
            goal, start = -np.pi / 2, rng.uniform(-np.pi / 3, 0.0)
        self._set_door_angle(start)
        self._settle(SETTLE_STEPS)
        self._set_door_angle(start)  # the settle must not have moved the door
        self._goal = {"goal_angle": np.array(goal)}

    def _pose_goal(self) -> None:
        self._set_door_angle(float(self._goal["goal_angle"]))

    def _scene_state(self) -> dict[str, np.ndarray]:
        return {"door_angle": np.array(self.door_angle)}

    def task_cost(self) -> float:
        return abs(self.door_angle - float(self._goal["goal_angle"]))

    def _distances(self) -> dict[str, float]:
        return {"angle_distance": self.task_cost()}

    def _success(self, distances: dict[str, float]) -> bool:
        return distances["angle_distance"] < SUCCESS_ANGLE

"""The door scene: a hinged door behind the table with the three blocks as distractors."""

from __future__ import annotations

import mujoco
import numpy as np

from gap.envs.door_geometry import DOOR_V1, DOOR_V2, DoorGeometry
from gap.envs.sawyer_env import SETTLE_STEPS, SawyerGoalEnv
from gap.envs.scene import BLOCK_CENTRE

SUCCESS_ANGLE = np.pi / 6  # the paper's text: within pi/6 of the goal angle
# The authors' code tests (angle - goal)**2 < pi/6: an angle error under 0.72 rad
AUTHORS_SUCCESS_SQUARED = np.pi / 6
GOAL_HAND_OFFSET = 0.06  # the hand's distance from the panel's midplane in the goal image
PANEL_CLEARANCE = 0.05  # a posed hand nearer the panel's axis than this would be inside it


def goal_hand_position(goal: float, start: float, door: DoorGeometry = DOOR_V1) -> np.ndarray:
    """Where the goal image shows the hand: against the panel at the goal angle, a fraction
    ``door.goal_hand_reach`` of the way from the hinge to the free end, on the side it pushes
    from (world x, y): the panel's -y face (local) when the push opens the door (goal below
    start), its +y face when it closes it."""
    side = -1.0 if goal < start else 1.0
    reach = door.goal_hand_reach * door.length
    offset = side * GOAL_HAND_OFFSET * door.normal(goal)
    return np.asarray(door.hinge) + reach * door.along(goal) + offset


class DoorEnv(SawyerGoalEnv):
    """Swing a door to the angle shown in a goal image (0 closed, -pi/2 fully open): the
    first door scene, ``gap/Door-v1``, kept so that its datasets and runs evaluate as they did.

    ``task=None`` is the data reset, Task 3 closes the door, Task 4 opens it (`_reset_layout`
    draws their angles). Success: within pi/6 of the goal angle (``info["successes"]`` adds
    the authors' code's test, squared error under pi/6). The goal image shows the hand
    against the door where pushing it there ends (`goal_hand_position`). The panel runs from
    the hinge past the hand's start, so closing it means reaching round behind its free end,
    and the brown panel is hard to tell from the table (docs/envs.md).
    """

    scene = "door"
    env_id = "gap/Door-v1"
    door: DoorGeometry = DOOR_V1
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
        blocks = np.asarray(BLOCK_CENTRE) + offsets
        self.set_block_pos(blocks)
        if self.task is None:
            goal, start = rng.uniform(-np.pi / 2, 0.0), -np.pi / 3
        elif self.task == 3:
            goal, start = 0.0, rng.uniform(-np.pi / 2, -np.pi / 3)
        else:
            goal, start = -np.pi / 2, rng.uniform(-np.pi / 3, 0.0)
        self._set_door_angle(start)
        self._settle(SETTLE_STEPS)
        self._set_door_angle(start)  # the settle must not have moved the door
        self._goal = {
            "goal_angle": np.array(goal),
            "goal_hand": goal_hand_position(goal, start, self.door),
        }

    def _hold(self, angle: float, blocks: np.ndarray) -> None:
        """Put the door and the blocks back where a hand drive must leave them."""
        self._set_door_angle(angle)
        self.set_block_pos(blocks)

    def _pose_goal(self) -> None:
        """Door at the goal angle, blocks where they are, the arm driven (contacts off) to
        the goal image's hand position."""
        angle, blocks = float(self._goal["goal_angle"]), self.block_pos
        self._drive_hand(self._goal["goal_hand"], lambda: self._hold(angle, blocks))

    def pose_frames(self, hand_xy: np.ndarray, angles: np.ndarray) -> list[np.ndarray | None]:
        """Frames of the current scene with the hand driven (contacts off) to ``hand_xy`` and
        the door at each of ``angles``, the blocks held where they are; None where the hand
        would sit inside the panel. The state is restored after: a probe of what an image
        cost sees (`gap diagnose`'s scene grid), not a step of the task."""
        snapshot, blocks, angle = self.get_sim_state(), self.block_pos, self.door_angle
        self._drive_hand(hand_xy, lambda: self._hold(angle, blocks))
        frames = []
        for target in angles:
            inside = self.door.distance_to_panel(hand_xy, target) < PANEL_CLEARANCE
            self._set_door_angle(float(target))
            mujoco.mj_forward(self.model, self.data)
            frames.append(None if inside else self.render())
        self.set_sim_state(snapshot)
        return frames

    def _scene_state(self) -> dict[str, np.ndarray]:
        return {"door_angle": np.array(self.door_angle)}

    def task_cost(self) -> float:
        return abs(self.door_angle - float(self._goal["goal_angle"]))

    def _distances(self) -> dict[str, float]:
        return {"angle_distance": self.task_cost()}

    def _success(self, distances: dict[str, float]) -> bool:
        return distances["angle_distance"] < SUCCESS_ANGLE

    def _other_successes(self, distances: dict[str, float]) -> dict[str, bool]:
        return {"success_authors": distances["angle_distance"] ** 2 < AUTHORS_SUCCESS_SQUARED}


class DoorV2Env(DoorEnv):
    """``gap/Door-v2``: the door tasks of `DoorEnv` in a scene an image cost can see.

    The closed 0.25 m panel runs along -x from a hinge at (-0.08, 0.72), so the hand starts
    beyond the hinge: opening pushes the panel's near face, closing its far face, neither
    round the free end. The panel is white, with a 0.24 m visual-only plate on its top edge
    that the steep camera sees as a bar at every angle; the goal image's hand rests halfway
    along it (Door-v1: 0.8). All else is Door-v1's (docs/envs.md).
    """

    env_id = "gap/Door-v2"
    door = DOOR_V2


class DoorV3Env(DoorV2Env):
    """``gap/Door-v3``: Door-v2's door with the authors' action repeat and goal image.

    Each action is applied twice, and the goal image is the start frame with only the door
    turned to the goal angle: the hand at its start pose and the blocks where they are (the
    authors' door_env.py renders it after resetting the hand), so that only moving the door
    lowers an image cost. Geometry, camera, tasks and thresholds are Door-v2's.
    """

    env_id = "gap/Door-v3"
    action_repeat = 2

    def _reset_layout(self) -> None:
        super()._reset_layout()
        self._goal["goal_hand"] = self.hand_pos[:2]

    def _pose_goal(self) -> None:
        self._set_door_angle(float(self._goal["goal_angle"]))

"""The door scene: a hinged door behind the table with the three blocks as distractors."""

from __future__ import annotations

import numpy as np

from gap.envs.sawyer_env import SETTLE_STEPS, SawyerGoalEnv
from gap.envs.scene import BLOCK_CENTRE, DOOR_HALF_LENGTH, DOOR_HINGE

SUCCESS_ANGLE = np.pi / 6
GOAL_HAND_REACH = 0.8  # where along the panel the goal image's hand rests (0 hinge, 1 end)
GOAL_HAND_OFFSET = 0.06  # the hand's distance from the panel's midplane in the goal image
LAYOUTS = ("paper", "wide")  # data resets: the authors' and one that covers Task 3's states
HAND_CLEARANCE_PANEL = 0.08  # a wide reset's hand keeps this far from the panel's axis


def goal_hand_position(goal: float, start: float) -> np.ndarray:
    """Where the goal image shows the hand: against the panel at the goal angle, on the side
    it pushes from (world x, y).

    The door turns by -angle about +z, so the panel points along (cos -a, sin -a); a hand
    that opens the door (goal below start) pushes it from the side facing the arm, one that
    closes it from behind.
    """
    turn = -goal
    along = np.array([np.cos(turn), np.sin(turn)])
    normal = np.array([-np.sin(turn), np.cos(turn)])
    side = -1.0 if goal < start else 1.0
    reach = GOAL_HAND_REACH * 2 * DOOR_HALF_LENGTH
    return np.asarray(DOOR_HINGE) + reach * along + side * GOAL_HAND_OFFSET * normal


def distance_to_panel(point: np.ndarray, angle: float) -> float:
    """Distance in the x-y plane from ``point`` to the door panel's axis at ``angle``."""
    hinge = np.asarray(DOOR_HINGE)
    end = hinge + 2 * DOOR_HALF_LENGTH * np.array([np.cos(-angle), np.sin(-angle)])
    along = np.clip(np.dot(point - hinge, end - hinge) / np.dot(end - hinge, end - hinge), 0, 1)
    return float(np.linalg.norm(point - (hinge + along * (end - hinge))))


class DoorEnv(SawyerGoalEnv):
    """Swing a door to the angle shown in a goal image (0 closed, -pi/2 fully open).

    ``task=None``: goal angle U[-pi/2, 0], start -pi/3 (data collection). ``task=3`` (close):
    goal 0, start U[-pi/2, -pi/3]. ``task=4`` (open): goal -pi/2, start U[-pi/3, 0].
    Success: within pi/6 of the goal angle. The blocks start at offsets x U[-.2, .2],
    y U[-.2, 0] and are settled 100 steps. The goal image shows the door at the goal angle
    with the hand against it where pushing it there ends (`goal_hand_position`), as the last
    frame of a successful episode would: with the hand left at its start pose, the arm
    dominated the pixel distance to the goal and no image cost could open the door (Door-v0;
    measured in docs/models.md). The hand moves by action/20 per step with its height fixed
    (fingertips at the tabletop), x in [-.3, .3], y in [.4, 1.0]; the door opens away from
    the arm, so closing it means reaching round behind its free end.

    ``layout`` picks the data reset (``task=None`` only): ``"paper"`` is the authors' (above);
    ``"wide"`` also draws the start angle from U[-pi/2, 0] and starts the hand anywhere in
    its range clear of the panel and the blocks, so that the random-policy data contains
    the door being closed from behind (1 % of the paper layout's episodes close it by pi/6;
    docs/models.md).
    """

    scene = "door"
    action_scale = 1.0 / 20.0
    hand_low = np.array([-0.3, 0.4, 0.05])
    hand_high = np.array([0.3, 1.0, 0.05])
    hand_start = np.array([0.0, 0.6, 0.05])
    tasks = (None, 3, 4)
    layouts = LAYOUTS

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
        if self.task is None and self.layout == "wide":
            goal, start = rng.uniform(-np.pi / 2, 0.0, size=2)
            hand = self._clear_hand_position(
                lambda xy: distance_to_panel(xy, start) > HAND_CLEARANCE_PANEL
            )
            self._drive_hand(hand, lambda: self._hold(start, blocks))
        elif self.task is None:
            goal, start = rng.uniform(-np.pi / 2, 0.0), -np.pi / 3
        elif self.task == 3:
            goal, start = 0.0, rng.uniform(-np.pi / 2, -np.pi / 3)
        else:
            goal, start = -np.pi / 2, rng.uniform(-np.pi / 3, 0.0)
        self._set_door_angle(start)
        self._settle(SETTLE_STEPS)
        self._set_door_angle(start)  # the settle must not have moved the door
        self._goal = {"goal_angle": np.array(goal), "goal_hand": goal_hand_position(goal, start)}

    def _hold(self, angle: float, blocks: np.ndarray) -> None:
        """Put the door and the blocks back where a hand drive must leave them."""
        self._set_door_angle(angle)
        self.set_block_pos(blocks)

    def _pose_goal(self) -> None:
        """Door at the goal angle, blocks where they are, the arm driven (contacts off) to
        the goal image's hand position."""
        angle, blocks = float(self._goal["goal_angle"]), self.block_pos
        self._drive_hand(self._goal["goal_hand"], lambda: self._hold(angle, blocks))

    def _scene_state(self) -> dict[str, np.ndarray]:
        return {"door_angle": np.array(self.door_angle)}

    def task_cost(self) -> float:
        return abs(self.door_angle - float(self._goal["goal_angle"]))

    def _distances(self) -> dict[str, float]:
        return {"angle_distance": self.task_cost()}

    def _success(self, distances: dict[str, float]) -> bool:
        return distances["angle_distance"] < SUCCESS_ANGLE

"""The shared Sawyer goal-image environment: mocap control, rendering, sim-state snapshots.

Observations follow the goal-env convention of Gymnasium-Robotics: a dict with
``observation`` (the current 64x64x3 uint8 image), ``desired_goal`` (the goal image) and
``achieved_goal`` (the current image again). Subclasses define the scene's resets, goals
and success rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from gap.envs.door_geometry import DoorGeometry
from gap.envs.rendering import FrameRenderer, shared_renderer
from gap.envs.scene import BLOCK_CENTRE, IMAGE_SIZE, Scene, scene_model

FRAME_SKIP = 5
SETTLE_STEPS = 100
DRIVE_HAND_STEPS = 60  # steps for the arm, contacts off, to reach a placed hand position
HAND_QUAT = np.array([1.0, 0.0, 1.0, 0.0])  # gripper pointing down (Meta-World's)
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # physics, controls, mocap and warm start


@dataclass
class SimState:
    """A full snapshot: MuJoCo's integration state plus the episode's goal."""

    physics: np.ndarray
    goal: dict[str, np.ndarray]
    goal_image: np.ndarray
    steps: int = 0


class SawyerGoalEnv(gym.Env):
    """Base class of the block and door scenes; see the subclasses for tasks."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 16}
    scene: Scene
    env_id: str  # the Gymnasium id this class is registered under
    door: DoorGeometry | None = None  # the door scene's panel
    action_scale: float
    hand_low: np.ndarray
    hand_high: np.ndarray
    hand_start: np.ndarray
    tasks: tuple[int | None, ...]
    # physics steps (of FRAME_SKIP substeps, each moving the mocap by action * action_scale)
    # per agent action: 1 up to Blocks-v0 and Door-v2, the authors' 2 from Blocks-v1 and
    # Door-v3
    action_repeat: int = 1

    def __init__(
        self,
        task: int | None = None,
        render_mode: str | None = "rgb_array",
        action_repeat: int | None = None,
    ):
        if task not in self.tasks:
            raise ValueError(
                f"{type(self).__name__} has no task {task!r}; choose one of {list(self.tasks)}"
            )
        if action_repeat is not None:
            if action_repeat < 1:
                raise ValueError(f"action_repeat must be at least 1, got {action_repeat}")
            self.action_repeat = action_repeat
        self.task = task
        self.render_mode = render_mode
        self.model, self.indices = scene_model(self.scene, self.door)
        self.data = mujoco.MjData(self.model)
        self._renderer: FrameRenderer | None = None
        image = gym.spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(
            {"observation": image, "desired_goal": image, "achieved_goal": image}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._home = self._settle_home_pose()
        self._goal: dict[str, np.ndarray] = {}
        self._goal_image = np.zeros((IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
        self._steps = 0

    # ----- physics helpers ---------------------------------------------------------------
    def _settle_home_pose(self) -> np.ndarray:
        """Drive the arm to the start pose once; every reset starts from this snapshot."""
        mujoco.mj_resetData(self.model, self.data)
        for _ in range(SETTLE_STEPS):
            self.data.mocap_pos[0] = self.hand_start
            self.data.mocap_quat[0] = HAND_QUAT
            self.data.ctrl[:] = (-1.0, 1.0)
            mujoco.mj_step(self.model, self.data, FRAME_SKIP)
        self.data.qvel[:] = 0.0
        self.data.time = 0.0
        return self._physics_state()

    def _physics_state(self) -> np.ndarray:
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, state, _STATE_SPEC)
        return state

    def _set_physics_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, _STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)

    def _settle(self, steps: int) -> None:
        for _ in range(steps):
            mujoco.mj_step(self.model, self.data, FRAME_SKIP)

    @property
    def block_pos(self) -> np.ndarray:
        """(3, 2) x, y of the pink, green and blue blocks in world coordinates."""
        return self.data.qpos[self.indices.block_qpos] + np.asarray(BLOCK_CENTRE)

    def set_block_pos(self, xy: np.ndarray) -> None:
        self.data.qpos[self.indices.block_qpos] = np.asarray(xy) - np.asarray(BLOCK_CENTRE)
        self.data.qvel[self.indices.block_dofs] = 0.0

    @property
    def hand_pos(self) -> np.ndarray:
        return self.data.xpos[self.indices.hand_body].copy()

    def _drive_hand(self, hand_xy: np.ndarray, hold: Callable[[], None]) -> None:
        """Drive the arm, contacts off, to ``hand_xy`` at the start height; ``hold()`` runs
        after every step to keep the objects where they were."""
        hand = np.array([*hand_xy, self.hand_start[2]])
        contact = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.model.opt.disableflags |= contact
        try:
            for _ in range(DRIVE_HAND_STEPS):
                self.data.mocap_pos[0] = hand
                self.data.mocap_quat[0] = HAND_QUAT
                mujoco.mj_step(self.model, self.data, FRAME_SKIP)
                hold()
        finally:
            self.model.opt.disableflags &= ~contact

    # ----- what subclasses provide -------------------------------------------------------
    def _reset_layout(self) -> None:
        """Place the objects and set ``self._goal`` (uses ``self.np_random``)."""
        raise NotImplementedError

    def _pose_goal(self) -> None:
        """Move the objects to the goal configuration (for rendering the goal image)."""
        raise NotImplementedError

    def _distances(self) -> dict[str, float]:
        """Task distances, e.g. block-to-goal distances or the door-angle error."""
        raise NotImplementedError

    def _success(self, distances: dict[str, float]) -> bool:
        raise NotImplementedError

    def _other_successes(self, distances: dict[str, float]) -> dict[str, bool]:
        """Success under thresholds besides the one ``is_success`` is judged on, by name."""
        return {}

    def _scene_state(self) -> dict[str, np.ndarray]:
        return {}

    # ----- Gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._set_physics_state(self._home)
        self._reset_layout()
        mujoco.mj_forward(self.model, self.data)
        self._goal_image = self._render_goal_image()
        self._steps = 0
        return self._observation(), self._info()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        self._apply_action(action)
        observation, info = self._observation(), self._info()
        reward = float(self.compute_reward(observation["achieved_goal"], self._goal_image, info))
        return observation, reward, bool(info["is_success"]), False, info

    def _apply_action(self, action: np.ndarray) -> None:
        """One agent step: the action applied ``action_repeat`` times (as the authors'
        env.py), each a mocap move of action * action_scale and FRAME_SKIP substeps."""
        action = np.clip(action, -1.0, 1.0)
        for _ in range(self.action_repeat):
            target = self.data.mocap_pos[0] + action[:3] * self.action_scale
            self.data.mocap_pos[0] = np.clip(target, self.hand_low, self.hand_high)
            self.data.mocap_quat[0] = HAND_QUAT
            self.data.ctrl[:] = (action[3], -action[3])
            mujoco.mj_step(self.model, self.data, FRAME_SKIP)
        self._steps += 1

    def simulate(self, actions: np.ndarray) -> float:
        """Apply actions (H, 4) without rendering and return the final :meth:`task_cost`: the
        oracle's fast path, with :meth:`get_sim_state` / :meth:`set_sim_state`."""
        for action in np.asarray(actions, dtype=np.float64):
            self._apply_action(action)
        return self.task_cost()

    def task_cost(self) -> float:
        """The true task distance: summed over target blocks, or the door-angle error."""
        raise NotImplementedError

    def render(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = shared_renderer(self.env_id, self.model)
        return self._renderer.render(self.data)

    def close(self) -> None:
        # The renderer is shared by every env of this scene in the process (each new GL
        # context costs about 0.3 s); it is freed at exit.
        self._renderer = None

    @staticmethod
    def compute_reward(achieved_goal, desired_goal, info=None) -> np.ndarray:
        """Minus the squared pixel distance (the paper's C) on [0, 1] images, batched."""
        diff = (np.asarray(achieved_goal, np.float32) - np.asarray(desired_goal, np.float32)) / 255
        return -np.square(diff).sum(axis=(-3, -2, -1))

    # ----- snapshots ---------------------------------------------------------------------
    def get_sim_state(self) -> SimState:
        """Snapshot the full physics state and the goal."""
        return SimState(
            physics=self._physics_state(),
            goal={k: v.copy() for k, v in self._goal.items()},
            goal_image=self._goal_image.copy(),
            steps=self._steps,
        )

    def set_sim_state(self, state: SimState) -> None:
        """Restore a snapshot from :meth:`get_sim_state`; replays are then bit-identical."""
        self._set_physics_state(state.physics)
        self._goal = {k: v.copy() for k, v in state.goal.items()}
        self._goal_image = state.goal_image.copy()
        self._steps = state.steps

    # ----- observation and info ----------------------------------------------------------
    def _render_goal_image(self) -> np.ndarray:
        snapshot = self._physics_state()
        self._pose_goal()
        mujoco.mj_forward(self.model, self.data)
        image = self.render()
        self._set_physics_state(snapshot)
        return image

    def _observation(self) -> dict[str, np.ndarray]:
        image = self.render()
        return {
            "observation": image,
            "desired_goal": self._goal_image.copy(),
            "achieved_goal": image,
        }

    def _info(self) -> dict[str, Any]:
        distances = self._distances()
        state = {"hand_pos": self.hand_pos, "block_pos": self.block_pos, **self._scene_state()}
        state.update({k: v.copy() for k, v in self._goal.items()})
        return {
            "is_success": self._success(distances),
            "successes": self._other_successes(distances),
            "distances": distances,
            "state": state,
        }

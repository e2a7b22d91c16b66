"""The four Sawyer tasks: API, scripted pushes, goal images, determinism, snapshots."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import gap.envs  # noqa: F401  (registers the environments)
from gap.envs import ENV_IDS, make_task_env, sawyer_env
from gap.envs.door import GOAL_HAND_OFFSET, goal_hand_position
from gap.envs.rendering import FrameRenderer
from gap.envs.scene import build_model

DOOR_V1_ID = "gap/Door-v1"


def make(env: str, task=None):
    return gym.make(ENV_IDS[env], task=task).unwrapped


def drive_hand(env, target_xy, steps):
    """Move the hand's mocap target toward x, y with the gripper closed; the last info."""
    info = None
    for _ in range(steps):
        delta = (np.asarray(target_xy) - env.data.mocap_pos[0, :2]) / env.action_scale
        _, _, _, _, info = env.step(np.array([*np.clip(delta, -1, 1), 0.0, 1.0]))
    return info


@pytest.mark.parametrize(("env_name", "tasks"), [("blocks", (None, 1, 2)), ("door", (None, 3, 4))])
def test_observation_and_info_layout(env_name, tasks):
    for task in tasks:
        env = make(env_name, task)
        observation, info = env.reset(seed=1)
        assert env.action_space == gym.spaces.Box(-1, 1, (4,), np.float32)
        for key in ("observation", "desired_goal", "achieved_goal"):
            assert observation[key].shape == (64, 64, 3)
            assert observation[key].dtype == np.uint8
        assert np.array_equal(observation["observation"], observation["achieved_goal"])
        state = info["state"]
        assert state["hand_pos"].shape == (3,)
        assert state["block_pos"].shape == (3, 2)
        assert isinstance(info["is_success"], bool)
        if env_name == "door":
            assert -np.pi / 2 - 1e-6 <= float(state["door_angle"]) <= 1e-6
            assert "goal_angle" in state
        else:
            assert len(state["target_blocks"]) == len(state["goal_pos"])
        env.close()


def test_task1_scripted_push_reaches_goal_and_succeeds():
    env = make_task_env(1)
    _, info = env.reset(seed=4)
    target = int(info["state"]["target_blocks"][0])
    block = info["state"]["block_pos"][target].copy()
    goal = info["state"]["goal_pos"][0]
    start_distance = info["distances"]["block_distance"]
    assert not info["is_success"]
    drive_hand(env, (block[0], block[1] - 0.13), 12)  # in front of the block
    info = drive_hand(env, (goal[0], goal[1] - 0.075), 20)  # push it forward
    moved = info["state"]["block_pos"][target]
    assert info["distances"]["block_distance"] < start_distance / 2
    assert moved[1] > block[1] + 0.1
    assert info["is_success"]
    env.close()


def test_task2_reports_each_target_blocks_distance():
    env = make_task_env(2)
    _, info = env.reset(seed=0)
    state, distances = info["state"], info["distances"]
    gaps = np.linalg.norm(state["block_pos"][[0, 2]] - state["goal_pos"], axis=1)
    assert list(distances) == ["block_distance", "pink_distance", "blue_distance"]
    np.testing.assert_allclose([distances["pink_distance"], distances["blue_distance"]], gaps)
    assert distances["block_distance"] == max(gaps)
    env.close()


def test_goal_image_differs_where_the_target_moved():
    env = make_task_env(1)
    observation, info = env.reset(seed=2)
    difference = np.abs(
        observation["observation"].astype(int) - observation["desired_goal"].astype(int)
    ).sum(axis=-1)
    changed_rows, changed_cols = np.nonzero(difference > 30)
    assert len(changed_rows) > 20  # a block-sized patch changed
    # The rest of the picture (the arm, the other blocks) is identical.
    assert (difference == 0).mean() > 0.8
    env.close()


def test_compute_reward_is_minus_squared_pixel_distance_and_batched():
    env = make_task_env(2)
    observation, info = env.reset(seed=0)
    start, goal = observation["observation"], observation["desired_goal"]
    expected = -np.square(start / 255.0 - goal / 255.0).sum()
    assert env.compute_reward(start, goal, info) == pytest.approx(expected, rel=1e-5)
    batch = env.compute_reward(np.stack([start, goal]), np.stack([goal, goal]), None)
    assert batch.shape == (2,)
    assert batch[1] == 0.0 and batch[0] < 0
    env.close()


@pytest.mark.parametrize("env_name", ["blocks", "door"])
def test_reset_with_seed_is_bit_reproducible(env_name):
    first, second = make(env_name), make(env_name)
    a, info_a = first.reset(seed=11)
    b, info_b = second.reset(seed=11)
    for key in a:
        assert np.array_equal(a[key], b[key])
    assert np.array_equal(info_a["state"]["block_pos"], info_b["state"]["block_pos"])
    c, _ = first.reset(seed=12)
    assert not np.array_equal(a["desired_goal"], c["desired_goal"])
    first.close()
    second.close()


@pytest.mark.parametrize("task", [1, 3])
def test_restore_and_replay_is_bit_identical(task):
    env = make_task_env(task)
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for action in rng.uniform(-1, 1, (5, 4)):
        env.step(action)
    snapshot = env.get_sim_state()
    actions = rng.uniform(-1, 1, (12, 4))
    runs = []
    for _ in range(2):
        env.set_sim_state(snapshot)
        frames, states = [], []
        for action in actions:
            observation, _, _, _, info = env.step(action)
            frames.append(observation["observation"])
            states.append(
                np.concatenate([info["state"]["hand_pos"], info["state"]["block_pos"].ravel()])
            )
        runs.append((np.stack(frames), np.stack(states), observation["desired_goal"]))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.array_equal(runs[0][2], runs[1][2])
    assert not np.array_equal(runs[0][0][0], runs[0][0][-1])  # the replay did move things
    env.close()


def test_door_v1_push_changes_the_angle():
    env = make_task_env(4, DOOR_V1_ID)  # open: push the door away from the arm
    _, info = env.reset(seed=0)
    start_angle = float(info["state"]["door_angle"])
    drive_hand(env, (0.1, 0.6), 6)
    info = drive_hand(env, (0.05, 1.0), 20)
    assert float(info["state"]["door_angle"]) < start_angle - 0.3
    env.close()


def scripted_door_push(env, info, steps: int = 40):
    """Push the panel toward the goal angle using ``info["state"]`` alone: reach the face
    the push starts from (beside the panel, 0.7 of the way to its free end), then keep
    driving the hand through that point of the turning panel; the last info."""
    door, state = env.door, info["state"]
    goal, angle = float(state["goal_angle"]), float(state["door_angle"])
    side = -1.0 if goal < angle else 1.0  # the panel's face the push starts from

    def point(angle, offset):
        return (
            np.asarray(door.hinge)
            + 0.7 * door.length * door.along(angle)
            + offset * side * door.normal(angle)
        )

    drive_hand(env, point(angle, 0.12), 12)
    info = drive_hand(env, point(angle, 0.07), 6)
    for _ in range(steps):
        angle = float(info["state"]["door_angle"])
        info = drive_hand(env, point(angle, -0.05), 1)
    return info


@pytest.mark.parametrize("env_id", ["gap/Door-v2", "gap/Door-v3"])
@pytest.mark.parametrize("task", [3, 4])
def test_a_scripted_push_solves_the_door_tasks_from_the_state(env_id, task):
    env = make_task_env(task, env_id)
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert not info["is_success"]
        info = scripted_door_push(env, info)
        assert info["is_success"], (seed, info["state"]["door_angle"])
    env.close()


def test_door_v2_has_the_documented_hinge_panel_and_task_angles():
    env = make_task_env(3)
    model, data = env.model, env.data
    assert np.allclose(model.body("door").pos[:2], (-0.08, 0.72))
    assert env.door.half_length == pytest.approx(0.125) and env.door.plate_half_width > 0
    panel, plate = model.geom("door_panel"), model.geom("door_plate")
    assert panel.contype[0] > 0 and plate.contype[0] == 0 and plate.conaffinity[0] == 0
    for angle, centre in ((0.0, (-0.205, 0.72)), (-np.pi / 2, (-0.08, 0.845))):
        env._set_door_angle(angle)
        mujoco.mj_forward(model, data)
        assert np.allclose(data.geom("door_panel").xpos[:2], centre, atol=1e-6)
        assert np.allclose(env.door.along(angle), (np.asarray(centre) - (-0.08, 0.72)) / 0.125)
    for task, goal, low, high in ((3, 0.0, -np.pi / 2, -np.pi / 3), (4, -np.pi / 2, -np.pi / 3, 0)):
        env = make_task_env(task)
        for seed in range(5):
            _, info = env.reset(seed=seed)
            assert float(info["state"]["goal_angle"]) == goal
            assert low - 1e-9 <= env.door_angle <= high + 1e-9
        env.close()


def test_door_v2_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    for task in (None, 3, 4):
        check_env(gym.make(ENV_IDS["door"], task=task).unwrapped, skip_render_check=True)


def test_door_reports_the_papers_and_the_authors_success_thresholds():
    env = make_task_env(4)
    env.reset(seed=0)
    goal = float(env._goal["goal_angle"])
    for error, paper, authors in ((0.3, True, True), (0.6, False, True), (0.8, False, False)):
        env._set_door_angle(goal + error)
        info = env._info()
        assert info["distances"]["angle_distance"] == pytest.approx(error)
        assert info["is_success"] is paper
        assert info["successes"] == {"success_authors": authors}  # error**2 < pi/6
    env.close()


def test_door_v1_still_makes_the_frames_it_made():
    stored = np.load(Path(__file__).parent / "data" / "door_v1_frames.npz")
    for task in (None, 3, 4):
        env = gym.make(DOOR_V1_ID, task=task).unwrapped
        observation, _ = env.reset(seed=5)
        frames = [observation["observation"], observation["desired_goal"]]
        rng = np.random.default_rng(0)
        for _ in range(10):
            observation, *_ = env.step(rng.uniform(-1, 1, 4))
        frames.append(observation["observation"])
        assert env.door_angle == pytest.approx(float(stored[f"task{task}_angle"]), abs=1e-9)
        difference = np.abs(np.stack(frames).astype(int) - stored[f"task{task}"])
        assert (difference > 8).mean() < 0.002, task  # the same frames, up to the rasteriser
        env.close()


@pytest.mark.parametrize("env_id", ["gap/Door-v1", "gap/Door-v2"])
@pytest.mark.parametrize("task", [3, 4])
def test_door_goal_image_shows_the_hand_against_the_door_at_the_goal_angle(env_id, task):
    env = make_task_env(task, env_id)
    observation, info = env.reset(seed=1)
    start_state = env.get_sim_state()
    goal = float(info["state"]["goal_angle"])
    hand = goal_hand_position(goal, float(info["state"]["door_angle"]), env.door)
    # Beside the panel, on the face the push starts from: -normal opening, +normal closing.
    side = np.dot(hand - np.asarray(env.door.hinge), env.door.normal(goal))
    assert side == pytest.approx(GOAL_HAND_OFFSET if task == 3 else -GOAL_HAND_OFFSET)
    assert env.door.distance_to_panel(hand, goal) == pytest.approx(GOAL_HAND_OFFSET)
    blocks = env.block_pos
    env._pose_goal()
    assert np.allclose(env.hand_pos[:2], hand, atol=0.015)
    assert env.door_angle == pytest.approx(goal) and np.allclose(env.block_pos, blocks)
    assert env.model.opt.disableflags == 0  # contacts back on after posing the goal
    env.set_sim_state(start_state)
    again, _ = env.reset(seed=1)
    assert np.array_equal(again["desired_goal"], observation["desired_goal"])
    assert np.array_equal(again["observation"], observation["observation"])
    env.close()


def test_the_current_scenes_are_blocks_v2_and_door_v3_with_action_repeat_2():
    assert make_task_env(1).env_id == "gap/Blocks-v2"
    assert make_task_env(2).action_repeat == 2
    assert make_task_env(4).env_id == "gap/Door-v3"
    assert make_task_env(1, "gap/Blocks-v0").action_repeat == 1
    with pytest.raises(ValueError, match="action_repeat"):
        gym.make("gap/Door-v3", action_repeat=0)


def test_a_blocks_v1_step_is_two_blocks_v0_steps():
    once, twice = gym.make("gap/Blocks-v0").unwrapped, gym.make("gap/Blocks-v1").unwrapped
    once.reset(seed=3)
    twice.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = rng.uniform(-1, 1, 4)
        once.step(action)
        once.step(action)
        _, _, _, _, info = twice.step(action)
        assert np.allclose(info["state"]["hand_pos"], once.hand_pos, atol=1e-9)
        assert np.allclose(twice.block_pos, once.block_pos, atol=1e-9)
    assert twice._steps == 6 and once._steps == 12


def test_door_v3_steps_as_door_v2_with_each_action_applied_twice():
    old = gym.make("gap/Door-v2", task=4, action_repeat=2).unwrapped
    new = gym.make("gap/Door-v3", task=4).unwrapped
    old.reset(seed=2)
    new.reset(seed=2)
    for action in np.random.default_rng(1).uniform(-1, 1, (8, 4)):
        old.step(action)
        new.step(action)
    assert np.allclose(new.hand_pos, old.hand_pos, atol=1e-9)
    assert new.door_angle == pytest.approx(old.door_angle, abs=1e-9)


def _door_pixels(env) -> np.ndarray:
    """Where the door is drawn in the current state: the pixels that change when its panel
    and plate turn black (a renderer of the env's own model, whose colours change)."""
    geoms = [env.model.geom(name).id for name in ("door_panel", "door_plate")]
    colours = env.model.geom_rgba[geoms].copy()
    renderer = FrameRenderer(env.model)
    white = renderer.render(env.data).astype(int)
    env.model.geom_rgba[geoms, :3] = 0.0
    black = renderer.render(env.data).astype(int)
    env.model.geom_rgba[geoms] = colours
    renderer.close()
    return np.abs(white - black).sum(-1) > 0


@pytest.mark.parametrize("task", [3, 4])
def test_door_v3_goal_image_is_the_start_frame_with_only_the_door_turned(task):
    env = make_task_env(task, "gap/Door-v3")
    for seed in range(3):
        observation, info = env.reset(seed=seed)
        start, goal = observation["observation"], observation["desired_goal"]
        door = _door_pixels(env)
        env._set_door_angle(float(info["state"]["goal_angle"]))
        mujoco.mj_forward(env.model, env.data)
        door |= _door_pixels(env)
        door = np.pad(door, 1)  # one pixel of slack for the rasteriser's edges
        door = (
            door[:-2, 1:-1] | door[2:, 1:-1] | door[1:-1, :-2] | door[1:-1, 2:] | door[1:-1, 1:-1]
        )
        changed = np.abs(start.astype(int) - goal.astype(int)).sum(-1) > 0
        assert changed.sum() > 50  # the door turned
        assert not (changed & ~door).any(), seed  # nothing else moved: hand, blocks alike
        assert np.allclose(info["state"]["goal_hand"], info["state"]["hand_pos"][:2], atol=1e-3)
    env.close()


@pytest.mark.parametrize(("task", "hands"), [(1, {0: (-0.2, 0.75), 2: (0.2, 0.75)}), (2, None)])
def test_blocks_v1_goal_images_pose_the_hand_where_the_authors_do(task, hands):
    env, old = make_task_env(task, "gap/Blocks-v1"), make_task_env(task, "gap/Blocks-v0")
    seen = set()
    for seed in range(16):
        observation, info = env.reset(seed=seed)
        target = int(info["state"]["target_blocks"][0])
        expected = (0.1, 0.9) if task == 2 else (hands or {}).get(target, (0.0, 0.75))
        goal_blocks = env._goal_blocks()
        env._pose_goal()
        assert np.allclose(env.hand_pos[:2], expected, atol=0.02), (seed, env.hand_pos)
        assert np.allclose(env.block_pos, goal_blocks)
        seen.add(target)
        env.reset(seed=seed)
        old_observation, _ = old.reset(seed=seed)
        assert np.array_equal(old_observation["observation"], observation["observation"])
        assert not np.array_equal(old_observation["desired_goal"], observation["desired_goal"])
    assert task == 2 or seen == {0, 1, 2}
    env.close()


def test_blocks_v2_has_blocks_v1_data_and_blocks_v0_task_goal_images():
    data = {version: gym.make(f"gap/Blocks-{version}").unwrapped for version in ("v1", "v2")}
    for seed in range(3):
        v1, _ = data["v1"].reset(seed=seed)
        v2, _ = data["v2"].reset(seed=seed)
        assert np.array_equal(v1["observation"], v2["observation"])
        assert np.array_equal(v1["desired_goal"], v2["desired_goal"])
    action = np.random.default_rng(seed).uniform(-1, 1, 4)
    v1, *_ = data["v1"].step(action)
    v2, *_ = data["v2"].step(action)
    assert np.array_equal(v1["observation"], v2["observation"])
    for task in (1, 2):
        env, old = make_task_env(task, "gap/Blocks-v2"), make_task_env(task, "gap/Blocks-v0")
        for seed in range(4):
            observation, _ = env.reset(seed=seed)
            old_observation, _ = old.reset(seed=seed)
            assert np.array_equal(observation["desired_goal"], old_observation["desired_goal"])
            start_hand = env.hand_pos
            env._pose_goal()
            assert np.allclose(env.hand_pos, start_hand, atol=1e-6)
        env.close()


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 4)), np.array([0.0, np.nan, 0.0, 0.0])])
def test_bad_actions_are_refused(bad):
    env = make_task_env(1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must"):
        env.step(bad)
    env.close()


@pytest.mark.parametrize(("env_name", "task"), [("blocks", 3), ("door", 1), ("blocks", "x")])
def test_unknown_task_is_refused(env_name, task):
    with pytest.raises(ValueError, match="has no task"):
        make(env_name, task)
    with pytest.raises(ValueError, match="unknown task"):
        make_task_env(7)


def _drawn_faces(model: mujoco.MjModel) -> int:
    drawn = (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (model.geom_group <= 2)
    return int(model.mesh_facenum[model.geom_dataid[drawn]].sum())


@pytest.mark.parametrize("task", [1, 4])
def test_simplified_visual_meshes_keep_the_physics_and_look_alike(task, monkeypatch):
    light = make_task_env(task)
    monkeypatch.setattr(
        sawyer_env, "scene_model", lambda scene, door: build_model(scene, door, 1.0)
    )
    full = make_task_env(task)
    full._renderer = FrameRenderer(full.model)  # not the scene's shared one, made from light's
    assert _drawn_faces(light.model) < 0.2 * _drawn_faces(full.model)
    for env in (light, full):
        env.reset(seed=0)
    start = light.data.qpos.copy()
    rng = np.random.default_rng(0)
    pixel_difference = []
    for _ in range(50):
        action = rng.uniform(-1.0, 1.0, 4)
        for env in (light, full):
            env._apply_action(action)
        assert np.array_equal(light.data.qpos, full.data.qpos)
        frames = [env.render().astype(np.float32) for env in (light, full)]
        pixel_difference.append(np.abs(frames[0] - frames[1]).mean())
    door = [] if light.indices.door_qpos is None else [light.indices.door_qpos]
    objects = np.r_[light.indices.block_qpos.ravel(), door].astype(int)
    assert np.abs(light.data.qpos[objects] - start[objects]).max() > 0.01  # something was hit
    full._renderer.close()
    assert 0.0 < np.mean(pixel_difference) < 3.0  # of 255: the arm's shading, not its place


def test_posed_frames_show_the_door_at_each_angle_and_leave_the_state_alone():
    env = make_task_env(3, "gap/Door-v2")
    env.reset(seed=0)
    scene = env.unwrapped
    before, angle, blocks = scene.get_sim_state(), scene.door_angle, scene.block_pos
    hinge = np.asarray(scene.door.hinge)
    angles = np.array([-np.pi / 2, -np.pi / 4, 0.0])
    far = scene.pose_frames(np.array([0.25, 0.5]), angles)
    assert all(frame is not None for frame in far)
    assert np.abs(far[0].astype(int) - far[2].astype(int)).sum() > 0  # the door turned
    # halfway along the closed panel the hand would sit inside it
    inside = hinge + 0.5 * scene.door.length * scene.door.along(0.0)
    assert scene.pose_frames(inside, angles)[2] is None
    assert scene.door_angle == angle and np.array_equal(scene.block_pos, blocks)
    # the warm-start accelerations that get/set_sim_state carry differ in their last bits
    assert np.allclose(scene.get_sim_state().physics, before.physics, rtol=1e-9, atol=1e-12)
    env.close()

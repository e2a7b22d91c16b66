"""The MPC episode loop: how often it replans and which actions it executes."""

import numpy as np
import pytest

from gap.envs import make_task_env
from gap.planning.cem import make_generator
from gap.planning.episodes import MPCConfig, run_episodes


class ScriptedPlanner:
    """Returns the next 15 actions of a fixed random script and records each call."""

    def __init__(self, steps: int):
        self.script = np.random.default_rng(0).uniform(-1, 1, (steps + 15, 4)).astype(np.float32)
        self.calls: list[int] = []  # actions executed before each call
        self.frames: list[np.ndarray] = []  # the image each call planned from

    def plan(self, envs, observations, starts, generator, history=None):
        done = history.shape[1]
        self.calls.append(done)
        self.frames.append(observations[0]["observation"].copy())
        return self.script[None, done : done + 15].repeat(len(envs), 0), np.zeros(len(envs))

    def predict_images(self, observation, start, actions, history=None):
        return np.zeros((0, 64, 64, 3), np.uint8)


@pytest.mark.parametrize(("replan_every", "calls"), [(15, [0, 15]), (4, [0, 4, 8, 12, 16])])
def test_replanning_executes_each_plans_first_actions_then_stops_at_the_episode_end(
    replan_every, calls
):
    steps = 18
    planner = ScriptedPlanner(steps)
    env = make_task_env(1)
    record = run_episodes([env], planner, [5], MPCConfig(replan_every, steps), make_generator(0))[0]
    assert planner.calls == calls
    observation, _ = env.reset(seed=5)  # the same actions stepped by hand reach the same state
    frames = [observation["observation"]]
    for action in planner.script[:steps]:
        observation, *_, info = env.step(action)
        frames.append(observation["observation"])
    env.close()
    assert record.distances == pytest.approx(info["distances"])
    # every plan started from the frame the env shows at that step (unrendered steps between)
    for done, frame in zip(calls, planner.frames, strict=True):
        np.testing.assert_array_equal(frame, frames[done])


def test_replanning_interval_must_be_positive():
    with pytest.raises(ValueError, match="replan_every"):
        MPCConfig(replan_every=0)

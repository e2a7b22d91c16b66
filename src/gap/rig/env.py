"""RIG's training environment: the scene's live simulator seen through the VAE.

Worker processes step the scene with its data-collection reset and return frames only
(`FrameEnv`); `LatentGoalVecEnv` encodes the frames of all workers as one batch, gives each
episode an imagined goal from the VAE prior and rewards minus the latent distance to it.
"""

from __future__ import annotations

import functools
import signal
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecEnvWrapper, VecMonitor

import gap.envs  # noqa: F401  (registers the scenes in a worker process)
from gap.rig.latent import LatentCoder, latent_reward


class FrameEnv(gym.Wrapper):
    """A scene's random-layout env as a frame-only env: the current image is the observation,
    episodes never terminate (the goal is imagined, not the env's) and stop after ``steps``."""

    def __init__(self, env: gym.Env, steps: int) -> None:
        super().__init__(env)
        self.observation_space = env.observation_space["observation"]
        self._limit = steps
        self._steps = 0

    def reset(self, **kwargs):
        observation, _ = self.env.reset(**kwargs)
        self._steps = 0
        return observation["observation"], {}

    def step(self, action):
        observation, _, _, _, _ = self.env.step(action)
        self._steps += 1
        return observation["observation"], 0.0, False, self._steps >= self._limit, {}


def make_frame_env(env_id: str, steps: int) -> FrameEnv:
    """The scene ``env_id`` as a frame env of ``steps``-step episodes, in this process."""
    return FrameEnv(gym.make(env_id).unwrapped, steps)


def _make_worker_frame_env(env_id: str, steps: int) -> FrameEnv:
    """`make_frame_env` in a worker process of its own. Ctrl-C and SIGTERM (which reach the
    whole process group) are left to the trainer, which checkpoints and then closes the
    workers; a worker whose trainer died exits when its pipe closes. Only here, never in the
    caller's process: ignored signals are inherited by every process it starts later."""
    for stop in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop, signal.SIG_IGN)
    return make_frame_env(env_id, steps)


class LatentGoalVecEnv(VecEnvWrapper):
    """Goal-env view of a vectorised frame env: dict observations ``achieved_goal`` (the
    posterior mean of the current frame) and ``desired_goal`` (the episode's imagined goal).

    Each step encodes the workers' frames, and the last frames of finished episodes, in one
    batch. ``compute_reward`` (which HER calls through ``env_method``) runs here, on latents.
    ``env_seconds`` and ``encode_seconds`` accumulate the time stepping the workers and encoding.
    """

    def __init__(self, venv: VecEnv, coder: LatentCoder, seed: int) -> None:
        space = gym.spaces.Box(-np.inf, np.inf, (coder.latent_dim,), np.float32)
        observation_space = gym.spaces.Dict({"achieved_goal": space, "desired_goal": space})
        super().__init__(venv, observation_space=observation_space)
        self.coder = coder
        self.generator = torch.Generator().manual_seed(seed)
        self.goals = np.zeros((self.num_envs, coder.latent_dim), np.float32)
        self.env_seconds = 0.0
        self.encode_seconds = 0.0

    def _observation(self, latents: np.ndarray) -> dict[str, np.ndarray]:
        return {"achieved_goal": latents, "desired_goal": self.goals.copy()}

    def _encode(self, frames: np.ndarray) -> np.ndarray:
        began = time.perf_counter()
        latents = self.coder.encode(frames)
        self.encode_seconds += time.perf_counter() - began
        return latents

    def reset(self) -> dict[str, np.ndarray]:
        frames = self.venv.reset()
        self.goals = self.coder.sample_prior(self.num_envs, self.generator)
        return self._observation(self._encode(frames))

    def step_wait(self):
        began = time.perf_counter()
        frames, _, dones, infos = self.venv.step_wait()
        self.env_seconds += time.perf_counter() - began
        ended = np.flatnonzero(dones)
        last = [infos[i]["terminal_observation"] for i in ended]
        latents = self._encode(np.concatenate([frames, np.stack(last)]) if last else frames)
        current, final = latents[: self.num_envs], latents[self.num_envs :]
        reached = current.copy()  # the latent of the frame each action led to
        reached[ended] = final
        rewards = latent_reward(reached, self.goals)
        for k, i in enumerate(ended):
            infos[i]["terminal_observation"] = {
                "achieved_goal": final[k],
                "desired_goal": self.goals[i].copy(),
            }
            infos[i]["latent_distance"] = float(-rewards[i])
        if len(ended):
            self.goals[ended] = self.coder.sample_prior(len(ended), self.generator)
        return self._observation(current), rewards, dones, infos

    def compute_reward(self, achieved, desired, info=None) -> np.ndarray:
        return latent_reward(achieved, desired)

    def env_method(self, method_name: str, *args: Any, indices=None, **kwargs: Any) -> list:
        if method_name == "compute_reward":  # latents, not frames: answered here
            count = len(list(self._get_indices(indices)))
            return [self.compute_reward(*args, **kwargs)] * count
        return self.venv.env_method(method_name, *args, indices=indices, **kwargs)


def make_training_env(
    env_id: str, coder: LatentCoder, workers: int, episode_steps: int, seed: int
) -> VecMonitor:
    """``workers`` processes of the scene behind one latent goal env (episode rewards and
    lengths recorded by VecMonitor for TensorBoard)."""
    factory = functools.partial(_make_worker_frame_env, env_id, episode_steps)
    frames = SubprocVecEnv([factory] * workers, start_method="spawn")
    frames.seed(seed)
    return VecMonitor(LatentGoalVecEnv(frames, coder, seed))

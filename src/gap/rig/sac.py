"""Stable-Baselines3's SAC set up as RIG's learner (MLPs on (z, z_g), the relabelling buffer)."""

from __future__ import annotations

import time
import warnings

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import VecEnv

from gap.rig.buffer import ImaginedGoalBuffer
from gap.rig.config import RigConfig


class TimedSAC(SAC):
    """SAC that accumulates the seconds its gradient updates take (``update_seconds``)."""

    update_seconds = 0.0

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        began = time.perf_counter()
        super().train(gradient_steps, batch_size)
        self.update_seconds += time.perf_counter() - began


def build_sac(config: RigConfig, env: VecEnv, device: torch.device) -> TimedSAC:
    """A fresh SAC for ``env`` with the configuration's settings (automatic entropy tuning
    towards SB3's default target, minus the action dimension, as RLkit does)."""
    return TimedSAC(
        "MultiInputPolicy",
        env,
        learning_rate=config.lr,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        tau=config.tau,
        gamma=config.gamma,
        train_freq=1,
        gradient_steps=config.gradient_steps,
        replay_buffer_class=ImaginedGoalBuffer,
        replay_buffer_kwargs={
            "rollout_goals": config.rollout_goals,
            "prior_goals": config.prior_goals,
        },
        policy_kwargs={"net_arch": list(config.net)},
        seed=config.seed,
        device=device,
    )


def load_sac(path, env: VecEnv, device: torch.device, buffer=None) -> TimedSAC:
    """A checkpoint's SAC on ``env``, with its replay buffer from ``buffer`` when given.

    Resuming starts new episodes: the buffer's unfinished last episode is cut there (SB3
    warns about it; here that is the intended behaviour)."""
    sac = TimedSAC.load(path, env=env, device=device)
    if buffer is not None:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "The last trajectory in the replay buffer")
            sac.load_replay_buffer(buffer)
    sac.update_seconds = 0.0
    return sac


def load_actor(path, device: torch.device) -> TimedSAC:
    """A checkpoint's SAC for acting only (no environment, an empty one-slot buffer)."""
    empty = {"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1}
    return TimedSAC.load(path, env=None, device=device, custom_objects=empty)

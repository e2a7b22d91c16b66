"""A trained RIG policy as a planner of `gap.planning.episodes`: one action per call.

The policy sees the VAE's posterior means of the current frame and of the task's goal
image and acts with SAC's mean action (deterministic). `gap eval` runs it with
``MPCConfig(replan_every=1)``, on the same trial seeds as the latent-MPC models.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gap.errors import GapError
from gap.models.registry import load_model
from gap.rig.checkpoint import latest_checkpoint
from gap.rig.latent import LatentCoder
from gap.rig.sac import load_actor
from gap.runs import CONFIG, read_json

RUN_MODEL = "rig"  # config.json's config.model of a RIG run


def is_rig_run(run: str | Path) -> bool:
    """Whether ``run`` is a RIG run directory (its config.json says so)."""
    path = Path(run) / CONFIG
    return path.is_file() and read_json(path).get("config", {}).get("model") == RUN_MODEL


class RigPolicy:
    """Acts in B environments at once: encode frames and goals in one batch, then SAC."""

    acts_per_step = True  # `gap eval` replans after every action
    name = RUN_MODEL

    def __init__(self, coder: LatentCoder, sac) -> None:
        self.coder, self.sac = coder, sac

    def act(self, frames: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """SAC's mean action (B, 4) for uint8 frames and goal images (B, 64, 64, 3)."""
        latents = self.coder.encode(np.concatenate([frames, goals]))
        count = len(frames)
        observation = {"achieved_goal": latents[:count], "desired_goal": latents[count:]}
        actions, _ = self.sac.predict(observation, deterministic=True)
        return np.asarray(actions, np.float32)

    def plan(self, envs, observations, starts, generator, history=None):
        """One action per environment, (B, 1, 4), and no predicted cost (zeros)."""
        frames = np.stack([o["observation"] for o in observations])
        goals = np.stack([o["desired_goal"] for o in observations])
        return self.act(frames, goals)[:, None], np.zeros(len(frames), np.float32)

    def predict_images(self, observation, start, actions, history=None) -> np.ndarray:
        """A policy predicts no frames."""
        return np.zeros((0, 64, 64, 3), np.uint8)


def load_rig_policy(run: str | Path, device: torch.device) -> RigPolicy:
    """The policy of a RIG run's latest checkpoint, with the VAE it was trained on."""
    run = Path(run)
    stored = read_json(run / CONFIG)
    checkpoint = latest_checkpoint(run)
    if checkpoint is None:
        raise GapError(f"{run} has no policy checkpoint yet; train it with `gap train`")
    vae = load_model(run / stored["vae"]["run"], device)  # relative: the run's own VAE
    return RigPolicy(LatentCoder(vae, device), load_actor(checkpoint.sac, device))

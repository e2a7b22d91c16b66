"""Run MPC episodes: plan H actions for B environments together, execute, replan.

The paper's protocol: plan 15 actions, execute them, replan once from the new image;
30 steps per episode. ``MPCConfig.replan_every`` < 15 executes only the first actions of
each plan before replanning (receding-horizon MPC, an option beyond the paper). Any planner
with ``plan(envs, observations, starts, generator, history)`` (latent, oracle, or a policy
that returns one action) runs here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class MPCConfig:
    """Episode protocol: ``episode_steps`` steps, replanning every ``replan_every`` (the
    last plan of an episode is cut at its end)."""

    replan_every: int = 15
    episode_steps: int = 30

    def __post_init__(self) -> None:
        for name in ("replan_every", "episode_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"MPCConfig.{name} must be a positive integer, got {value!r}")


@dataclass
class EpisodeRecord:
    """One trial's outcome; ``frames`` (goal | actual | predicted) only when recorded.

    ``distances`` holds every distance the task reports at the end (Task 2: each block's
    too); the first is the one success is judged on, ``final_distance``. ``successes``: the
    success under the task's other thresholds, by name (the door: the authors' code's).
    """

    seed: int
    success: bool
    planning_seconds: float
    distances: dict[str, float]
    successes: dict[str, bool] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def final_distance(self) -> float:
        return next(iter(self.distances.values()))


def trial_seed(seed: int, trial: int) -> int:
    """Reset seed of one trial: depends on (seed, trial) only, the same for every model."""
    return int(np.random.SeedSequence([seed, 7, trial]).generate_state(1)[0])


def run_episodes(
    envs, planner, seeds, config: MPCConfig, generator: torch.Generator, record: int = 0
) -> list[EpisodeRecord]:
    """Run one episode per environment (seeded with ``seeds``), planned as one batch.

    ``envs`` are unwrapped task envs (:class:`gap.envs.SawyerGoalEnv`). The first ``record``
    episodes keep (goal, actual, predicted) frame triples for videos; the others render only
    the frames a plan starts from (the physics is the same, the rest is not drawn).
    Planning time is the batch's wall time divided among its episodes.
    """
    resets = [env.reset(seed=int(seed)) for env, seed in zip(envs, seeds, strict=True)]
    observations = [observation for observation, _ in resets]
    infos = [info for _, info in resets]
    starts = np.stack([o["observation"] for o in observations])
    planning = 0.0
    frames: list[list[np.ndarray]] = [[] for _ in range(min(record, len(envs)))]
    executed = np.zeros((len(envs), 0, 4), np.float32)  # actions taken so far
    for done in range(0, config.episode_steps, config.replan_every):
        began = time.perf_counter()
        actions, _ = planner.plan(envs, observations, starts, generator, history=executed)
        planning += time.perf_counter() - began
        wanted = min(config.replan_every, config.episode_steps - done)
        step = actions[:, :wanted]
        if step.shape[1] < wanted:
            raise ValueError(
                f"the planner returned {actions.shape[1]} actions; replanning every "
                f"{config.replan_every} steps needs that many"
            )
        predictions = [
            planner.predict_images(observations[b], starts[b], step[b], executed[b])
            for b in range(len(frames))
        ]
        executed = np.concatenate([executed, step.astype(np.float32)], axis=1)
        for h in range(step.shape[1]):
            seen = h == step.shape[1] - 1  # the frame the next plan starts from
            for b, env in enumerate(envs):
                if seen or b < len(frames):
                    observations[b], _, _, _, infos[b] = env.step(actions[b, h])
                else:  # nobody looks at this frame: step the physics, skip the render
                    env.simulate(actions[b, h : h + 1])
            for b, episode_frames in enumerate(frames):
                predicted = predictions[b][h] if len(predictions[b]) else None
                episode_frames.append(_triple(observations[b], predicted))
    return [
        EpisodeRecord(
            seed=int(seed),
            success=bool(info["is_success"]),
            planning_seconds=planning / len(envs),
            distances={name: float(value) for name, value in info["distances"].items()},
            successes={name: bool(value) for name, value in info.get("successes", {}).items()},
            frames=frames[b] if b < len(frames) else [],
        )
        for b, (seed, info) in enumerate(zip(seeds, infos, strict=True))
    ]


def _triple(observation, predicted: np.ndarray | None) -> np.ndarray:
    """goal | actual | predicted side by side (a grey panel when there is no prediction)."""
    actual = observation["observation"]
    third = np.full_like(actual, 128) if predicted is None else predicted
    return np.concatenate([observation["desired_goal"], actual, third], axis=1)

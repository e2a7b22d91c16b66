"""Planners that score CEM candidates in the true simulator.

Each candidate sequence is replayed from a snapshot of the episode's simulator. The oracle
scores it by the true task distance at its end (no rendering): it bounds what any learned
model can reach with this planner, and checks that each task is solvable in 30 steps.
`SimulatorPlanner` with a ``frame_cost`` renders each candidate's final frame and scores the
frames with it instead (a pixel distance to the goal image, or a model's latent distance):
`gap diagnose` uses it to tell a weak cost from weak dynamics.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable

import numpy as np
import torch

from gap.envs import make_task_env
from gap.planning.cem import CEMConfig, cem

FrameCost = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""Maps final frames (B, N, 64, 64, 3), goal and start images (B, 64, 64, 3), all uint8, to
costs (B, N)."""


def pixel_frame_cost(frames: np.ndarray, goals: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Squared pixel distance (images in [0, 1]) of each final frame to its goal image."""
    difference = (frames.astype(np.float32) - goals[:, None].astype(np.float32)) / 255.0
    return np.square(difference).sum(axis=(-3, -2, -1))


def replay(env, snapshot, sequences: np.ndarray, render: bool):
    """Replay action sequences (N, H, 4) from ``snapshot``: final task costs (N,) and, with
    ``render``, final frames (N, 64, 64, 3) uint8 (else None)."""
    costs = np.empty(len(sequences))
    frames = np.empty((len(sequences), 64, 64, 3), np.uint8) if render else None
    for n, sequence in enumerate(sequences):
        env.set_sim_state(snapshot)
        costs[n] = env.simulate(sequence)
        if frames is not None:
            frames[n] = env.render()
    return costs, frames


_WORKER_ENV = None


def _start_worker(task: int, env_id: str) -> None:
    global _WORKER_ENV
    torch.set_num_threads(1)
    _WORKER_ENV = make_task_env(task, env_id)


def _replay_in_worker(job):
    snapshot, sequences, render = job
    return replay(_WORKER_ENV, snapshot, sequences, render)


class SimulatorPlanner:
    """Plans B problems at once with CEM, scoring candidates by simulation.

    Without ``frame_cost`` (the oracle) a candidate's cost is the true task distance at its
    end; with it, ``frame_cost`` of the rendered final frames. With ``workers`` > 1 the
    candidates are replayed in that many processes, each with its own copy of the task's
    environment (the results are the same as with one); call `close` when done.
    """

    def __init__(self, config: CEMConfig, frame_cost: FrameCost | None = None, workers: int = 1):
        self.config = config
        self.frame_cost = frame_cost
        self.workers = workers
        self._pool = None

    def _replay(self, envs, snapshots, candidates: np.ndarray, render: bool):
        if self.workers <= 1:
            done = [
                replay(env, snapshot, candidates[b], render)
                for b, (env, snapshot) in enumerate(zip(envs, snapshots, strict=True))
            ]
        else:
            if self._pool is None:
                context = multiprocessing.get_context("spawn")  # no OpenGL state crosses a fork
                scene = (envs[0].task, envs[0].env_id)
                self._pool = context.Pool(self.workers, _start_worker, scene)
            pieces = np.array_split(np.arange(candidates.shape[1]), self.workers)
            jobs = [(s, candidates[b, p], render) for b, s in enumerate(snapshots) for p in pieces]
            done = self._pool.map(_replay_in_worker, jobs)  # problem by problem, in order
        costs = np.concatenate([c for c, _ in done]).reshape(candidates.shape[:2])
        if not render:
            return costs, None
        frames = np.concatenate([f for _, f in done])
        return costs, frames.reshape(*candidates.shape[:2], *frames.shape[1:])

    def close(self) -> None:
        """Stop the worker processes (if any)."""
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def plan(
        self, envs, observations, starts: np.ndarray, generator: torch.Generator, history=None
    ):
        """CEM in the simulator (``history`` is not needed: the simulator has the state)."""
        snapshots = [env.get_sim_state() for env in envs]
        goals = np.stack([o["desired_goal"] for o in observations])

        def cost(actions: torch.Tensor) -> torch.Tensor:
            render = self.frame_cost is not None
            costs, frames = self._replay(envs, snapshots, actions.cpu().numpy(), render)
            if render:
                costs = self.frame_cost(frames, goals, starts)
            return torch.as_tensor(costs, dtype=actions.dtype)

        low = torch.full((4,), -1.0, dtype=torch.float64)
        try:
            result = cem(cost, low, -low, self.config, batch=len(envs), generator=generator)
        finally:
            for env, snapshot in zip(envs, snapshots, strict=True):
                env.set_sim_state(snapshot)
        return result.actions.numpy(), result.cost.numpy()

    def predict_images(self, observation, start, actions, history=None) -> np.ndarray:
        return np.zeros((0, 64, 64, 3), np.uint8)


class OraclePlanner(SimulatorPlanner):
    """CEM scored by the true task distance in the simulator."""

    def __init__(self, config: CEMConfig, workers: int = 1):
        super().__init__(config, workers=workers)

"""The oracle: the same CEM, with candidates scored in the true simulator.

Each candidate sequence is replayed from a snapshot of the episode's simulator (no
rendering) and scored by the true task distance at its end. It bounds what any learned
model can reach with this planner, and checks that each task is solvable in 30 steps.
"""

from __future__ import annotations

import numpy as np
import torch

from gap.planning.cem import CEMConfig, cem


class OraclePlanner:
    """Plans B problems at once with CEM, scoring candidates by simulation."""

    def __init__(self, config: CEMConfig):
        self.config = config

    def plan(self, envs, observations, starts: np.ndarray, generator: torch.Generator):
        snapshots = [env.get_sim_state() for env in envs]

        def cost(actions: torch.Tensor) -> torch.Tensor:
            candidates = actions.cpu().numpy()
            costs = np.empty(candidates.shape[:2])
            for b, (env, snapshot) in enumerate(zip(envs, snapshots, strict=True)):
                for n, sequence in enumerate(candidates[b]):
                    env.set_sim_state(snapshot)
                    costs[b, n] = env.simulate(sequence)
            return torch.as_tensor(costs, dtype=actions.dtype)

        low = torch.full((4,), -1.0, dtype=torch.float64)
        try:
            result = cem(cost, low, -low, self.config, batch=len(envs), generator=generator)
        finally:
            for env, snapshot in zip(envs, snapshots, strict=True):
                env.set_sim_state(snapshot)
        return result.actions.numpy(), result.cost.numpy()

    def predict_images(self, observation, start, actions) -> np.ndarray:
        return np.zeros((0, 64, 64, 3), np.uint8)

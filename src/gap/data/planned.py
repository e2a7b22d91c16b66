"""Episodes planned by a trained model: data aggregation, an option beyond the paper.

The paper trains on random-policy data only. A planner then drives the learned dynamics
into states and action sequences that random data rarely show, and CEM finds where the
model is wrong in its favour. Planned episodes put those sequences into the data (the
iteration of PlaNet, PETS and "agnostic system identification"): from each data reset,
the model plans toward a frame that the uniform random policy reached from the same
start in the same number of steps, so no task, reward or true state enters the goals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gap.planning.cem import CEMConfig

GOAL_STREAM = 1  # the goal proposal's random stream, apart from anything else of an episode


@dataclass(frozen=True)
class PlannedPolicy:
    """Which model plans the episodes, and how (the `gap eval` options of the same names)."""

    run: str
    replan_every: int = 3
    cost: str = "latent-ramp"


def reached_frame(env, rng: np.random.Generator, steps: int) -> np.ndarray:
    """The frame the uniform random policy reaches in ``steps`` steps from the env's state;
    the state is restored afterwards."""
    snapshot = env.get_sim_state()
    env.simulate(rng.uniform(-1.0, 1.0, size=(steps, 4)))
    frame = env.render()
    env.set_sim_state(snapshot)
    return frame


def planned_episodes(envs, seeds, steps: int, policy: PlannedPolicy, flat_state) -> list[dict]:
    """One planned episode per env (reset with ``seeds``), planned together as one batch;
    dicts as `gap.data.collect.collect_episode` returns them."""
    from gap.experiments.evaluate import build_planner

    planner, _ = build_planner(policy.run, False, "cpu", CEMConfig(), cost=policy.cost)
    resets = [env.reset(seed=int(seed)) for env, seed in zip(envs, seeds, strict=True)]
    frames = [[observation["observation"]] for observation, _ in resets]
    states = [[flat_state(info["state"])] for _, info in resets]
    goals = [
        reached_frame(env, np.random.default_rng([int(seed), GOAL_STREAM]), steps)
        for env, seed in zip(envs, seeds, strict=True)
    ]
    starts = np.stack([episode[0] for episode in frames])
    generator = torch.Generator().manual_seed(int(seeds[0]))
    executed = np.zeros((len(envs), 0, 4), np.float32)
    for done in range(0, steps, policy.replan_every):
        observations = [
            {"observation": episode[-1], "desired_goal": goal}
            for episode, goal in zip(frames, goals, strict=True)
        ]
        plan, _ = planner.plan(envs, observations, starts, generator, history=executed)
        chunk = np.asarray(plan[:, : min(policy.replan_every, steps - done)], np.float32)
        for b, env in enumerate(envs):
            for action in chunk[b]:
                observation, _, _, _, info = env.step(action)
                frames[b].append(observation["observation"])
                states[b].append(flat_state(info["state"]))
        executed = np.concatenate([executed, chunk], axis=1)
    return [
        {
            "seed": np.int64(seed),
            "frames": np.stack(frames[b]),
            "actions": executed[b],
            "states": {k: np.stack([s[k] for s in states[b]]) for k in states[b][0]},
        }
        for b, seed in enumerate(seeds)
    ]

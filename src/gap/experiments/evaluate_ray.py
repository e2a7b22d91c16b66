"""`gap eval --ray ADDRESS`: the evaluation's batches spread over Ray actors.

One actor per CPU loads the planner once (the checkpoint travels in the object store, so no
shared filesystem is needed) and plans whole batches of trials. The CEM generator's state at
the start of each batch is found by replaying the local loop's draws without planning, so
every trial sees the same random numbers as in a local run (`gap.experiments.evaluate`).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch

from gap.envs import make_task_env
from gap.errors import GapError
from gap.experiments.evaluate import (
    batch_seeds,
    build_planner,
    summarise,
    trial_bar,
    validate,
    write_outputs,
)
from gap.planning.cem import cem, make_generator
from gap.planning.episodes import run_episodes
from gap.rig.policy import is_rig_run
from gap.runs import CHECKPOINT, model_file
from gap.scaleout.ray_cluster import RETRIES, cluster, cpus, get
from gap.scaleout.threads import set_threads


@dataclass(frozen=True)
class PlannerSpec:
    """What `build_planner` builds on each worker."""

    run: str | None
    oracle: bool
    device: str = "auto"
    precision: str = "fp32"
    cost: str = "latent"
    iteration: int | None = None  # the run's weight snapshot to plan with (None: its checkpoint)


class _EvalWorker:
    """One planner and one batch of task environments, kept for every batch it plans."""

    def __init__(self, spec: PlannerSpec, checkpoint: bytes | None, config) -> None:
        set_threads(1)
        run = None
        if checkpoint is not None:  # the driver's run, rebuilt here
            self._folder = tempfile.TemporaryDirectory(prefix="gap-eval-")
            run = self._folder.name
            (Path(run) / CHECKPOINT).write_bytes(checkpoint)
        self.planner, self.name = build_planner(
            run, spec.oracle, spec.device, config.cem, spec.precision, spec.cost
        )
        self.envs = [make_task_env(config.task, config.env_id) for _ in batch_seeds(config)[0]]
        self.mpc = config.mpc

    def planner_name(self) -> str:
        return self.name

    def run_batch(self, index: int, seeds: list[int], state, record: int):
        generator = torch.Generator()
        generator.set_state(state)
        envs = self.envs[: len(seeds)]
        return index, run_episodes(envs, self.planner, seeds, self.mpc, generator, record=record)


def _zero_cost(actions: torch.Tensor) -> torch.Tensor:
    return actions.new_zeros(actions.shape[:2])


def batch_generator_states(config, oracle: bool) -> list:
    """The CEM generator's state at the start of each batch of `evaluate`'s loop.

    The local loop shares one generator across its batches. The draws of a batch depend only
    on its size and the CEM settings (one `cem` call per plan), so CEM with a zero cost on
    the planner's action box (float64 for the oracle, float32 for latent MPC) draws the
    same numbers without planning."""
    generator = make_generator(config.seed)
    low = torch.full((4,), -1.0, dtype=torch.float64 if oracle else torch.float32)
    plans = len(range(0, config.mpc.episode_steps, config.mpc.replan_every))
    states = []
    for seeds in batch_seeds(config):
        states.append(generator.get_state())
        for _ in range(plans):
            cem(_zero_cost, low, -low, config.cem, batch=len(seeds), generator=generator)
    return states


def evaluate(
    address: str,
    spec: PlannerSpec,
    config,
    out: Path,
    progress: bool = True,
    source: dict | None = None,
):
    """`gap.experiments.evaluate.evaluate` with the batches spread over Ray actors: the same
    trials, seeds and outputs (only the planning times differ)."""
    validate(config)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = None
    if not spec.oracle:
        if spec.run is None:
            raise GapError("give --run RUN_DIR (a trained model) or --oracle")
        if is_rig_run(spec.run):  # its policy is a folder of SB3 files, not one checkpoint
            raise GapError(f"{spec.run} is a RIG run: evaluate it without --ray")
        file = model_file(Path(spec.run), spec.iteration)  # the worker's copy is its checkpoint
        if not file.is_file():
            raise GapError(f"no checkpoint at {file}")
        checkpoint = file.read_bytes()
    batches = batch_seeds(config)
    states = batch_generator_states(config, spec.oracle)
    with cluster(address) as ray:
        from ray.util import ActorPool

        worker = ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(_EvalWorker)
        shared = ray.put(checkpoint)
        actors = [worker.remote(spec, shared, config) for _ in range(min(len(batches), cpus(ray)))]
        name = get(ray, actors[0].planner_name.remote())
        jobs = [
            (index, seeds, states[index], max(0, config.videos - index * len(batches[0])))
            for index, seeds in enumerate(batches)
        ]
        results: dict[int, list] = {}
        with trial_bar(config, f"{name} (ray)", progress) as bar:
            pool = ActorPool(actors)
            for index, records in pool.map_unordered(lambda a, job: a.run_batch.remote(*job), jobs):
                results[index] = records
                bar.update(len(records))
        for actor in actors:
            ray.kill(actor)
    records = [record for index in sorted(results) for record in results[index]]
    summary = summarise(records, config.task, name)
    write_outputs(records, summary, config, out, source)
    return summary

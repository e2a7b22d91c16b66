"""Ray for `--ray ADDRESS` on `gap collect`, `gap eval` and `gap reproduce`.

ADDRESS is ``auto`` (the cluster this node belongs to, after ``ray start``), ``local`` (a
cluster started inside this process) or ``host:port`` of a head node. Ray is imported on the
first call only, so the library works without the ``gap[ray]`` extra. Every task sets its
torch and OpenMP threads to the one CPU it asks for.

- Collection: one task per shard, seeded from (seed, episode) as locally; the shards come
  back here and are written into the same crash-safe folder (`gap.data.collect`).
- Evaluation: one actor per CPU loads the planner once (the checkpoint travels in the
  object store, so no shared filesystem is needed) and plans whole batches of trials. The
  CEM generator's state at the start of each batch is found by replaying the local loop's
  draws without planning, so every trial sees the same random numbers as in a local run.
- Any list of jobs (`fan_out`): `gap reproduce` runs each training, Experiment 1 and each
  evaluation as a task; a training asks for a GPU when the cluster has them. A task whose
  worker dies is retried (3 times) and a training then resumes from its checkpoint. These
  tasks read and write the run folder, which must be on a filesystem every node sees.
"""

from __future__ import annotations

import contextlib
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from gap.errors import GapError
from gap.scaleout.threads import set_threads

RETRIES = 3  # reruns of a task whose worker or node died
WORKER_ENV = {"OMP_NUM_THREADS": "1"}  # every task asks for one CPU


def _import_ray():
    try:
        import ray
    except ImportError:
        raise GapError(
            "--ray needs the ray package: pip install 'goal-aware-prediction[ray]'"
        ) from None
    return ray


def _check_reachable(address: str) -> None:
    """Fail fast, in one line, on a host:port that nothing listens on."""
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        raise GapError(f"--ray {address!r}: give auto, local or HOST:PORT of a Ray head node")
    try:
        socket.create_connection((host.removeprefix("ray://") or "127.0.0.1", int(port)), 5).close()
    except OSError as error:
        raise GapError(f"cannot reach a Ray cluster at {address}: {error}") from None


@contextlib.contextmanager
def cluster(address: str) -> Iterator[Any]:
    """Ray, connected to the cluster at ``address`` for the block (stopping a ``local`` one
    after); a connection that is already open is used as it is."""
    ray = _import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address not in ("auto", "local"):
        _check_reachable(address)
    try:
        ray.init(
            address=None if address == "local" else address,
            include_dashboard=False,
            log_to_driver=False,  # the workers' own bars and prints: one bar for the fan-out
            runtime_env={"env_vars": WORKER_ENV},
        )
    except (ConnectionError, RuntimeError, ValueError) as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise GapError(f"cannot reach a Ray cluster at {address!r}: {reason}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _get(ray, ref):
    """``ray.get`` that reports a task's GapError as that one line."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as error:
        if isinstance(error.cause, GapError):
            raise GapError(str(error.cause)) from None
        raise


# ---- collection ------------------------------------------------------------------------------


def _collect_task(env: str, seed: int, start: int, stop: int, steps: int, layout: str):
    from gap.data.collect import collect_shard

    set_threads(1)
    return start, collect_shard(env, seed, start, stop, steps, layout)


def collect_shards(address: str, jobs: Sequence[tuple[str, int, int, int, int, str]]) -> Iterator:
    """(first episode, arrays) of each shard ``(env, seed, start, stop, steps, layout)``, as they
    finish (at most two per CPU in flight, so results do not pile up here)."""
    with cluster(address) as ray:
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_collect_task)
        queue, pending = list(jobs), []
        limit = 2 * _cpus(ray)
        while queue or pending:
            while queue and len(pending) < limit:
                pending.append(task.remote(*queue.pop(0)))
            done, pending = ray.wait(pending, num_returns=1)
            yield _get(ray, done[0])


# ---- evaluation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannerSpec:
    """What `gap.experiments.evaluate.build_planner` builds on each worker."""

    run: str | None
    oracle: bool
    device: str = "auto"
    precision: str = "fp32"
    cost: str = "latent"
    iteration: int | None = None  # the run's weight snapshot to plan with (None: its checkpoint)


class _EvalWorker:
    """One planner and one batch of task environments, kept for every batch it plans."""

    def __init__(self, spec: PlannerSpec, checkpoint: bytes | None, config) -> None:
        import torch  # noqa: F401  (imported first so that its thread count is set here)

        from gap.envs import make_task_env
        from gap.experiments.evaluate import build_planner

        set_threads(1)
        run = None
        if checkpoint is not None:  # the driver's run, rebuilt here
            self._folder = tempfile.TemporaryDirectory(prefix="gap-eval-")
            run = self._folder.name
            (Path(run) / "checkpoint.pt").write_bytes(checkpoint)
        self.planner, self.name = build_planner(
            run, spec.oracle, spec.device, config.cem, spec.precision, spec.cost
        )
        self.envs = [
            make_task_env(config.task, config.env_id)
            for _ in range(min(config.batch, config.trials))
        ]
        self.mpc = config.mpc

    def planner_name(self) -> str:
        return self.name

    def run_batch(self, index: int, seeds: list[int], state, record: int):
        import torch

        from gap.planning.episodes import run_episodes

        generator = torch.Generator()
        generator.set_state(state)
        envs = self.envs[: len(seeds)]
        return index, run_episodes(envs, self.planner, seeds, self.mpc, generator, record=record)


def _zero_cost(actions):
    return actions.new_zeros(actions.shape[:2])


def batch_generator_states(config, oracle: bool) -> list:
    """The CEM generator's state at the start of each batch of `evaluate`'s loop.

    The local loop shares one generator across its batches. The draws of a batch depend only
    on its size and the CEM settings (one `cem` call per plan), so CEM with a zero cost on
    the planner's action box (float64 for the oracle, float32 for latent MPC) draws the
    same numbers without planning."""
    import torch

    from gap.planning.cem import cem, make_generator

    generator = make_generator(config.seed)
    low = torch.full((4,), -1.0, dtype=torch.float64 if oracle else torch.float32)
    plans = len(range(0, config.mpc.episode_steps, config.mpc.replan_every))
    batch = min(config.batch, config.trials)
    states = []
    for first in range(0, config.trials, batch):
        states.append(generator.get_state())
        size = min(batch, config.trials - first)
        for _ in range(plans):
            cem(
                lambda a: a.new_zeros(a.shape[:2]),
                low,
                -low,
                config.cem,
                batch=size,
                generator=generator,
            )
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
    from gap.experiments.evaluate import summarise, trial_seed, validate, write_outputs

    validate(config)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = None
    if not spec.oracle:
        if spec.run is None:
            raise GapError("give --run RUN_DIR (a trained model) or --oracle")
        from gap.rig.policy import is_rig_run

        if is_rig_run(spec.run):  # its policy is a folder of SB3 files, not one checkpoint
            raise GapError(f"{spec.run} is a RIG run: evaluate it without --ray")
        from gap.training.checkpoint import model_file

        file = model_file(Path(spec.run), spec.iteration)  # the worker's copy is its checkpoint
        if not file.is_file():
            raise GapError(f"no checkpoint at {file}")
        checkpoint = file.read_bytes()
    batch = min(config.batch, config.trials)
    firsts = range(0, config.trials, batch)
    states = batch_generator_states(config, spec.oracle)
    with cluster(address) as ray:
        from ray.util import ActorPool

        worker = ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(_EvalWorker)
        shared = ray.put(checkpoint)
        actors = [worker.remote(spec, shared, config) for _ in range(min(len(firsts), _cpus(ray)))]
        name = _get(ray, actors[0].planner_name.remote())
        jobs = [
            (
                index,
                [
                    trial_seed(config.seed, t)
                    for t in range(first, min(first + batch, config.trials))
                ],
                states[index],
                max(0, config.videos - first),
            )
            for index, first in enumerate(firsts)
        ]
        results: dict[int, list] = {}
        with tqdm(
            total=config.trials,
            desc=f"task {config.task} {name} (ray)",
            unit="trial",
            disable=not progress,
        ) as bar:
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


# ---- any jobs (the reproduction's runs) ------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """``fn(*args)`` as one Ray task; ``gpu``: ask for a GPU when the cluster has them."""

    name: str
    fn: Callable[..., Any]
    args: tuple
    gpu: bool = False


def _run_job(fn: Callable[..., Any], args: tuple) -> tuple[Any, float]:
    set_threads(1)
    began = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - began


def fan_out(address: str, jobs: Sequence[Job], desc: str) -> dict[str, tuple[Any, float]]:
    """Run every job as a Ray task (retried when its worker dies) under one progress bar;
    ``{name: (result, seconds)}``."""
    if not jobs:
        return {}
    with cluster(address) as ray:
        gpus = ray.cluster_resources().get("GPU", 0) >= 1
        task = ray.remote(max_retries=RETRIES)(_run_job)
        pending = {
            task.options(num_cpus=1, num_gpus=1 if job.gpu and gpus else 0).remote(
                job.fn, job.args
            ): job.name
            for job in jobs
        }
        results = {}
        with tqdm(total=len(jobs), desc=desc, unit="run") as bar:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                results[pending.pop(done[0])] = _get(ray, done[0])
                bar.update(1)
    return results

"""Ray for `--ray ADDRESS`: connecting to a cluster and running jobs on it.

ADDRESS is ``auto`` (the cluster this node belongs to, after ``ray start``), ``local`` (a
cluster started inside this process) or ``host:port`` of a head node; Ray is imported on the
first call only. `fan_out` runs each job (`gap reproduce`'s trainings, Experiment 1 and
evaluations) as a task of one CPU, a training with a GPU where the cluster has them; a task
whose worker dies is retried, and a training resumes from its checkpoint. They share the run
folder, which must be on a filesystem every node sees (docs/benchmarks.md, "Scale-out").
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from gap.errors import GapError
from gap.scaleout.threads import set_threads

RETRIES = 3  # reruns of a task whose worker or node died
WORKER_ENV = {"OMP_NUM_THREADS": "1"}  # every task asks for one CPU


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
    try:
        import ray
    except ImportError:
        raise GapError(
            "--ray needs the ray package: pip install 'goal-aware-prediction[ray]'"
        ) from None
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


def cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def get(ray, ref):
    """``ray.get`` that reports a task's GapError as that one line."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as error:
        if isinstance(error.cause, GapError):
            raise GapError(str(error.cause)) from None
        raise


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
                results[pending.pop(done[0])] = get(ray, done[0])
                bar.update(1)
    return results

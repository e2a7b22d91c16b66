"""Data-parallel training over N processes with torch.distributed (`gap train --nproc N`).

`spawn` starts N ranks with torch.multiprocessing, joined in one process group over
127.0.0.1 (NCCL on CUDA, one GPU per rank; Gloo on CPU). Every rank draws the same global
batch from the same generator and trains on its 1/N share through DistributedDataParallel,
which averages the gradients, so a step sees the whole global batch as in one process. Rank 0
alone writes the checkpoint, TensorBoard and the metrics; the checkpoint holds the plain
model, so single- and multi-process runs resume each other's run directories. A stop request
(Ctrl-C, SIGTERM) on any rank stops every rank at the same iteration, after rank 0's save.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch.multiprocessing.spawn import ProcessException
from torch.nn.parallel import DistributedDataParallel

from gap.errors import GapError
from gap.models.base import LossOutput
from gap.scaleout.threads import share_threads
from gap.training.runtime import resolve_device


def check_nproc(nproc: int, device: str) -> None:
    """Refuse a process count that cannot run here, with one clear line."""
    if nproc < 1:
        raise GapError(f"--nproc must be at least 1, got {nproc}")
    wants_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
    if nproc > 1 and wants_cuda and nproc > torch.cuda.device_count():
        raise GapError(
            f"--nproc {nproc} needs {nproc} GPUs, but this machine has {torch.cuda.device_count()}"
        )


class _Loss(torch.nn.Module):
    """``model.loss`` as a forward pass, so that DistributedDataParallel can wrap it."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, *args: Any, **kwargs: Any):
        out = self.model.loss(*args, **kwargs)
        return out.total, out.terms


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in the group: rank ``rank`` of ``world_size``."""

    rank: int
    world_size: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def data_parallel(self, model: torch.nn.Module) -> Callable[..., Any]:
        """A callable like ``model.loss`` whose backward averages gradients over the ranks.

        Unused parameters are expected: at horizon 0 the dynamics takes no part."""
        wrapped = DistributedDataParallel(
            _Loss(model), find_unused_parameters=True, broadcast_buffers=False
        )

        def loss(*args: Any, **kwargs: Any) -> LossOutput:
            total, terms = wrapped(*args, **kwargs)
            return LossOutput(total, terms)

        return loss

    def shard(self, batch: Any) -> Any:
        """This rank's contiguous 1/N of a batch dataclass (every field split on dim 0)."""
        size = len(batch.episode) // self.world_size
        part = slice(self.rank * size, (self.rank + 1) * size)
        return replace(batch, **{f.name: getattr(batch, f.name)[part] for f in fields(batch)})

    def reseed(self, generator: torch.Generator, seed: int, iteration: int) -> None:
        """Ranks other than 0 draw their own posterior noise (rank 0 keeps the stored one)."""
        if not self.is_main:
            state = np.random.SeedSequence([seed, self.rank, iteration]).generate_state(1)[0]
            generator.manual_seed(int(state))

    def any_stop(self, requested: bool, device: torch.device) -> bool:
        """Whether any rank asked to stop: all stop at the same iteration boundary."""
        flag = torch.tensor([float(requested)], device=device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item())

    @contextlib.contextmanager
    def main_first(self) -> Iterator[None]:
        """Rank 0 runs the block first (it prepares the run directory), the others after."""
        if not self.is_main:
            dist.barrier()
        yield
        if self.is_main:
            dist.barrier()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _rank_main(rank, world_size, port, cuda, messages, fn, args) -> None:
    share_threads(world_size)
    if cuda:
        torch.cuda.set_device(rank)
    dist.init_process_group(
        "nccl" if cuda else "gloo",
        init_method=f"tcp://127.0.0.1:{port}",
        rank=rank,
        world_size=world_size,
    )
    context = DistributedContext(rank, world_size)
    try:
        result = fn(context, *args)
        if context.is_main:
            messages.put(("result", result))
    except GapError as error:
        messages.put(("error", str(error)))
        raise
    finally:
        dist.destroy_process_group()


def spawn(nproc: int, device: str, fn: Callable[..., Any], *args: Any) -> Any:
    """Run ``fn(context, *args)`` on ``nproc`` ranks; returns rank 0's result.

    A GapError on any rank is raised here with its message. Ctrl-C or SIGTERM (here or on
    a rank) stops the ranks at one iteration boundary, rank 0 saving first, and then raises
    KeyboardInterrupt here.
    """
    cuda = resolve_device(device).type == "cuda"
    context = mp.get_context("spawn")
    messages = context.SimpleQueue()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    processes = mp.start_processes(
        _rank_main,
        args=(nproc, _free_port(), cuda, messages, fn, args),
        nprocs=nproc,
        join=False,
        start_method="spawn",
    )
    interrupted = False
    try:
        while True:
            try:
                if processes.join():
                    break
            except KeyboardInterrupt:
                interrupted = True
                os.kill(processes.processes[0].pid, signal.SIGTERM)
    except ProcessException:
        while not messages.empty():
            kind, payload = messages.get()
            if kind == "error":
                raise GapError(payload) from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    while not interrupted and not messages.empty():
        kind, payload = messages.get()
        if kind == "result":
            return payload
    raise KeyboardInterrupt  # the ranks stopped at a stop request, rank 0's checkpoint saved

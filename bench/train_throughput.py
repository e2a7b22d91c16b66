"""Training throughput of the paper's network: the trainer's path against plain fp32 eager.

For each horizon H it prints ms per iteration, samples/s and achieved GFLOP/s (the FLOPs of
one real forward + backward, counted by torch's FlopCounterMode), for

- ``fp32 eager``: the plain path (float32, NCHW-contiguous tensors, default Adam), the bar;
- ``trainer``: what `gap train` runs (`Trainer.train_step`: batch sampling from the
  in-memory dataset, bf16 autocast where the hardware has bf16, channels-last, fused Adam),

with the matmul peak of the trainer's precision measured in the same run (bf16 only where the
hardware has it: emulated, one product takes minutes), the trainer's speed-up over the bar
(the target is at least 2x on bf16 hardware), its fraction of that peak (the aim is 50 %),
and the share of an iteration spent sampling the batch (the target is under 10 %).

    .venv/bin/python bench/train_throughput.py [--model gap] [--horizons 0 5 15] [--device cpu]
        [--preset paper|quick|authors] [--start-offsets random|every]

``--preset quick`` times the quick objective (latent consistency on 3 steps, decoded h = 0
only, residual dynamics, 8 past actions) instead of the paper's; ``--preset authors`` the
authors' objective with one random start offset per chunk, and ``--start-offsets every``
every offset of each chunk (the paper preset's: 30 - H rollouts per chunk). ``--compile`` adds a row
``compiled``: the trainer's step with its loss (forward and backward) under
``torch.compile``, one graph per horizon, its compile time printed beside it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from gap.data.dataset import Dataset
from gap.models.base import LossInputs
from gap.models.registry import MODEL_NAMES, build_model
from gap.training.batches import to_device
from gap.training.presets import PRESETS
from gap.training.runtime import cpu_name, native_bf16
from gap.training.trainer import Trainer


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device, iterations: int, warmup: int) -> float:
    """Median seconds per call of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    synchronize(device)
    times = []
    for _ in range(iterations):
        started = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def matmul_peak(dtype: torch.dtype, device: torch.device, size: int) -> float:
    """GFLOP/s of a large square matmul."""
    a = torch.randn(size, size, device=device).to(dtype)
    b = torch.randn(size, size, device=device).to(dtype)
    seconds = timed(lambda: torch.mm(a, b), device, iterations=5, warmup=2)
    return 2 * size**3 / seconds / 1e9


def sample_window(trainer: Trainer, horizon: int) -> int:
    """The actions a sample holds: a whole chunk's with every start offset, as the trainer."""
    if trainer.config.start_offsets == "every":
        return trainer.config.chunk_length - 1
    return trainer.model.actions_needed(horizon)


def step_flops(trainer: Trainer, horizon: int) -> int:
    """FLOPs of one forward + backward of the real model at this horizon and batch size."""
    model, config = trainer.model, trainer.config
    window = sample_window(trainer, horizon)
    batch = to_device(
        trainer.sampler.sample(config.batch_size, window, np.random.default_rng(0)),
        trainer.runtime.device,
    )
    every = config.start_offsets == "every"
    with FlopCounterMode(display=False) as counter:
        out = model.loss(
            LossInputs(
                batch.frames, batch.actions, batch.goal, batch.start, horizon, every_offset=every
            )
        )
        out.total.backward()
    model.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def plain_fp32_step(model, optimizer, batch, horizon, every_offset=False):
    """One iteration of the naive path: contiguous fp32 tensors, no autocast."""

    def step():
        out = model.loss(
            LossInputs(batch[0], batch[1], batch[2], batch[3], horizon, every_offset=every_offset)
        )
        optimizer.zero_grad(set_to_none=True)
        out.total.backward()
        optimizer.step()

    return step


def compiled_seconds(trainer: Trainer, horizon: int, iterations: int, warmup: int):
    """The trainer's own step with the model's loss compiled for this horizon: the seconds
    of the first (compiling) step and the median seconds per step after it."""
    model = trainer.model
    model.loss = torch.compile(model.loss, dynamic=False)  # shadows the method on this instance
    try:
        started = time.perf_counter()
        trainer.train_step(horizon)
        compiling = time.perf_counter() - started
        return compiling, timed(
            lambda: trainer.train_step(horizon), trainer.runtime.device, iterations, warmup
        )
    finally:
        del model.loss  # the eager method again for the next horizon


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="gap", choices=MODEL_NAMES)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--horizons", type=int, nargs="+", default=[0, 5, 15])
    parser.add_argument("--iterations", type=int, default=10, help="timed iterations per case")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--matmul-size", type=int, default=4096)
    parser.add_argument("--preset", default="paper", choices=("paper", "quick", "authors"))
    parser.add_argument(
        "--start-offsets",
        choices=("random", "every"),
        help="one random start offset per chunk, or every one (default: the preset's)",
    )
    parser.add_argument("--skip-plain", action="store_true", help="skip the fp32 eager bar")
    parser.add_argument("--compile", action="store_true", help="also time a compiled loss")
    args = parser.parse_args()

    device = torch.device(args.device)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {device}")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()
    print(f"machine: {name}")
    fp32_peak = matmul_peak(torch.float32, device, args.matmul_size)
    if native_bf16(device):
        peak_name, peak = "bf16", matmul_peak(torch.bfloat16, device, args.matmul_size)
    else:  # emulated bf16 takes minutes per product and is not what the trainer runs
        peak_name, peak = "fp32", fp32_peak
    print(f"matmul {args.matmul_size}^2: fp32 {fp32_peak:.0f} GFLOP/s, {peak_name} {peak:.0f}")

    rng = np.random.default_rng(0)  # the step's cost does not depend on what the frames show
    dataset = Dataset(
        env_id="gap/Blocks-v0",
        frames=rng.integers(0, 256, size=(40, 51, 64, 64, 3), dtype=np.uint8),
        actions=rng.uniform(-1, 1, size=(40, 50, 4)).astype(np.float32),
    )
    config = replace(
        PRESETS[args.preset](args.model),
        batch_size=args.batch_size,
        device=args.device,
        eval_samples=8,
    ).with_overrides(start_offsets=args.start_offsets)
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(config, dataset, run_dir, progress=False)
        print(
            f"model {args.model}, {args.preset} objective, batch {args.batch_size},"
            f" {config.start_offsets} start offsets,"
            f" trainer precision"
            f" {trainer.runtime.precision}, channels-last, fused Adam"
        )
        header = (
            f"{'H':>3} {'path':<11} {'ms/it':>8} {'samples/s':>10} {'GFLOP/it':>9}"
            f" {'GFLOP/s':>8} {'vs bar':>7} {'% ' + peak_name + ' peak':>11} {'sampling':>9}"
        )
        print(header)
        torch.manual_seed(0)
        plain = build_model(args.model, config.model_config).to(device)
        plain_optimizer = torch.optim.Adam(plain.parameters(), lr=config.lr, eps=config.adam_eps)
        for horizon in args.horizons:
            horizon = min(horizon, trainer.max_horizon)
            window = sample_window(trainer, horizon)
            flops = step_flops(trainer, horizon)
            rows = []
            bar_seconds = None
            if not args.skip_plain:
                host = trainer.sampler.sample(args.batch_size, window, np.random.default_rng(1))
                b = to_device(host, device)
                tensors = [
                    t.contiguous() for t in (b.frames, b.actions, b.goal, b.start)
                ]  # plain NCHW
                every = config.start_offsets == "every"
                step = plain_fp32_step(plain, plain_optimizer, tensors, horizon, every)
                bar_seconds = timed(step, device, args.iterations, args.warmup)
                rows.append(("fp32 eager", bar_seconds, None))
            seconds = timed(
                lambda h=horizon: trainer.train_step(h), device, args.iterations, args.warmup
            )
            sample_seconds = timed(
                lambda w=window: to_device(
                    trainer.sampler.sample(args.batch_size, w, trainer.rng), device
                ),
                device,
                args.iterations * 3,
                args.warmup,
            )
            rows.append(("trainer", seconds, sample_seconds / seconds))
            if args.compile:
                compiling, compiled = compiled_seconds(
                    trainer, horizon, args.iterations, args.warmup
                )
                print(f"{horizon:>3} compiling the loss took {compiling:.0f} s")
                rows.append(("compiled", compiled, sample_seconds / compiled))
            for path, secs, sampling in rows:
                achieved = flops / secs / 1e9
                speedup = f"{bar_seconds / secs:.2f}x" if bar_seconds else "-"
                share = f"{100 * sampling:.1f} %" if sampling is not None else "-"
                print(
                    f"{horizon:>3} {path:<11} {1000 * secs:>8.1f} {args.batch_size / secs:>10.0f}"
                    f" {flops / 1e9:>9.1f} {achieved:>8.0f} {speedup:>7}"
                    f" {100 * achieved / peak:>10.0f}% {share:>9}"
                )
    print(
        f"targets: trainer >= 2x the fp32 eager bar (bf16 hosts); aim 50 % of the {peak_name}"
        " matmul peak;"
        " sampling < 10 % of an iteration"
    )


if __name__ == "__main__":
    main()

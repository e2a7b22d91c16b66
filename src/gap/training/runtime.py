"""Device and numeric precision: the one place that knows CPU from CUDA.

The fast path is bf16 autocast with channels-last memory for the convolutions (the loss and
the latent statistics stay float32). "auto" takes it where the hardware computes bf16
natively (CUDA with bf16, or a CPU with AVX512-BF16 / AMX), and plain float32 elsewhere,
where bf16 would be emulated and slower. docs/models.md shows that the loss curves match.
"""

from __future__ import annotations

import contextlib
import platform
from dataclasses import dataclass

import torch

from gap.errors import GapError


@dataclass(frozen=True)
class Runtime:
    device: torch.device
    precision: str  # "fp32" or "bf16"

    def autocast(self) -> contextlib.AbstractContextManager:
        if self.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def describe(self) -> dict[str, str | int]:
        info: dict[str, str | int] = {
            "device": str(self.device),
            "precision": self.precision,
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            # the CPU and the kernels torch picks for it: the same seed trains a different
            # model on another kind of CPU (docs/models.md), so a run says where it ran
            "cpu": cpu_name(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        }
        if self.device.type == "cuda":
            info["gpu"] = torch.cuda.get_device_name(self.device)
        return info


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux)."""
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise GapError("--device cuda was asked for, but this torch build sees no CUDA GPU")
    if name not in ("cpu", "cuda"):
        raise GapError(f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device(name)


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 matrix products in hardware."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, check, lambda: False)() for check in checks)


def resolve_runtime(device: str, precision: str) -> Runtime:
    resolved = resolve_device(device)
    if precision == "auto":
        precision = "bf16" if native_bf16(resolved) else "fp32"
    if precision not in ("fp32", "bf16"):
        raise GapError(f"unknown precision {precision!r}; use auto, fp32 or bf16")
    if resolved.type == "cuda":
        torch.backends.cudnn.benchmark = True
    return Runtime(resolved, precision)

"""Each worker process takes its share of the cores for torch and OpenMP.

Two 2-thread torch processes on 2 cores were measured 10-60x slower than one: threads
spin-wait for cores the other process holds.
"""

from __future__ import annotations

import os
import sys


def set_threads(threads: int) -> int:
    """Use ``threads`` threads in torch (when imported) and in OpenMP pools started later."""
    threads = max(1, int(threads))
    os.environ["OMP_NUM_THREADS"] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    return threads


def share_threads(processes: int) -> int:
    """One of ``processes`` workers on this machine: its share of the cores this process may
    run on (at least 1)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return set_threads((cores or 1) // max(1, processes))

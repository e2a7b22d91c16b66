"""Clean stops on Ctrl-C and SIGTERM, shared by every long-running trainer."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any


class TrainingInterrupted(KeyboardInterrupt):
    """Raised after a stop request (Ctrl-C, SIGTERM) once the checkpoint is safely written."""


def stopped(reason: str | None, where: str) -> TrainingInterrupted:
    """Say on stderr that a run stopped at ``where`` ("iteration N", "step N") with its
    checkpoint saved; returns the exception to raise."""
    print(
        f"stopped ({reason}) at {where}; checkpoint saved. Re-run the same command to resume.",
        file=sys.stderr,
    )
    return TrainingInterrupted()


@contextlib.contextmanager
def stop_signals(request: Callable[[str], None], stopping: Callable[[], bool]) -> Iterator[None]:
    """While inside, Ctrl-C and SIGTERM call ``request(signal name)`` so that the caller stops
    at its next step; a second Ctrl-C, once ``stopping()`` is true, interrupts at once.

    Off the main thread, where Python cannot install signal handlers, it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if stopping() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        request(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)

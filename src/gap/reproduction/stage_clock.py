"""The wall time of each stage of a reproduction, kept on disk across kills and resumes.

``timings.json`` holds the seconds of every finished stage. While a stage runs, a background
thread writes its seconds so far to ``timings-running.json`` every `HEARTBEAT_SECONDS`, so a
stage cut off by a kill (a session's end, SIGKILL included) keeps them to within one beat,
and the run that resumes it adds them to its own: a stage's time is that of all its runs.
On a Ray cluster a job's seconds come back only when it ends (`StageClock.record`).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from gap.files import write_text
from gap.runs import stored_json

T = TypeVar("T")

HEARTBEAT_SECONDS = 30.0
FOUND_DONE_SECONDS = 1.0  # a stage this quick only found its outputs already written


class StageClock:
    """Times stages into ``finished`` (``timings.json``) and ``running`` (the stages cut off)."""

    def __init__(self, finished: Path, running: Path) -> None:
        self._finished_path, self._running_path = finished, running
        self.finished: dict[str, float] = stored_json(finished) or {}
        self._running: dict[str, float] = stored_json(running) or {}
        self._lock = threading.Lock()

    def record(self, times: dict[str, float]) -> None:
        """Keep each finished stage's seconds at once, with those of its runs cut off before;
        a stage found done keeps the time of the run that did it."""
        with self._lock:
            for name, seconds in times.items():
                seconds += self._running.pop(name, 0.0)
                if seconds > FOUND_DONE_SECONDS or name not in self.finished:
                    self.finished[name] = seconds
            write_text(self._finished_path, json.dumps(self.finished, indent=2))
            self._write_running()

    def timed(self, name: str, fn: Callable[[], T]) -> T:
        """``fn()``, its seconds recorded under ``name``, and written every beat while it runs."""
        began = time.perf_counter()
        carried = self._running.get(name, 0.0)
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(HEARTBEAT_SECONDS):
                with self._lock:
                    self._running[name] = carried + time.perf_counter() - began
                    self._write_running()

        heart = threading.Thread(target=beat, name=f"clock: {name}", daemon=True)
        heart.start()
        try:
            result = fn()
        except BaseException:  # a kill that Python sees (Ctrl-C, SIGTERM): keep the exact time
            with self._lock:
                self._running[name] = carried + time.perf_counter() - began
                self._write_running()
            raise
        finally:
            stop.set()
            heart.join()
        self._running[name] = carried  # `record` adds what the runs before this one spent
        self.record({name: time.perf_counter() - began})
        return result

    def _write_running(self) -> None:
        if self._running:
            write_text(self._running_path, json.dumps(self._running, indent=2))
        else:
            self._running_path.unlink(missing_ok=True)

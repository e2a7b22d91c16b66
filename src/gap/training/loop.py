"""The resumable training loop that `Trainer` (`gap train`) and `VideoTrainer` share."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from tqdm import tqdm

import gap.runs as ckpt
from gap.training.signals import stop_signals, stopped


@dataclass
class TrainResult:
    run_dir: Path
    iteration: int
    metrics: dict[str, float] = field(default_factory=dict)
    resumed_from: int = 0


class NullWriter:
    """Stands in for TensorBoard's SummaryWriter on ranks other than 0."""

    def add_scalar(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


class TrainingLoop:
    """`run` trains to ``config.iterations`` with a progress bar, the loss terms' means and
    iterations/s in TensorBoard every ``config.log_every`` iterations, and on Ctrl-C or
    SIGTERM the checkpoint and TrainingInterrupted at the next iteration. A subclass sets
    the attributes read here (``resumed_from`` from `_resume`) and implements `_step`,
    `_periodic`, `_evaluate` and `save` (which sets ``_saved_iteration``)."""

    is_main = True  # writes the run directory (rank 0 of `gap train --nproc`)
    wall_rate: ClassVar[bool] = False  # iterations/s over the wall time between logs
    _stop_reason: str | None = None

    def _resume(self, differences: Callable[[dict[str, Any]], list[str]], record: dict) -> int:
        """Load the checkpoint of the matching run in ``run_dir`` (if any) and, in the main
        process, record this start in its config.json; the iteration it resumes from."""
        stored = ckpt.prepare_run_dir(self.run_dir, differences, record, {}, write=False)
        checkpoint = self.run_dir / ckpt.CHECKPOINT
        if stored is not None and checkpoint.exists():
            state = ckpt.load_checkpoint(checkpoint, self.runtime.device)
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            ckpt.restore_rng_state(state["rng"], self.rng, self.noise)
            self.iteration = int(state["iteration"])
            self.metrics = dict(state.get("metrics", {}))
        if self.is_main:
            entry = {"from_iteration": self.iteration, "iterations": self.config.iterations}
            ckpt.prepare_run_dir(self.run_dir, differences, record, entry)
        self._saved_iteration = self.iteration
        return self.iteration

    def request_stop(self) -> None:
        """Stop at the next iteration boundary: save the checkpoint, then raise
        TrainingInterrupted. Safe to call from a signal handler or a callback."""
        self._stop_reason = self._stop_reason or "requested"

    def _stop_now(self) -> bool:
        return self._stop_reason is not None

    def _step(self) -> tuple[dict[str, Any], int | None]:
        """One training iteration: its loss terms and the curriculum's horizon (None: none)."""
        raise NotImplementedError

    def run(self, on_iteration: Callable[[Any], None] | None = None) -> TrainResult:
        """Train to ``config.iterations``; ``on_iteration(self)`` runs after every step."""
        from torch.utils.tensorboard import SummaryWriter  # slow import, only when training

        config = self.config
        purge_step = self.iteration if self.resumed_from else None
        tb_dir = str(self.run_dir / "tb")
        writer = SummaryWriter(tb_dir, purge_step=purge_step) if self.is_main else NullWriter()
        bar = tqdm(
            total=config.iterations,
            initial=self.iteration,
            desc=f"train {self.label}",
            disable=not (self.progress and self.is_main),
            dynamic_ncols=True,
            unit="it",
        )
        sums: dict[str, Any] = {}
        count, seconds, window = 0, 0.0, time.perf_counter()
        self.model.train()
        try:
            with stop_signals(
                lambda name: setattr(self, "_stop_reason", name),
                lambda: self._stop_reason is not None,
            ):
                while self.iteration < config.iterations:
                    if self._stop_now():
                        self._finish(writer)
                        bar.close()
                        raise stopped(self._stop_reason, f"iteration {self.iteration}")
                    started = time.perf_counter()
                    terms, horizon = self._step()
                    seconds += time.perf_counter() - started
                    self.iteration += 1
                    for key, value in terms.items():
                        sums[key] = sums[key] + value if key in sums else value
                    count += 1
                    bar.update(1)
                    if (
                        self.iteration % config.log_every == 0
                        or self.iteration == config.iterations
                    ):
                        means = {key: float(value) / count for key, value in sums.items()}
                        for key, value in means.items():
                            writer.add_scalar(f"loss/{key}", value, self.iteration)
                        if self.wall_rate:
                            seconds = time.perf_counter() - window
                        rate = count / max(seconds, 1e-9)
                        writer.add_scalar("perf/iterations_per_s", rate, self.iteration)
                        postfix = {} if horizon is None else {"H": horizon}
                        if horizon is not None:
                            writer.add_scalar("curriculum/horizon", horizon, self.iteration)
                        bar.set_postfix(postfix, loss=f"{means['total']:.4g}", refresh=False)
                        sums, count, seconds, window = {}, 0, 0.0, time.perf_counter()
                    self._periodic(writer)
                    if on_iteration is not None:
                        on_iteration(self)
                self._finish(writer)
        finally:
            bar.close()
            writer.close()
        return TrainResult(self.run_dir, self.iteration, dict(self.metrics), self.resumed_from)

    def _finish(self, writer: Any) -> None:
        """The final evaluation, images and checkpoint at the current iteration, unless done."""
        if not self.is_main:
            return
        if self.metrics.get("iteration") != self.iteration:
            self._evaluate(writer)
            self._images(writer)
        if self._saved_iteration != self.iteration or not (self.run_dir / ckpt.CHECKPOINT).exists():
            self.save()

    def _images(self, writer: Any) -> None:
        """Image grids for TensorBoard at the current iteration (none by default)."""

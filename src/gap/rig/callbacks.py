"""SB3 callbacks of a RIG run: progress bar, periodic task evaluation, checkpoints, stop.

SB3 itself logs SAC's losses, the entropy coefficient and the episode rewards to
TensorBoard; these add the evaluation successes, the final latent distance of training
episodes and the time split (environment, encoding, SAC updates).
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from gap.env_ids import TASK_ENV, scene_of
from gap.envs import make_task_env
from gap.planning.cem import make_generator
from gap.planning.episodes import MPCConfig, run_episodes, trial_seed
from gap.rig.checkpoint import save_checkpoint
from gap.rig.config import RigConfig
from gap.rig.env import LatentGoalVecEnv
from gap.rig.plateau import flattened
from gap.rig.policy import RigPolicy

EVAL_SEED = 1  # periodic evaluation's trial seeds; `gap eval` reports on seed 0's
EVAL_LOG = "eval.jsonl"


def read_eval_log(run: Path) -> list[dict[str, float]]:
    """The periodic evaluations of a RIG run, oldest first (``[]`` before the first)."""
    path = run / EVAL_LOG
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    for row in rows:  # rows written before the mean success and the distance were logged
        tasks = [value for key, value in row.items() if key.startswith("task")]
        row.setdefault("success", float(np.mean(tasks)))
        row.setdefault("latent_distance", float("inf"))
    return rows


class RigCallback(BaseCallback):
    """Progress bar, and a stop once ``should_stop()`` or the curve flattened, after every
    vectorised step; an evaluation on the tasks of the scene ``env_id`` and a checkpoint
    every ``config.eval_every`` and ``config.checkpoint_every`` steps."""

    def __init__(
        self,
        run: Path,
        latent_env: LatentGoalVecEnv,
        env_id: str,
        config: RigConfig,
        should_stop: Callable[[], bool],
        progress: bool = True,
    ) -> None:
        super().__init__()
        self.run, self.latent_env, self.env_id, self.config = run, latent_env, env_id, config
        self.tasks = tuple(t for t, scene in TASK_ENV.items() if scene == scene_of(env_id))
        self.should_stop = should_stop
        self.progress = progress
        self.history = read_eval_log(run)  # the periodic evaluations so far, resumed too
        self.flattened = False
        self.distances: deque[float] = deque(maxlen=50)
        self.success: float | None = None
        self._envs: dict[int, list] = {}
        self.bar: tqdm | None = None
        self._began = self._eval_seconds = 0.0
        self._steps_at_start = self._last_step = 0

    # ---- SB3 hooks ----------------------------------------------------------------------------
    def _on_training_start(self) -> None:
        self._began = time.perf_counter()
        self._steps_at_start = self._last_step = self.num_timesteps
        self.bar = tqdm(
            total=self.config.steps,
            initial=self.num_timesteps,
            desc="train rig",
            unit="step",
            disable=not self.progress,
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done and "latent_distance" in info:
                self.distances.append(info["latent_distance"])
        if self.bar is not None:
            self.bar.update(self.training_env.num_envs)
            postfix = {}
            if self.distances:
                postfix["dist"] = f"{np.mean(self.distances):.2f}"
            if self.success is not None:
                postfix["success"] = f"{self.success:.0%}"
            self.bar.set_postfix(postfix, refresh=False)
        return not (self.flattened or self.should_stop())

    def _on_rollout_end(self) -> None:
        """After the step's transitions are in the buffer (SB3 stores them after
        ``_on_step``): evaluate and checkpoint when an interval was crossed."""
        step, last = self.model.num_timesteps, self._last_step
        self._last_step = step
        if step // self.config.eval_every > last // self.config.eval_every:
            self.evaluate()
        if step // self.config.checkpoint_every > last // self.config.checkpoint_every:
            save_checkpoint(self.run, self.model)

    def _on_training_end(self) -> None:
        self.log_timing()
        if self.bar is not None:
            self.bar.close()
        for envs in self._envs.values():
            for env in envs:
                env.close()

    # ---- work -------------------------------------------------------------------------------
    def evaluate(self) -> dict[str, float]:
        """Success of the deterministic policy on each of the scene's tasks (30 steps, the
        task's goal image), logged to TensorBoard and ``eval.jsonl``."""
        began = time.perf_counter()
        policy = RigPolicy(self.latent_env.coder, self.model)
        rates, trials = {}, self.config.eval_trials
        for task in self.tasks:
            envs = self._envs.setdefault(
                task, [make_task_env(task, self.env_id) for _ in range(trials)]
            )
            seeds = [trial_seed(EVAL_SEED, t) for t in range(trials)]
            records = run_episodes(
                envs, policy, seeds, MPCConfig(replan_every=1), make_generator(EVAL_SEED)
            )
            rates[f"task{task}"] = float(np.mean([r.success for r in records]))
            self.logger.record(f"eval/success_task{task}", rates[f"task{task}"])
            distance = float(np.mean([r.final_distance for r in records]))
            self.logger.record(f"eval/final_distance_task{task}", distance)
        self.success = float(np.mean(list(rates.values())))
        latent_distance = float(np.mean(self.distances)) if self.distances else float("inf")
        if self.distances:
            self.logger.record("rollout/final_latent_distance", latent_distance)
        self._eval_seconds += time.perf_counter() - began
        self.log_timing()
        self.logger.dump(self.num_timesteps)
        row = {"step": self.num_timesteps, **rates, "success": self.success}
        self.history.append({**row, "latent_distance": latent_distance})
        with open(self.run / EVAL_LOG, "a") as file:
            file.write(json.dumps(self.history[-1]) + "\n")
        self.flattened = flattened(self.history, self.config.plateau_patience)
        return rates

    def timing(self) -> dict[str, float]:
        """This session's steps/s and its seconds in the workers (physics and rendering),
        in encoding and in SAC updates; periodic evaluation is left out of the wall time."""
        wall = time.perf_counter() - self._began - self._eval_seconds
        steps = self.num_timesteps - self._steps_at_start
        return {
            "steps": steps,
            "wall_seconds": wall,
            "steps_per_s": steps / max(wall, 1e-9),
            "env_seconds": self.latent_env.env_seconds,
            "encode_seconds": self.latent_env.encode_seconds,
            "update_seconds": self.model.update_seconds,
            "eval_seconds": self._eval_seconds,
        }

    def log_timing(self) -> None:
        timing = self.timing()
        if timing["steps"] <= 0:
            return
        self.logger.record("perf/steps_per_s", timing["steps_per_s"])
        for part in ("env", "encode", "update"):
            share = timing[f"{part}_seconds"] / timing["wall_seconds"]
            self.logger.record(f"perf/{part}_share", share)

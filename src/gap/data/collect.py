"""Random-policy data collection in parallel worker processes, crash-safe and resumable.

W worker processes (one: the calling process) or Ray tasks (``ray=ADDRESS``) collect shards
of episodes, each written atomically into ``<out>.partial/``; the finished shards are packed
into a Minari dataset at ``<out>.tmp``, then renamed to ``<out>``. An interrupted run (Ctrl-C
or kill -9) never leaves a dataset under the final name; rerunning it resumes from the
shards written. Episode ``i`` is seeded from (seed, i) alone, so the data do not depend on
the number of workers, nor on whether Ray tasks collected them.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import shutil
import signal
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

import gap.envs  # noqa: F401  (registers the environments in this worker)
from gap.data.storage import write_dataset
from gap.env_ids import ENV_IDS, KNOWN_ENV_IDS
from gap.errors import GapError
from gap.files import atomic_open
from gap.scaleout.ray_cluster import RETRIES, cluster, cpus, get
from gap.scaleout.threads import set_threads, share_threads


@dataclass(frozen=True)
class CollectConfig:
    """What to collect: ``episodes`` x ``steps`` uniformly random actions in one scene."""

    env: str = "blocks"  # "blocks" or "door" (their current versions) or a registered env id
    episodes: int = 2000
    steps: int = 50
    workers: int = 2
    seed: int = 0
    shard_episodes: int = 10  # episodes per resumable unit of work

    @property
    def env_id(self) -> str:
        """The Gymnasium id collected in: the scene's current version, or ``env`` itself."""
        return ENV_IDS.get(self.env, self.env)

    def validate(self) -> None:
        if self.env_id not in KNOWN_ENV_IDS:
            choices = ", ".join([*ENV_IDS, *KNOWN_ENV_IDS])
            raise GapError(f"unknown env {self.env!r}; choose one of {choices}")
        for name in ("episodes", "steps", "workers", "shard_episodes"):
            if getattr(self, name) < 1:
                raise GapError(f"--{name} must be at least 1, got {getattr(self, name)}")


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode ``index``: a function of the run seed and the index only."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def collect_episode(env, seed: int, steps: int) -> dict[str, np.ndarray]:
    """Run one episode of uniformly random actions (drawn from ``seed``) from the reset of
    ``seed``; frames, actions and per-step states."""
    rng = np.random.default_rng(seed)
    observation, info = env.reset(seed=seed)
    frames = [observation["observation"]]
    states = [_flat_state(info["state"])]
    actions = rng.uniform(-1.0, 1.0, size=(steps, 4)).astype(np.float32)
    for action in actions:
        observation, _, _, _, info = env.step(action)
        frames.append(observation["observation"])
        states.append(_flat_state(info["state"]))
    return {
        "seed": np.int64(seed),
        "frames": np.stack(frames),
        "actions": actions,
        "states": {k: np.stack([s[k] for s in states]) for k in states[0]},
    }


def _flat_state(state: dict) -> dict[str, np.ndarray]:
    """The per-step true state that is stored: hand, blocks and (door scene) the door angle."""
    keep = ("hand_pos", "block_pos", "door_angle")
    return {k: np.asarray(state[k], np.float32) for k in keep if k in state}


def _start_worker(workers: int) -> None:
    """Set up one of ``workers`` pool processes: its share of the cores, and SIGTERM's
    default action, which the pool's shutdown relies on (a caller that ignores SIGTERM would
    otherwise pass that on to its workers, and the shutdown would wait for them forever)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    share_threads(workers)


def _collect_shard(job: tuple) -> int:
    env_id, seed, start, stop, steps, shard_dir = job
    write_shard(Path(shard_dir), start, collect_shard(env_id, seed, start, stop, steps))
    return (stop - start) * (steps + 1)  # the frames written


def collect_shard(env_id: str, seed: int, start: int, stop: int, steps: int):
    """Episodes ``start .. stop - 1`` of one run as the arrays of one shard file."""
    import gymnasium as gym

    env = gym.make(env_id).unwrapped
    try:
        episodes = [collect_episode(env, episode_seed(seed, i), steps) for i in range(start, stop)]
    finally:
        env.close()
    arrays = {key: np.stack([e[key] for e in episodes]) for key in ("seed", "frames", "actions")}
    for key in episodes[0]["states"]:
        arrays[f"state/{key}"] = np.stack([e["states"][key] for e in episodes])
    return arrays


def _collect_task(env_id: str, seed: int, start: int, stop: int, steps: int):
    set_threads(1)
    return start, collect_shard(env_id, seed, start, stop, steps)


def collect_shards(address: str, jobs: Sequence[tuple[str, int, int, int, int]]) -> Iterator:
    """(first episode, arrays) of each shard ``(env id, seed, start, stop, steps)`` collected
    by Ray tasks, as they finish (at most two per CPU in flight, so results do not pile up)."""
    with cluster(address) as ray:
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_collect_task)
        queue, pending = list(jobs), []
        limit = 2 * cpus(ray)
        while queue or pending:
            while queue and len(pending) < limit:
                pending.append(task.remote(*queue.pop(0)))
            done, pending = ray.wait(pending, num_returns=1)
            yield get(ray, done[0])


def write_shard(shard_dir: Path, start: int, arrays: dict[str, np.ndarray]) -> None:
    """Write one finished shard atomically (`gap.files`)."""
    with atomic_open(shard_dir / f"shard_{start:07d}.npz", binary=True) as file:
        np.savez(file, **arrays)


def _shard_episodes(path: Path):
    with np.load(path) as shard:
        states = {k.split("/", 1)[1]: shard[k] for k in shard.files if k.startswith("state/")}
        for i in range(len(shard["seed"])):
            yield {
                "seed": shard["seed"][i],
                "frames": shard["frames"][i],
                "actions": shard["actions"][i],
                "states": {k: v[i] for k, v in states.items()},
            }


def collect(
    config: CollectConfig, out: str | Path, force: bool = False, ray: str | None = None
) -> Path:
    """Collect a dataset into ``out`` (a Minari dataset folder) and return its path.

    ``ray``: run the shards as tasks on the Ray cluster at this address (``auto``, ``local``
    or host:port) instead of ``config.workers`` local processes; the shards they return are
    written here as they arrive, so the dataset is the same byte for byte."""
    config.validate()
    out = Path(out)
    if out.exists():
        if not force:
            raise GapError(f"{out} already exists; choose another --out or pass --force")
        if not (out / "metadata.json").is_file():
            raise GapError(f"{out} exists and is not a dataset; refusing to overwrite it")
    partial = out.with_name(out.name + ".partial")
    temporary = out.with_name(out.name + ".tmp")
    _prepare_partial(partial, config)
    shutil.rmtree(temporary, ignore_errors=True)

    shard = config.shard_episodes
    jobs = [
        (config.env_id, config.seed, a, min(a + shard, config.episodes), config.steps, str(partial))
        for a in range(0, config.episodes, shard)
        if not (partial / f"shard_{a:07d}.npz").exists()
    ]
    workers = min(config.workers, len(jobs))
    total_frames = config.episodes * (config.steps + 1)
    done_frames = total_frames - sum((job[3] - job[2]) * (config.steps + 1) for job in jobs)
    # connect first: an unreachable cluster fails before the bar
    connection = cluster(ray) if jobs and ray is not None else contextlib.nullcontext()
    with (
        connection,
        tqdm(
            total=total_frames,
            initial=done_frames,
            unit="frame",
            unit_scale=True,
            desc=f"collect {config.env}",
            smoothing=0.1,
        ) as bar,
    ):
        if jobs and ray is not None:
            for start, arrays in collect_shards(ray, [job[:5] for job in jobs]):
                write_shard(partial, start, arrays)
                bar.update(len(arrays["seed"]) * (config.steps + 1))
        elif jobs and workers == 1:  # here, without a pool to start
            for job in jobs:
                bar.update(_collect_shard(job))
        elif jobs:
            context = mp.get_context("spawn")  # no OpenGL state crosses a fork
            with context.Pool(workers, initializer=_start_worker, initargs=(workers,)) as pool:
                for frames in pool.imap_unordered(_collect_shard, jobs):
                    bar.update(frames)

    shards = sorted(partial.glob("shard_*.npz"))
    episodes = (episode for shard in shards for episode in _shard_episodes(shard))
    description = (
        f"{config.episodes} episodes x {config.steps} uniformly random actions in "
        f"{config.env_id} (seed {config.seed}), collected {time.strftime('%Y-%m-%d')}"
    )
    write_dataset(temporary, config.env_id, episodes, description)
    (temporary / "collect_config.json").write_text(json.dumps(asdict(config), indent=2))
    if out.exists():  # --force on an existing dataset: replace it only now, when complete
        shutil.rmtree(out)
    os.replace(temporary, out)
    shutil.rmtree(partial)
    return out


def _prepare_partial(partial: Path, config: CollectConfig) -> None:
    """Reuse the shards of an interrupted run with the same config; otherwise start clean."""
    config_file = partial / "config.json"
    wanted = json.dumps(asdict(config), sort_keys=True)
    if partial.exists() and (not config_file.is_file() or config_file.read_text() != wanted):
        shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    for leftover in partial.glob(".shard_*.tmp-*"):  # a write a kill cut short
        leftover.unlink()
    config_file.write_text(wanted)

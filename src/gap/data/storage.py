"""Datasets on disk in Minari's format: one HDF5 group per episode, images as raw uint8.

A dataset folder holds Minari's ``metadata.json`` and ``main_data.hdf5``; it opens with
``minari.MinariDataset(path)`` (or ``minari.load_dataset`` when placed under
``$MINARI_DATASETS_PATH/<dataset_id>/data``). Observations are the current image only:
goals are relabelled from later frames at training time, so nothing is stored twice.
Per-step true states are stored as Minari ``infos``.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from gap.data.dataset import Dataset
from gap.envs.scene import IMAGE_SIZE
from gap.errors import GapError

IMAGE_SPACE = gym.spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
METADATA_FILE = "metadata.json"


def write_dataset(path: Path, env_id: str, episodes, description: str) -> None:
    """Write episodes (dicts of frames, actions, states) as a new Minari dataset at ``path``."""
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    storage = MinariStorage.new(
        path,
        observation_space=IMAGE_SPACE,
        action_space=ACTION_SPACE,
        data_format="hdf5",
        jpeg_encoding=False,
    )
    count = 0
    for index, episode in enumerate(episodes):
        steps = len(episode["actions"])
        storage.update_episodes(
            [
                EpisodeBuffer(
                    id=index,
                    seed=int(episode["seed"]),
                    observations=episode["frames"],
                    actions=episode["actions"],
                    rewards=np.zeros(steps),
                    terminations=np.zeros(steps, bool),
                    truncations=np.eye(1, steps, steps - 1, dtype=bool)[0],
                    infos=episode["states"],
                )
            ]
        )
        count += 1
    storage.update_metadata(
        {
            "dataset_id": f"gap/{env_id.split('/')[-1].lower()}-random",
            "env_id": env_id,
            "algorithm_name": "uniform random policy",
            "description": description,
            "minari_version": _minari_version(),
        }
    )
    if count == 0:
        raise GapError("no episodes to write")


def _minari_version() -> str:
    import minari

    return minari.__version__


def load(path: str | Path) -> Dataset:
    """Load a whole dataset into contiguous arrays (uint8 frames, float32 actions, states)."""
    path = Path(path)
    if not (path / METADATA_FILE).is_file():
        raise GapError(f"{path} is not a dataset (no {METADATA_FILE}); run `gap collect` first")
    try:
        metadata = json.loads((path / METADATA_FILE).read_text())
        env_id = metadata["env_id"]
        return _read_episodes(path, env_id, int(metadata["total_episodes"]))
    except GapError:
        raise
    except Exception as error:  # h5py, json and key errors all mean the same to a user
        raise GapError(
            f"{path} is corrupt or incomplete ({type(error).__name__}: {error})"
        ) from None


def _read_episodes(path: Path, env_id: str, total: int) -> Dataset:
    import h5py

    with h5py.File(path / "main_data.hdf5", "r") as file:
        if total == 0 or len(file.keys()) != total:
            raise GapError(f"{path} lists {total} episodes but holds {len(file.keys())}")
        first = file["episode_0"]
        steps = first["actions"].shape[0]
        frames = np.empty((total, steps + 1, IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
        actions = np.empty((total, steps, 4), np.float32)
        state_keys = list(first["infos"].keys())
        states = {
            k: np.empty((total, *first["infos"][k].shape), first["infos"][k].dtype)
            for k in state_keys
        }
        for e in range(total):
            group = file[f"episode_{e}"]
            if group["actions"].shape[0] != steps:
                raise GapError(f"{path}: episode {e} has a different length from episode 0")
            group["observations"].read_direct(frames[e])
            group["actions"].read_direct(actions[e])
            for k in state_keys:
                group["infos"][k].read_direct(states[k][e])
    return Dataset(env_id=env_id, frames=frames, actions=actions, states=states)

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
from gap.env_ids import IMAGE_SIZE
from gap.errors import GapError

IMAGE_SPACE = gym.spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
METADATA_FILE = "metadata.json"


def write_dataset(path: Path, env_id: str, episodes, description: str) -> None:
    """Write episodes (dicts of frames, actions, states) of the uniform random policy as a
    new Minari dataset at ``path``.

    Minari creates the folder and its metadata; the episode groups are written with h5py in
    Minari's own layout, but with one chunk per episode and LZF compression (Minari's
    automatic chunking pads 3-channel images to 4 and stores them uncompressed, about 1.4x
    the raw size). Minari and h5py read the result transparently.
    """
    import h5py
    import minari
    from minari.dataset.minari_storage import MinariStorage

    path = Path(path).resolve()  # Minari joins relative paths onto themselves
    storage = MinariStorage.new(
        path,
        observation_space=IMAGE_SPACE,
        action_space=ACTION_SPACE,
        data_format="hdf5",
        jpeg_encoding=False,
    )
    total_steps = 0
    with h5py.File(path / "main_data.hdf5", "a", track_order=True) as file:
        for index, episode in enumerate(episodes):
            steps = len(episode["actions"])
            group = file.create_group(f"episode_{index}")
            group.attrs.update({"id": index, "seed": int(episode["seed"]), "total_steps": steps})
            _write_array(group, "observations", episode["frames"])
            _write_array(group, "actions", np.asarray(episode["actions"], np.float32))
            _write_array(group, "rewards", np.zeros(steps))
            _write_array(group, "terminations", np.zeros(steps, bool))
            _write_array(group, "truncations", np.arange(steps) == steps - 1)
            infos = group.create_group("infos")
            for key, value in episode["states"].items():
                _write_array(infos, key, value)
            total_steps += steps
        total_episodes = len(file.keys())
    if total_episodes == 0:
        raise GapError("no episodes to write")
    storage.update_metadata(
        {
            "total_episodes": total_episodes,
            "total_steps": total_steps,
            "dataset_size": storage.get_size(),
            "dataset_id": f"gap/{env_id.split('/')[-1].lower()}-random",
            "env_id": env_id,
            "algorithm_name": "uniform random policy",
            "description": description,
            "minari_version": minari.__version__,
        }
    )


def _write_array(group, name: str, array: np.ndarray) -> None:
    group.create_dataset(name, data=array, chunks=array.shape, compression="lzf")


def load(path: str | Path) -> Dataset:
    """Load a whole dataset into contiguous arrays (uint8 frames, float32 actions, states)."""
    path = Path(path)
    if not (path / METADATA_FILE).is_file():
        raise GapError(f"{path} is not a dataset (no {METADATA_FILE}); run `gap collect` first")
    try:
        import h5py

        metadata = json.loads((path / METADATA_FILE).read_text())
        env_id, total = metadata["env_id"], int(metadata["total_episodes"])
        with h5py.File(path / "main_data.hdf5", "r") as file:
            if total == 0 or len(file.keys()) != total:
                raise GapError(f"{path} lists {total} episodes but holds {len(file.keys())}")
            first = file["episode_0"]
            steps = first["actions"].shape[0]
            frames = np.empty((total, steps + 1, IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
            actions = np.empty((total, steps, 4), np.float32)
            reset_seeds = np.empty(total, np.int64)
            infos = first["infos"]
            states = {k: np.empty((total, *infos[k].shape), infos[k].dtype) for k in infos}
            for e in range(total):
                group = file[f"episode_{e}"]
                if group["actions"].shape[0] != steps:
                    raise GapError(f"{path}: episode {e} has a different length from episode 0")
                group["observations"].read_direct(frames[e])
                group["actions"].read_direct(actions[e])
                reset_seeds[e] = int(group.attrs["seed"])
                for k in states:
                    group["infos"][k].read_direct(states[k][e])
        return Dataset(env_id, frames, actions, states, reset_seeds)
    except GapError:
        raise
    except Exception as error:  # h5py, json and key errors all mean the same to a user
        raise GapError(
            f"{path} is corrupt or incomplete ({type(error).__name__}: {error})"
        ) from None

"""Data collection: shapes, episode boundaries, determinism, crash safety, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gap.data import Dataset, load
from gap.data.collect import CollectConfig, collect, episode_seed
from gap.data.statistics import data_statistics, statistics_table
from gap.envs import ENV_IDS
from gap.errors import GapError

GAP = [sys.executable, "-m", "gap.cli"]


def test_dataset_shapes_and_states(tiny_blocks_dataset):
    data = tiny_blocks_dataset
    assert data.env_id == ENV_IDS["blocks"]
    assert data.frames.shape == (6, 36, 64, 64, 3) and data.frames.dtype == np.uint8
    assert data.actions.shape == (6, 35, 4) and data.actions.dtype == np.float32
    assert np.abs(data.actions).max() <= 1.0
    assert data.states["hand_pos"].shape == (6, 36, 3)
    assert data.states["block_pos"].shape == (6, 36, 3, 2)
    assert data.frames.flags.c_contiguous


def test_episode_boundaries_match_fresh_resets(tiny_blocks_dataset):
    import gymnasium as gym

    env = gym.make(ENV_IDS["blocks"]).unwrapped
    for episode in (0, 5):
        observation, info = env.reset(seed=episode_seed(0, episode))
        assert np.array_equal(tiny_blocks_dataset.frames[episode, 0], observation["observation"])
        np.testing.assert_allclose(
            tiny_blocks_dataset.states["block_pos"][episode, 0],
            info["state"]["block_pos"],
            atol=1e-6,
        )
    env.close()
    # Consecutive frames within an episode differ (the random policy moves the arm).
    assert not np.array_equal(tiny_blocks_dataset.frames[0, 0], tiny_blocks_dataset.frames[0, 10])


def test_door_dataset_and_worker_count_independence(tmp_path):
    one = load(
        collect(
            CollectConfig("door", episodes=3, steps=4, workers=1, shard_episodes=2),
            tmp_path / "one",
        )
    )
    two = load(
        collect(
            CollectConfig("door", episodes=3, steps=4, workers=2, shard_episodes=1),
            tmp_path / "two",
        )
    )
    assert one.env_id == "gap/Door-v3"  # `gap collect door`: the current door
    assert one.states["door_angle"].shape == (3, 5)
    assert np.array_equal(one.frames, two.frames)
    assert np.array_equal(one.actions, two.actions)


def test_minari_can_open_the_dataset(tiny_blocks_path):
    import minari

    dataset = minari.MinariDataset(tiny_blocks_path)
    assert dataset.total_episodes == 6
    episode = next(dataset.iterate_episodes())
    assert episode.observations.shape == (36, 64, 64, 3)
    assert episode.actions.shape == (35, 4)


def test_kill_nine_leaves_no_dataset_and_rerun_resumes(tmp_path):
    out = tmp_path / "killed"
    partial = tmp_path / "killed.partial"
    code = (
        "from gap.data.collect import CollectConfig, collect; "
        f"collect(CollectConfig('blocks', episodes=6, steps=3, workers=1, shard_episodes=1), "
        f"r'{out}')"
    )
    process = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list(partial.glob("shard_*.npz"))) < 2:
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not out.exists()
    kept = len(list(partial.glob("shard_*.npz")))
    assert 2 <= kept < 6
    with pytest.raises(GapError):
        load(out)
    resumed = load(collect(CollectConfig("blocks", 6, 3, 1, 0, shard_episodes=1), out))
    fresh = load(collect(CollectConfig("blocks", 6, 3, 2, 0, shard_episodes=3), tmp_path / "ok"))
    assert np.array_equal(resumed.frames, fresh.frames)
    assert not partial.exists()


def test_collection_workers_can_be_terminated_from_a_process_that_ignores_sigterm():
    """The pool's shutdown terminates its workers with SIGTERM, and an ignored signal is
    inherited by every process started later: the workers must restore its default."""
    code = (
        "import multiprocessing as mp, signal; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "from gap.data.collect import _start_worker; "
        "pool = mp.get_context('spawn').Pool(1, initializer=_start_worker, initargs=(1,)); "
        "print(pool.apply(signal.getsignal, (signal.SIGTERM,)) == signal.SIG_DFL); "
        "pool.close(); pool.join()"
    )
    finished = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert finished.stdout.strip() == "True"


def run_cli(*args):
    return subprocess.run([*GAP, *args], capture_output=True, text=True, timeout=120)


def test_cli_refuses_unknown_env(tmp_path):
    result = run_cli("collect", "kitchen", "--episodes", "1", "--out", str(tmp_path / "x"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "gap collect: error: unknown env 'kitchen'; choose one of blocks, door,"
        " gap/Blocks-v0, gap/Blocks-v1, gap/Blocks-v2, gap/Door-v1, gap/Door-v2, gap/Door-v3"
    ]
    assert not (tmp_path / "x").exists()


def test_cli_refuses_to_overwrite_data(tiny_blocks_path, tmp_path):
    before = (tiny_blocks_path / "metadata.json").read_text()
    result = run_cli(
        "collect", "blocks", "--episodes", "1", "--steps", "2", "--out", str(tiny_blocks_path)
    )
    assert result.returncode == 2
    assert "already exists" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert (tiny_blocks_path / "metadata.json").read_text() == before
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    result = run_cli("collect", "blocks", "--episodes", "1", "--out", str(other), "--force")
    assert result.returncode == 2 and "not a dataset" in result.stderr
    assert (other / "keep.txt").read_text() == "mine"


def test_cli_refuses_bad_counts(tmp_path):
    result = run_cli("collect", "door", "--episodes", "0", "--out", str(tmp_path / "y"))
    assert result.returncode == 2 and "--episodes must be at least 1" in result.stderr


def test_missing_and_corrupt_datasets_are_refused(tiny_blocks_path, tmp_path):
    with pytest.raises(GapError, match="not a dataset"):
        load(tmp_path / "nothing")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.json").write_text(
        json.dumps(json.loads((tiny_blocks_path / "metadata.json").read_text()))
    )
    data = (tiny_blocks_path / "main_data.hdf5").read_bytes()
    (broken / "main_data.hdf5").write_bytes(data[: len(data) // 3])
    with pytest.raises(GapError, match="corrupt or incomplete"):
        load(broken)


def test_relative_output_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = collect(CollectConfig("blocks", episodes=1, steps=2, workers=1), "data/rel")
    assert load(path).frames.shape == (1, 3, 64, 64, 3)
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["rel"]


def _moving_dataset(door: bool) -> Dataset:
    """Three episodes of 40 steps whose hand moves exactly by its x, y action (R^2 = 1) and
    whose door (if any) turns linearly from 0 by 0, 0.3 and 1.2 rad in all."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (3, 40, 4)).astype(np.float32)
    hand = np.zeros((3, 41, 3), np.float32)
    hand[:, 1:, :2] = np.cumsum(actions[..., :2] * 0.05, axis=1)
    states = {"hand_pos": hand}
    if door:
        states["door_angle"] = np.linspace(0, 1, 41)[None] * np.array([[0.0], [0.3], [1.2]])
    frames = np.zeros((3, 41, 64, 64, 3), np.uint8)
    return Dataset("gap/Door-v3" if door else "gap/Blocks-v2", frames, actions, states)


def test_data_statistics_read_the_stored_states():
    stats = data_statistics(_moving_dataset(door=True))
    assert stats.hand_step_cm == pytest.approx(100 * 0.05 * 0.5, rel=0.1)  # E|U[-1,1]| = 0.5
    assert stats.own_action_r2 == pytest.approx((1.0, 1.0))
    assert stats.history_r2 == pytest.approx((1.0, 1.0))
    assert stats.door_episodes == {0.2: pytest.approx(2 / 3), 0.5: pytest.approx(1 / 3)}
    # pairs (frame, chunk end) of 12 chunks of 30 frames: a pair k frames before its end
    # differs by k * total / 40; over 0.5 rad only in the 1.2 rad episode, k > 16.7 (13 of 30)
    assert stats.door_pairs[0.5] == pytest.approx(13 / 30 / 3)
    assert stats.door_pairs[1.0] == 0.0  # at most 29 / 40 * 1.2 = 0.87 rad
    table = statistics_table([stats, data_statistics(_moving_dataset(door=False))])
    assert "| gap/Door-v3 | 3 |" in table and table.count("\n") == 4


def test_data_statistics_refuse_data_without_states():
    dataset = _moving_dataset(door=False)
    with pytest.raises(GapError, match="no hand positions"):
        data_statistics(Dataset(dataset.env_id, dataset.frames, dataset.actions))

"""RIG: latent observations and rewards, imagined goals, training, resume, evaluation."""

from __future__ import annotations

import csv
import json
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from gap.cli import main
from gap.env_ids import ENV_IDS
from gap.errors import GapError
from gap.models.base import images_to_tensor
from gap.models.registry import load_model
from gap.rig.buffer import ImaginedGoalBuffer
from gap.rig.callbacks import read_eval_log
from gap.rig.checkpoint import latest_checkpoint
from gap.rig.config import smoke
from gap.rig.env import LatentGoalVecEnv, make_frame_env
from gap.rig.latent import LatentCoder
from gap.rig.plateau import flattened
from gap.rig.train import RigTrainer


@pytest.fixture(scope="module")
def rig_run(tiny_blocks_path, tmp_path_factory):
    """A smoke RIG run on the tiny block data: its own VAE, then 200 SAC steps."""
    run = tmp_path_factory.mktemp("rig") / "run"
    result = RigTrainer(smoke(), tiny_blocks_path, run, progress=False).run()
    assert result.steps == 200
    return run


@pytest.fixture(scope="module")
def coder(rig_run):
    return LatentCoder(load_model(rig_run / "vae", "cpu"), "cpu")


def frame_envs(coder, count=2, steps=3, seed=0):
    factory = [lambda: make_frame_env(ENV_IDS["blocks"], steps)] * count
    venv = DummyVecEnv(factory)
    venv.seed(seed)
    return LatentGoalVecEnv(venv, coder, seed)


def by_hand(coder, frame, goal):
    """Posterior mean of one frame, encoded alone, and minus its distance to the goal."""
    with torch.no_grad():
        z = coder.vae.encode(images_to_tensor(frame[None])).mean[0].numpy()
    return z, -float(np.sqrt(np.sum((z - goal) ** 2)))


def test_latent_observation_and_reward_match_a_hand_computation(coder):
    env = frame_envs(coder)
    observation = env.reset()
    frames = np.stack(env.venv.env_method("render"))
    goals = observation["desired_goal"]
    for b in range(2):
        z, _ = by_hand(coder, frames[b], goals[b])
        np.testing.assert_allclose(observation["achieved_goal"][b], z, rtol=1e-4, atol=1e-5)
    actions = np.array([[1.0, 1.0, 0.0, 0.0], [-1.0, 0.5, 0.0, 1.0]], np.float32)
    observation, rewards, dones, infos = env.step(actions)
    frames = np.stack(env.venv.env_method("render"))
    assert not dones.any()
    for b in range(2):
        z, reward = by_hand(coder, frames[b], goals[b])
        np.testing.assert_allclose(observation["achieved_goal"][b], z, rtol=1e-4, atol=1e-5)
        assert rewards[b] == pytest.approx(reward, rel=1e-4)
    np.testing.assert_array_equal(observation["desired_goal"], goals)  # the episode's goal
    # HER asks the env for rewards of relabelled goals: here, in latent space
    relabelled = env.env_method("compute_reward", observation["achieved_goal"], goals[::-1], [{}])
    expected = -np.linalg.norm(observation["achieved_goal"] - goals[::-1], axis=1)
    np.testing.assert_allclose(relabelled[0], expected, rtol=1e-5)
    env.step(actions)
    observation, rewards, dones, infos = env.step(actions)  # the 3rd step ends the episodes
    assert dones.all()
    for b in range(2):
        final = infos[b]["terminal_observation"]
        np.testing.assert_array_equal(final["desired_goal"], goals[b])
        reward = -np.linalg.norm(final["achieved_goal"] - goals[b])
        assert rewards[b] == pytest.approx(reward, rel=1e-5)
        assert infos[b]["latent_distance"] == pytest.approx(-rewards[b])
        assert not np.allclose(observation["desired_goal"][b], goals[b])  # a new imagined goal
    env.close()


def test_frame_envs_built_in_this_process_leave_its_signal_handlers_alone():
    """Ignored signals pass to every process started later (a collection pool's shutdown
    then waits forever), so only the vector env's worker processes may ignore them."""
    before = {stop: signal.getsignal(stop) for stop in (signal.SIGINT, signal.SIGTERM)}
    make_frame_env(ENV_IDS["blocks"], 3).close()
    assert {stop: signal.getsignal(stop) for stop in before} == before


def test_imagined_goals_come_from_the_prior_and_decode_to_frames(coder):
    goals = coder.sample_prior(4000, torch.Generator().manual_seed(3))
    assert goals.shape == (4000, coder.latent_dim)
    assert abs(goals.mean()) < 0.01 and abs(goals.std() - 1.0) < 0.01
    env = frame_envs(coder, seed=5)
    reset_goals = env.reset()["desired_goal"]
    np.testing.assert_array_equal(
        reset_goals, coder.sample_prior(2, torch.Generator().manual_seed(5))
    )
    env.close()
    frames = coder.decode(goals[:8])
    assert frames.shape == (8, 64, 64, 3) and frames.dtype == np.uint8
    assert frames.std() > 0  # not a constant image


def test_relabelled_goals_mix_rollout_future_and_prior_goals(coder):
    import gymnasium as gym

    space = gym.spaces.Box(-np.inf, np.inf, (16,), np.float32)
    spaces = gym.spaces.Dict({"achieved_goal": space, "desired_goal": space})
    env = frame_envs(coder, count=1)
    buffer = ImaginedGoalBuffer(
        400, spaces, gym.spaces.Box(-1, 1, (4,)), env, rollout_goals=0.2, prior_goals=0.5
    )
    episode = 50
    for t in range(episode):  # achieved goals 100 + t: far from the prior's samples
        obs = {"achieved_goal": np.full((1, 16), 100.0 + t), "desired_goal": np.zeros((1, 16))}
        after = {"achieved_goal": np.full((1, 16), 101.0 + t), "desired_goal": np.zeros((1, 16))}
        reward = -np.linalg.norm(after["achieved_goal"] - obs["desired_goal"], axis=1)
        buffer.add(obs, after, np.zeros((1, 4)), reward, np.array([t == episode - 1]), [{}])
    np.random.seed(0)
    batch = buffer.sample(4000)
    goals = batch.observations["desired_goal"].numpy()
    start = batch.observations["achieved_goal"].numpy()[:, 0]
    rollout = (goals == 0).all(axis=1)
    future = (goals[:, 0] >= 100) & (goals[:, 0] >= start + 1)
    prior = ~rollout & ~future
    assert rollout.mean() == pytest.approx(0.2, abs=0.02)
    assert prior.mean() == pytest.approx(0.5, abs=0.03)
    assert abs(goals[prior].std() - 1.0) < 0.05  # N(0, I) samples
    assert ((goals[:, 0] >= 100) == future).all()  # every other goal is a later latent
    rewards = batch.rewards.numpy()[:, 0]
    after = batch.next_observations["achieved_goal"].numpy()
    np.testing.assert_allclose(rewards, -np.linalg.norm(after - goals, axis=1), rtol=1e-5)
    env.close()


def test_smoke_training_checkpoints_and_resumes(rig_run, tiny_blocks_path, tmp_path):
    from gap.rig.sac import load_actor

    run = tmp_path / "copy"
    shutil.copytree(rig_run, run)
    first = latest_checkpoint(run)
    assert first.step == 200 and first.sac.is_file() and first.buffer.is_file()
    assert (run / "imagined_goals.png").stat().st_size > 0
    leftover = run / "policy" / ".step-000000250.tmp-1"  # a write killed halfway
    leftover.mkdir()
    (leftover / "sac.zip").write_bytes(b"half")
    result = RigTrainer(replace(smoke(), steps=300), tiny_blocks_path, run, progress=False).run()
    assert result.steps == 300
    second = latest_checkpoint(run)
    assert second.step == 300 and not first.folder.exists() and not leftover.exists()
    from stable_baselines3.common.save_util import load_from_pkl

    assert load_from_pkl(second.buffer).pos == 150  # 300 steps of 2 workers: all kept
    assert load_actor(second.sac, "cpu").num_timesteps == 300
    history = json.loads((run / "config.json").read_text())["history"]
    assert [h["steps"] for h in history] == [200, 300]
    evaluations = [json.loads(line) for line in (run / "eval.jsonl").read_text().splitlines()]
    assert [e["step"] for e in evaluations] == [100, 200, 300]
    assert all(0 <= e["task1"] <= 1 and 0 <= e["task2"] <= 1 for e in evaluations)
    with pytest.raises(GapError, match="other settings"):
        RigTrainer(replace(smoke(), batch_size=16), tiny_blocks_path, run, progress=False)


def test_gap_eval_on_a_rig_run_gives_a_success_rate(rig_run, tmp_path, capsys):
    out = tmp_path / "eval"
    args = ["eval", "--run", str(rig_run), "--task", "1", "--trials", "3", "--batch", "3"]
    assert main([*args, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planner"] == "rig" and summary["trials"] == 3
    assert 0 <= summary["rate"] <= 1 and summary["config"]["mpc"]["replan_every"] == 1
    with open(out / "trials.csv") as file:
        assert len(list(csv.DictReader(file))) == 3
    assert (out / "episodes.gif").stat().st_size > 0
    assert "task 1 rig: success" in capsys.readouterr().out
    code = main(["eval", "--run", str(rig_run), "--task", "3", "--trials", "1"])
    assert code == 2 and "task 3 needs gap/Door-v3" in capsys.readouterr().err


def test_bad_inputs_are_refused_with_one_line(rig_run, tiny_blocks_path, tmp_path, capsys):
    def train(*extra):
        args = ["train", "--model", "rig", "--preset", "smoke", "--no-progress", *extra]
        code = main(args)
        errors = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(errors) == 1
        return errors[0]

    data = ["--data", str(tiny_blocks_path)]
    missing = train(*data, "--vae", str(tmp_path / "none"), "--out", str(tmp_path / "a"))
    assert "no trained VAE" in missing
    door_vae = tmp_path / "door-vae"  # the run's VAE, as if trained on the door scene
    shutil.copytree(rig_run / "vae", door_vae)
    stored = json.loads((door_vae / "config.json").read_text())
    stored["data"]["env_id"] = ENV_IDS["door"]
    (door_vae / "config.json").write_text(json.dumps(stored))
    wrong = train(*data, "--vae", str(door_vae), "--out", str(tmp_path / "b"))
    assert "trained on gap/Door-v3 data, not gap/Blocks-v2" in wrong
    unknown = tmp_path / "unknown-data"
    shutil.copytree(tiny_blocks_path, unknown)
    metadata = json.loads((unknown / "metadata.json").read_text())
    metadata["env_id"] = "gap/Kitchen-v0"
    (unknown / "metadata.json").write_text(json.dumps(metadata))
    scene = train("--data", str(unknown), "--out", str(tmp_path / "c"))
    assert "gap/Kitchen-v0" in scene and not (tmp_path / "c").exists()


def test_reproduce_trains_and_evaluates_rig_into_the_success_table(tmp_path):
    from gap.reproduction.pipeline import reproduce
    from gap.reproduction.presets import PRESETS

    preset = replace(PRESETS["smoke"], models=("rig",), tasks=(1,), theorem_trials=2)
    text = reproduce(preset, tmp_path, device="cpu").read_text()
    assert latest_checkpoint(tmp_path / "runs" / "blocks-rig").step == 200
    rows = [line for line in text.splitlines() if line.startswith("| rig |")]
    assert len(rows) == 1 and "VAE + SAC, 200 env steps" in rows[0] and "%]" in rows[0]
    summary_file = tmp_path / "eval" / "rig" / "task1" / "summary.json"
    summary = json.loads(summary_file.read_text())
    assert summary["trials"] == 2 and summary["config"]["mpc"]["replan_every"] == 1
    evaluated_at = summary_file.stat().st_mtime_ns
    reproduce(preset, tmp_path, device="cpu")
    assert summary_file.stat().st_mtime_ns == evaluated_at  # a rerun finds it evaluated


def test_flattened_needs_patience_evaluations_without_a_new_best():
    def rows(*pairs):
        return [{"success": s, "latent_distance": d} for s, d in pairs]

    rising = rows((0.1, 5.0), (0.2, 4.0), (0.3, 3.0))
    assert not flattened(rising, 1)
    still = rows((0.1, 5.0), (0.3, 3.0), (0.3, 2.95), (0.2, 3.1))
    assert flattened(still, 2)  # 2.95 is not 2 % below the best 3.0
    assert not flattened(still, 3)  # 0.3 -> 3.0 was a new best three evaluations ago
    assert not flattened(rows((0.1, 5.0), (0.1, 4.0)), 1)  # the distance still falls
    assert not flattened(still, 0)  # 0: never stops early
    assert not flattened(still[:2], 2)  # too few evaluations to tell


def test_rig_stops_where_its_curve_flattens_and_a_rerun_finds_it_trained(
    rig_run, tiny_blocks_path, tmp_path
):
    run = tmp_path / "copy"
    shutil.copytree(rig_run, run)
    config = replace(smoke(), steps=1200, plateau_patience=1)
    result = RigTrainer(config, tiny_blocks_path, run, progress=False).run()
    history = read_eval_log(run)
    stops = [row["step"] for i, row in enumerate(history) if flattened(history[: i + 1], 1)]
    assert result.steps == (stops[0] if stops else 1200)
    assert all("success" in row and "latent_distance" in row for row in history[2:])
    assert (run / "learning_curve.png").stat().st_size > 0
    again = RigTrainer(config, tiny_blocks_path, run, progress=False).run()
    assert again.steps == result.steps and read_eval_log(run) == history

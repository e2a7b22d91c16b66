"""Training: relabelled batches, the curriculum, overfitting, resume, refusals and the CLI."""

from __future__ import annotations

import json
import os
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gap.cli import main
from gap.data.dataset import Dataset
from gap.errors import GapError
from gap.models import MODEL_NAMES, LossInputs, build_model, load_model
from gap.removed_options import MODEL_FIELDS as MODEL_REMOVED
from gap.removed_options import TRAIN_FIELDS as TRAIN_REMOVED
from gap.training.batches import SubTrajectorySampler, to_device, validate_dataset
from gap.training.config import TrainConfig
from gap.training.presets import PRESETS, at_budget, authors, paper, quick, smoke
from gap.training.runtime import resolve_runtime
from gap.training.trainer import Trainer, TrainingInterrupted, make_adam


def labelled_dataset(episodes: int = 3, steps: int = 34) -> Dataset:
    """Frames whose pixels spell out (episode, frame index); actions likewise."""
    frames = np.zeros((episodes, steps + 1, 64, 64, 3), dtype=np.uint8)
    frames[..., 0] = np.arange(steps + 1)[None, :, None, None]
    frames[..., 1] = np.arange(episodes)[:, None, None, None]
    actions = np.zeros((episodes, steps, 4), dtype=np.float32)
    actions[..., 0] = np.arange(steps)[None, :]
    actions[..., 1] = np.arange(episodes)[:, None]
    return Dataset("gap/Blocks-v0", frames, actions)


# ---- relabelled sub-trajectories --------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(window=st.integers(0, 29), seed=st.integers(0, 2**31 - 1))
def test_goal_is_the_last_frame_of_the_chunk(window, seed):
    sampler = SubTrajectorySampler(labelled_dataset(), chunk_length=30)
    batch = sampler.sample(16, window, np.random.default_rng(seed))
    c, t, e = batch.chunk_start, batch.offset, batch.episode
    assert batch.frames.shape == (16, window + 1, 64, 64, 3)
    assert batch.actions.shape == (16, window, 4)
    # the goal is frame c + 29 of the same episode, the start frame c
    assert np.array_equal(batch.goal[:, 0, 0, 0], c + 29)
    assert np.array_equal(batch.goal[:, 0, 0, 1], e)
    assert np.array_equal(batch.start[:, 0, 0, 0], c)
    assert np.array_equal(batch.start[:, 0, 0, 1], e)
    # the window s_{c+t..c+t+W} and a_{c+t..} lies inside the chunk, before or at the goal
    expected = (c + t)[:, None] + np.arange(window + 1)
    assert np.array_equal(batch.frames[:, :, 0, 0, 0], expected)
    assert np.array_equal(batch.frames[:, :, 0, 0, 1], np.repeat(e[:, None], window + 1, 1))
    assert np.array_equal(batch.actions[..., 0], expected[:, :-1])
    assert np.all(t + window <= 29) and np.all(c + 29 <= 34)


def test_device_batch_is_float_in_unit_range():
    sampler = SubTrajectorySampler(labelled_dataset(), chunk_length=30)
    batch = to_device(sampler.sample(4, 3, np.random.default_rng(0)), torch.device("cpu"))
    assert batch.frames.shape == (4, 4, 3, 64, 64) and batch.goal.shape == (4, 3, 64, 64)
    assert (
        batch.frames.dtype == torch.float32 and 0 <= batch.frames.min() <= batch.frames.max() <= 1
    )
    assert torch.allclose(batch.goal[:, 0, 0, 0] * 255, batch.frames.new_tensor(29.0), atol=30)


def test_curriculum():
    config = replace(smoke("gap"), horizon_every=10, horizon_cap=3)
    assert [config.horizon(i, 29) for i in (0, 9, 10, 25, 30, 1000)] == [0, 0, 1, 2, 3, 3]
    assert config.horizon(1000, 2) == 2  # never beyond what the model and chunk allow
    warm = replace(config, kl_warmup=100)
    assert [warm.kl_scale(i) for i in (0, 50, 100, 500)] == [0.0, 0.5, 1.0, 1.0]
    assert replace(config, kl_warmup=0).kl_scale(0) == 1.0


def test_presets():
    p = paper("gap")
    assert (p.iterations, p.batch_size, p.lr, p.horizon_every, p.chunk_length) == (
        300_000,
        32,
        1e-4,
        50_000,
        30,
    )
    assert set(PRESETS) == {"paper", "quick", "authors", "smoke"}
    # where the paper is silent, the authors' code: every start offset, a plain MLP
    # dynamics with PyTorch's init, chunk-end goals
    assert p.start_offsets == "every"
    assert p.model_config.dynamics_init == "default" and not p.model_config.residual_dynamics
    assert quick("gap").iterations < p.iterations
    for preset in PRESETS.values():
        config = preset("gap")
        assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


@pytest.mark.parametrize("name", ["gap", "gap-no-goal", "standard"])
def test_the_authors_preset_is_their_objective_with_their_curriculum_scaled(name):
    config = authors(name)
    model = config.model_config
    assert (model.consistency_weight, model.prediction_weight, model.action_history) == (0, 1, 0)
    assert not model.residual_dynamics and model.dynamics_init == "default"
    assert model.dynamics_init_scale == 1.0
    for budget in (5_000, 10_000):
        scaled = at_budget(config, budget)
        horizons = [scaled.horizon(i, 29) for i in range(budget)]
        assert horizons[: budget // 6] == [0] * (budget // 6)  # the first sixth at H = 0
        assert max(horizons) == 5 and horizons[-1] == 5
        assert horizons.count(0) == budget // 6
    # another preset keeps its curriculum at another budget
    assert at_budget(quick(name), 10_000).horizon_every == quick(name).horizon_every


def test_every_start_offset_needs_the_authors_objective():
    with pytest.raises(GapError, match="authors' objective"):
        replace(quick("gap"), start_offsets="every")
    with pytest.raises(GapError, match="start_offsets"):
        replace(authors("gap"), start_offsets="all")


# ---- refusing bad data ------------------------------------------------------------------------


def test_refuses_bad_data(tmp_path):
    good = labelled_dataset()
    cases = {
        "from env": replace(good, env_id="gap/Other-v0"),
        "frames must be": replace(good, frames=good.frames[:, :, :32]),
        "uint8": replace(good, frames=good.frames.astype(np.float32)),
        "do not match": replace(good, actions=good.actions[:, :-2]),
        "fewer than the chunk length": labelled_dataset(steps=20),
        "at least 2 episodes": labelled_dataset(episodes=1),
    }
    for message, data in cases.items():
        with pytest.raises(GapError, match=message):
            Trainer(smoke("gap"), data, tmp_path / "run", progress=False)
    with pytest.raises(GapError, match="asked for"):
        Trainer(smoke("gap"), good, tmp_path / "run", expected_env="gap/Door-v1", progress=False)
    with pytest.raises(GapError, match="chunk"):
        validate_dataset(good, chunk_length=40)


def test_refuses_to_resume_with_other_config_or_data(tmp_path, tiny_blocks_dataset):
    run_dir = tmp_path / "run"
    config = replace(smoke("standard"), iterations=1)
    Trainer(config, tiny_blocks_dataset, run_dir, progress=False).run()
    with pytest.raises(GapError, match="other settings.*lr"):
        Trainer(replace(config, lr=0.5), tiny_blocks_dataset, run_dir, progress=False)
    with pytest.raises(GapError, match="other settings.*data"):
        Trainer(config, labelled_dataset(episodes=4, steps=35), run_dir, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(GapError, match="not a training run"):
        Trainer(config, tiny_blocks_dataset, tmp_path / "other", progress=False)


# ---- learning ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_each_loss_term_decreases_when_overfitting(tiny_blocks_dataset, name):
    """40 Adam steps on one batch of real sub-trajectories (the trainer's precision and layout).

    The KL term is left out: it starts near 0 (an untrained encoder carries little
    information) and may rise as information enters the latent; it must stay finite.
    """
    torch.manual_seed(0)
    model = build_model(name).to(memory_format=torch.channels_last)
    runtime = resolve_runtime("cpu", "auto")
    optimizer = make_adam(model, lr=1e-3, eps=1e-4)
    horizon = min(2, model.max_horizon(30))
    sampler = SubTrajectorySampler(tiny_blocks_dataset, chunk_length=30)
    batch = sampler.sample(8, model.actions_needed(horizon), np.random.default_rng(1))
    b = to_device(batch, torch.device("cpu"))

    def loss(generator=None):
        with runtime.autocast():
            return model.loss(LossInputs(b.frames, b.actions, b.goal, b.start, horizon, generator))

    def terms() -> dict[str, float]:
        with torch.no_grad():
            out = loss(torch.Generator().manual_seed(0))
        return {k: float(v) for k, v in out.terms.items()} | {"total": float(out.total)}

    before = terms()
    for _ in range(40):
        optimizer.zero_grad()
        loss().total.backward()
        optimizer.step()
    after = terms()
    for key in before.keys() - {"kl"}:
        assert after[key] < before[key], (key, before[key], after[key])
    assert np.isfinite(after["kl"])


# ---- the run directory, resume and stopping ---------------------------------------------------


def _parameters(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_interrupted_and_resumed_run_is_bit_identical(tmp_path, tiny_blocks_dataset):
    # 6 iterations, checkpoints every 3, horizon 0 -> 2: the stop falls mid-curriculum and
    # between checkpoints, so resuming depends on the exit checkpoint and every RNG state.
    config = replace(smoke("gap"), iterations=6, horizon_every=2)
    straight = Trainer(config, tiny_blocks_dataset, tmp_path / "straight", progress=False)
    straight.run()

    def stop_at_4(trainer: Trainer) -> None:
        if trainer.iteration == 4:  # a real Ctrl-C, delivered to this (main) thread
            os.kill(os.getpid(), signal.SIGINT)

    interrupted = Trainer(config, tiny_blocks_dataset, tmp_path / "resumed", progress=False)
    with pytest.raises(TrainingInterrupted):
        interrupted.run(on_iteration=stop_at_4)
    assert torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)["iteration"] == 4
    resumed = Trainer(config, tiny_blocks_dataset, tmp_path / "resumed", progress=False)
    assert resumed.resumed_from == 4
    result = resumed.run()
    assert result.iteration == 6
    a, b = _parameters(straight.model), _parameters(resumed.model)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    lines = (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [3, 4, 6]


def test_snapshots_keep_each_iterations_planning_weights_and_change_nothing_else(
    tmp_path, tiny_blocks_dataset
):
    from gap.runs import model_file, snapshot_iterations

    config = replace(smoke("gap"), iterations=6)
    plain = Trainer(config, tiny_blocks_dataset, tmp_path / "plain", progress=False)
    plain.run()
    run_dir = tmp_path / "snapshots"
    seen: dict[int, dict[str, torch.Tensor]] = {}

    def remember(trainer: Trainer) -> None:
        seen[trainer.iteration] = _parameters(trainer.model)

    snapshotting = replace(config, iterations=4, snapshot_every=2)
    Trainer(snapshotting, tiny_blocks_dataset, run_dir, progress=False).run(on_iteration=remember)
    # resuming may change the interval: 6 is a multiple of 3, 5 is of neither
    resumed = Trainer(
        replace(config, snapshot_every=3), tiny_blocks_dataset, run_dir, progress=False
    )
    resumed.run(on_iteration=remember)
    assert snapshot_iterations(run_dir) == [2, 4, 6]
    for iteration in (2, 4, 6):
        loaded = _parameters(load_model(model_file(run_dir, iteration)))
        assert all(torch.equal(loaded[k], seen[iteration][k].cpu()) for k in loaded), iteration
    first, last = (_parameters(load_model(model_file(run_dir, i))) for i in (2, 6))
    assert any(not torch.equal(first[k], last[k]) for k in first)
    # writing snapshots consumes no randomness: the same weights as the run without them
    a, b = _parameters(plain.model), _parameters(resumed.model)
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(GapError, match=r"no weight snapshot of iteration 5; it has 2, 4, 6"):
        model_file(run_dir, 5)
    with pytest.raises(GapError, match="train with --snapshot-every"):
        model_file(tmp_path / "plain", 2)
    with pytest.raises(GapError, match="snapshot_every"):
        replace(config, snapshot_every=-1)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, tiny_blocks_dataset):
    config = replace(smoke("standard"), iterations=6)
    trainer = Trainer(config, tiny_blocks_dataset, tmp_path / "run", progress=False)
    original = trainer.model.loss

    def poisoned(*args, **kwargs):
        out = original(*args, **kwargs)
        if trainer.iteration == 4:  # the 5th step
            return replace(out, total=out.total * float("nan"))
        return out

    trainer.model.loss = poisoned
    with pytest.raises(GapError, match=r"loss became nan at iteration 5.*iteration 3"):
        trainer.run()
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert state["iteration"] == 3
    assert all(torch.isfinite(v).all() for v in state["model"].values())


def test_cli_train_writes_a_complete_run_dir_and_resumes(tmp_path, tiny_blocks_path, capsys):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    args += ["--out", str(run_dir), "--seed", "3", "--no-progress"]
    assert main([*args, "--iterations", "4"]) == 0
    info = json.loads((run_dir / "config.json").read_text())
    assert info["config"]["iterations"] == 4 and info["config"]["seed"] == 3
    assert info["config"]["model_config"]["latent_dim"] == 256
    assert info["git_commit"] and info["data"]["env_id"] == "gap/Blocks-v2"
    capability = torch.backends.cpu.get_cpu_capability()
    assert info["runtime"]["cpu"] and info["runtime"]["cpu_capability"] == capability
    assert (run_dir / "checkpoint.pt").exists() and list((run_dir / "tb").glob("events.*"))
    assert json.loads((run_dir / "metrics.json").read_text())["iteration"] == 4
    model = load_model(run_dir)
    assert model.name == "gap" and not model.training

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tb")).Reload()
    tags = events.Tags()
    assert {"loss/total", "loss/recon", "loss/pred", "loss/kl", "perf/iterations_per_s"} <= set(
        tags["scalars"]
    )
    assert "heldout/image_mse" in tags["scalars"] and "predictions" in tags["images"]
    probes = {"heldout/latent_mse", "heldout/latent_copy_mse", "heldout/shuffled_actions_gap"}
    assert probes <= set(tags["scalars"]) and "heldout/latent_steps_closer" in tags["scalars"]
    closer = json.loads((run_dir / "metrics.json").read_text())["heldout/latent_steps_closer"]
    assert closer in range(0, 3 + 1)  # a count of the smoke preset's 3 held-out steps

    # the same command again resumes: nothing left to do, same checkpoint iteration
    assert main([*args, "--iterations", "4"]) == 0
    assert "resuming" in capsys.readouterr().err
    # more iterations extend the run
    assert main([*args, "--iterations", "6"]) == 0
    assert torch.load(run_dir / "checkpoint.pt", weights_only=False)["iteration"] == 6


def test_cli_options_beyond_the_paper_reach_the_model_config(tmp_path, tiny_blocks_path):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(tiny_blocks_path), "--model", "standard", "--preset", "smoke"]
    args += ["--out", str(run_dir), "--no-progress", "--iterations", "3", "--consistency", "2.5"]
    args += ["--prediction-weight", "0", "--residual-dynamics", "on", "--action-history", "2"]
    args += ["--consistency-steps", "1", "--dynamics-init-scale", "0"]
    assert main(args) == 0
    stored = json.loads((run_dir / "config.json").read_text())["config"]["model_config"]
    assert stored["consistency_weight"] == 2.5 and stored["prediction_weight"] == 0.0
    assert stored["residual_dynamics"] is True and stored["action_history"] == 2
    assert stored["consistency_steps"] == 1 and stored["dynamics_init_scale"] == 0.0
    assert load_model(run_dir).config.consistency_weight == 2.5


def test_cli_trains_every_start_offset_with_the_default_dynamics_init(tmp_path, tiny_blocks_path):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    args += ["--out", str(run_dir), "--no-progress", "--iterations", "4"]
    args += ["--start-offsets", "every", "--dynamics-init", "default", "--horizon-every", "2"]
    assert main(args) == 0
    config = json.loads((run_dir / "config.json").read_text())["config"]
    assert config["start_offsets"] == "every"
    assert config["model_config"]["dynamics_init"] == "default"
    assert json.loads((run_dir / "metrics.json").read_text())["iteration"] == 4
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    scalars = EventAccumulator(str(run_dir / "tb")).Reload().Scalars("loss/pred")
    assert scalars and all(np.isfinite(event.value) for event in scalars)  # H > 0 was trained


@pytest.mark.parametrize(
    ("model", "preset", "message"),
    [("rig", "authors", "rig has no preset 'authors'"), ("gap", "plateau", "is rig's")],
)
def test_cli_refuses_a_preset_of_the_other_trainer(
    tmp_path, tiny_blocks_path, capsys, model, preset, message
):
    args = ["train", "--data", str(tiny_blocks_path), "--model", model, "--preset", preset]
    assert main([*args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_run_with_removed_options_off_resumes_and_one_with_them_on_is_refused(
    tmp_path, tiny_blocks_path, capsys
):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    args += ["--out", str(run_dir), "--no-progress"]
    assert main([*args, "--iterations", "3"]) == 0
    capsys.readouterr()
    config_file, checkpoint_file = run_dir / "config.json", run_dir / "checkpoint.pt"
    # a run folder written before the removal: every removed field stored, at its off value
    stored = json.loads(config_file.read_text())
    stored["config"].update(TRAIN_REMOVED)
    stored["config"]["model_config"].update(MODEL_REMOVED)
    config_file.write_text(json.dumps(stored))
    payload = torch.load(checkpoint_file, weights_only=False)
    payload["model_config"].update(MODEL_REMOVED)
    payload["train_config"].update(TRAIN_REMOVED)
    torch.save(payload, checkpoint_file)
    assert main([*args, "--iterations", "4"]) == 0  # resumes, and plans as before
    assert "resuming" in capsys.readouterr().err
    assert torch.load(checkpoint_file, weights_only=False)["iteration"] == 4
    assert load_model(run_dir).name == "gap"
    # with an option on, the run is refused in one line naming the field and the tag
    stored = json.loads(config_file.read_text())
    stored["config"]["push_window_fraction"] = 0.3
    config_file.write_text(json.dumps(stored))
    assert main([*args, "--iterations", "5"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "push_window_fraction = 0.3" in line and "commit 92fc029" in line
    payload = torch.load(checkpoint_file, weights_only=False)
    payload["model_config"]["rollout_noise"] = 0.2
    torch.save(payload, checkpoint_file)
    with pytest.raises(GapError, match="rollout_noise = 0.2 .* commit 92fc029"):
        load_model(run_dir)
    # one removed later names the commit before its own removal
    stored["config"].pop("push_window_fraction")
    stored["config"]["episode_goal_fraction"] = 0.5
    config_file.write_text(json.dumps(stored))
    assert main([*args, "--iterations", "5"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "episode_goal_fraction = 0.5" in line and "commit aa4e6c8" in line


def test_damaged_run_folder_files_are_named_in_one_line(tmp_path, tiny_blocks_path, capsys):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    assert main([*args, "--out", str(run_dir), "--no-progress", "--iterations", "2"]) == 0
    capsys.readouterr()
    evaluation = ["eval", "--run", str(run_dir), "--task", "1", "--trials", "1"]
    evaluation += ["--samples", "8", "--out", str(tmp_path / "e")]
    diagnosis = ["diagnose", "--run", str(run_dir), "--task", "1", "--trials", "1"]
    diagnosis += ["--samples", "8", "--sequences", "2", "--starts", "1", "--workers", "1"]
    diagnosis += ["--out", str(tmp_path / "d")]
    for name, command in (
        ("config.json", evaluation),
        ("checkpoint.pt", evaluation),
        ("metrics.json", diagnosis),
    ):
        damaged = tmp_path / "damaged"
        shutil.rmtree(damaged, ignore_errors=True)
        shutil.copytree(run_dir, damaged)
        file = damaged / name
        file.write_bytes(file.read_bytes()[: len(file.read_bytes()) // 2])  # cut short
        command = [str(damaged) if part == str(run_dir) else part for part in command]
        assert main(command) == 2, name
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert str(file) in line, line


def test_cli_refuses_wrong_env_with_exit_code_2(tmp_path, tiny_blocks_path, capsys):
    args = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    args += ["--out", str(tmp_path / "run"), "--env", "door", "--no-progress"]
    assert main(args) == 2
    assert "but 'gap/Door-v3' was asked for" in capsys.readouterr().err


# ---- devices ----------------------------------------------------------------------------------


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")
@pytest.mark.parametrize("name", ["gap", "inverse"])
# fp32 on CUDA runs convolutions in TF32 by default, hence the 5e-3
@pytest.mark.parametrize(("precision", "tolerance"), [("fp32", 5e-3), ("bf16", 5e-2)])
def test_cpu_and_cuda_give_the_same_loss(tiny_blocks_dataset, tmp_path, name, precision, tolerance):
    losses = {}
    for device in ("cpu", "cuda"):
        config = replace(smoke(name), device=device, precision=precision)
        trainer = Trainer(config, tiny_blocks_dataset, tmp_path / device, progress=False)
        batch = trainer.sampler.sample(8, trainer.model.actions_needed(2), np.random.default_rng(0))
        b = to_device(batch, trainer.runtime.device)
        with torch.no_grad(), trainer.runtime.autocast():
            # noise-free (the posterior mean), as the two devices' generators differ
            out = trainer.model.loss(
                LossInputs(b.frames, b.actions, b.goal, b.start, 2, sample=False)
            )
        losses[device] = {k: float(v) for k, v in out.terms.items()} | {"total": float(out.total)}
    for key, value in losses["cpu"].items():
        if key == "latent_dyn_rel":  # a ratio of two small numbers at initialisation
            continue
        assert losses["cuda"][key] == pytest.approx(value, rel=tolerance, abs=1e-6), key


def test_the_plateau_note_mid_run_is_not_the_end_of_run_warning():
    from gap.training.evaluation import collapse_warning

    plateau = {
        "heldout/baseline_goal_mse": 0.0100,
        "heldout/image_mse": 0.0100,
        "heldout/shuffled_actions_gap": 0.001,
    }
    early = collapse_warning(plateau, 2500, final=False)
    assert (
        early.startswith("note: at iteration 2500") and "still on the goal-image plateau" in early
    )
    assert "about iteration 3,000" in early and "collapsed" not in early
    end = collapse_warning(plateau, 10_000, final=True)
    assert end.startswith("warning: at iteration 10000") and "will not plan" in end
    healthy = {**plateau, "heldout/image_mse": 0.0056, "heldout/shuffled_actions_gap": 0.32}
    assert collapse_warning(healthy, 2500, final=False) is None
    assert collapse_warning(healthy, 10_000, final=True) is None
    assert collapse_warning({"heldout/action_mse": 0.1}, 10, final=True) is None  # inverse

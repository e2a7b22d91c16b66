"""Training and scoring the video models: run dirs, bit-identical resume, the error report."""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
from dataclasses import replace

import numpy as np
import pytest
import torch
from toy_world import toy_dataset

from gap.commands.video import configure_parser, run
from gap.data.storage import write_dataset
from gap.errors import GapError
from gap.runs import CHECKPOINT, CONFIG, load_checkpoint
from gap.training.trainer import TrainingInterrupted
from gap.video.datasets import WindowSpec
from gap.video.error import CSV_NAME, GRID_NAME, METRICS, PLOT_NAME, SUMMARIES, per_step_errors
from gap.video.sources import load_held_out, load_sequences
from gap.video.train import VideoTrainer, load_model, smoke, to_tensors

torch.set_num_threads(1)

EPISODES, STEPS = 5, 9  # 10 frames an episode: two 4-frame smoke windows each
WINDOW = WindowSpec(context=2, predict=2)
CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def data_path(tmp_path_factory):
    """A tiny `gap collect`-format dataset of toy pusher episodes."""
    toy = toy_dataset(episodes=EPISODES, steps=STEPS, seed=0)
    episodes = [
        {
            "frames": toy.frames[e],
            "actions": toy.actions[e],
            "states": {key: value[e] for key, value in toy.states.items()},
            "seed": e,
        }
        for e in range(EPISODES)
    ]
    path = tmp_path_factory.mktemp("video") / "toy"
    write_dataset(path, toy.env_id, episodes, "toy pusher episodes")
    return path


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return parser.parse_args(list(argv))


def train(data, out, *extra: str, model: str = "svg", data_format: str = "gap") -> int:
    return run(
        parse(
            "train",
            *("--data", str(data), "--format", data_format, "--model", model),
            *("--preset", "smoke", "--out", str(out), "--device", "cpu", "--no-progress"),
            *extra,
        )
    )


def weights(run_dir) -> dict[str, torch.Tensor]:
    return load_checkpoint(run_dir / CHECKPOINT, CPU)["model"]


def assert_same_weights(a, b) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.fixture(scope="module")
def svg_run(data_path, tmp_path_factory):
    """An uninterrupted 4-iteration smoke run of plain SVG."""
    out = tmp_path_factory.mktemp("runs") / "svg"
    assert train(data_path, out) == 0
    return out


@pytest.fixture(scope="module")
def gap_run(data_path, tmp_path_factory):
    """A 2-iteration smoke run of the residual variant."""
    out = tmp_path_factory.mktemp("runs") / "svg-gap"
    assert train(data_path, out, "--iterations", "2", model="svg-gap") == 0
    return out


def test_gap_format_splits_whole_episodes_80_20_into_windows(data_path):
    train_windows, test_windows = load_sequences(data_path, "gap", WINDOW)
    assert (len(train_windows), len(test_windows)) == (8, 2)  # 4 and 1 episodes, 2 windows each
    assert train_windows.frames.shape[1:] == (4, 64, 64, 3)
    assert train_windows.actions.shape[1:] == (3, 4)
    episodes = [{i.split("@")[0] for i in part.ids} for part in (train_windows, test_windows)]
    assert not episodes[0] & episodes[1]
    held_out = load_held_out(data_path, "gap", WINDOW)
    assert held_out.ids == test_windows.ids
    assert np.array_equal(held_out.frames, test_windows.frames)
    with pytest.raises(GapError, match="do not fit"):
        load_sequences(data_path, "gap")  # the default 12-frame window, on 10-frame episodes


def test_smoke_training_writes_config_checkpoint_and_logs(svg_run):
    stored = json.loads((svg_run / CONFIG).read_text())
    assert stored["kind"] == "video"
    assert stored["config"]["preset"] == "smoke"
    assert stored["config"]["svg"]["variant"] == "svg"
    assert stored["config"]["svg"]["action_dim"] == 4
    assert stored["git_commit"]
    assert stored["data"]["format"] == "gap"
    assert (stored["data"]["train_windows"], stored["data"]["test_windows"]) == (8, 2)
    state = load_checkpoint(svg_run / CHECKPOINT, CPU)
    assert state["iteration"] == 4
    assert {"model", "optimizer", "rng"} <= state.keys()
    assert np.isfinite(json.loads((svg_run / "metrics.json").read_text())["held_out/mse"])
    assert any((svg_run / "tb").iterdir())


def test_rerun_after_fewer_iterations_is_bit_identical(data_path, svg_run, tmp_path):
    out = tmp_path / "resumed"
    assert train(data_path, out, "--iterations", "2") == 0
    assert load_checkpoint(out / CHECKPOINT, CPU)["iteration"] == 2
    assert train(data_path, out) == 0
    assert load_checkpoint(out / CHECKPOINT, CPU)["iteration"] == 4
    assert_same_weights(out, svg_run)
    history = json.loads((out / CONFIG).read_text())["history"]
    assert [h["from_iteration"] for h in history] == [0, 2]


def test_ctrl_c_saves_and_the_rerun_is_bit_identical(data_path, svg_run, tmp_path):
    out = tmp_path / "interrupted"
    train_windows, test_windows = load_sequences(data_path, "gap", WINDOW)
    config = replace(smoke("svg", WINDOW), device="cpu")
    trainer = VideoTrainer(config, train_windows, test_windows, out, progress=False)

    def interrupt(t: VideoTrainer) -> None:
        if t.iteration == 1:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted):
        trainer.run(on_iteration=interrupt)
    assert load_checkpoint(out / CHECKPOINT, CPU)["iteration"] == 1
    resumed = VideoTrainer(config, train_windows, test_windows, out, progress=False)
    assert resumed.resumed_from == 1
    assert resumed.run().iteration == 4
    assert_same_weights(out, svg_run)


def test_a_different_config_or_a_foreign_dir_is_refused(data_path, svg_run, tmp_path):
    with pytest.raises(GapError, match="other settings"):
        train(data_path, svg_run, model="svg-gap")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a run")
    with pytest.raises(GapError, match="not a training run directory"):
        train(data_path, foreign)
    latent = tmp_path / "latent"
    latent.mkdir()
    (latent / CONFIG).write_text(json.dumps({"config": {"model": "gap"}}))
    with pytest.raises(GapError, match="not a video run"):
        train(data_path, latent)


def test_residual_predictions_are_frames_in_unit_range(data_path, gap_run):
    _, test_windows = load_sequences(data_path, "gap", WINDOW)
    stored, model = load_model(gap_run, CPU)
    assert stored["config"].svg.variant == "svg-gap"
    frames, actions = to_tensors(test_windows, np.arange(len(test_windows)), CPU)
    predicted = model.predict(frames, actions, torch.Generator().manual_seed(0))
    assert predicted.shape == frames.shape
    assert float(predicted.min()) >= 0.0 and float(predicted.max()) <= 1.0
    assert torch.equal(predicted[:, :2], frames[:, :2])


def test_per_step_errors_writes_every_row_and_both_figures(data_path, svg_run, gap_run, tmp_path):
    _, test_windows = load_sequences(data_path, "gap", WINDOW)
    runs = [str(svg_run), str(gap_run)]
    report = per_step_errors(runs, test_windows, tmp_path / "report", samples=3, seed=0)
    with open(report.csv, newline="") as file:
        rows = list(csv.DictReader(file))
    metrics = {f"{m}_{s}" for m in METRICS for s in SUMMARIES}
    expected = {(r, str(step), m) for r in runs for step in (1, 2) for m in metrics}
    assert {(row["run"], row["step"], row["metric"]) for row in rows} == expected
    assert len(rows) == len(expected)
    assert {row["variant"] for row in rows} == {"svg", "svg-gap"}
    for row in rows:
        assert np.isfinite(float(row["mean"])) and float(row["se"]) >= 0
    for result in report.runs:
        # the best sample's error is at most the mean's, up to float32 rounding (the prior's
        # samples of a smoke model nearly coincide)
        assert (result.values["mse_best"] <= result.values["mse_mean"] * (1 + 1e-5)).all()
        assert ((result.values["ssim_best"] > -1) & (result.values["ssim_best"] <= 1)).all()
        assert result.example.shape == (4, 64, 64, 3)
        assert result.example.min() >= 0.0 and result.example.max() <= 1.0
    for path in (report.plot, report.grid):
        assert path.stat().st_size > 0 and path.read_bytes()[:4] == b"\x89PNG"


def test_error_command_scores_runs_from_their_recorded_data(svg_run, gap_run, tmp_path, capsys):
    out = tmp_path / "cli"
    args = parse("error", "--runs", str(svg_run), str(gap_run), "--out", str(out), "--samples", "1")
    assert run(args) == 0
    assert all((out / name).is_file() for name in (CSV_NAME, PLOT_NAME, GRID_NAME))
    assert "svg-gap" in capsys.readouterr().out


def test_bad_inputs_are_clear_errors(data_path, tmp_path):
    with pytest.raises(GapError, match="does not exist"):
        train(tmp_path / "missing", tmp_path / "out")
    with pytest.raises(GapError, match="unknown video data format"):
        load_sequences(data_path, "mp4")
    with pytest.raises(GapError, match="tfrecords"):
        train(data_path, tmp_path / "out", data_format="bair")  # a gap dataset is not BAIR
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(GapError, match="not a video training run"):
        run(parse("error", "--runs", str(empty), "--out", str(tmp_path / "report")))
    with pytest.raises(SystemExit):
        parse("train", "--data", str(data_path), "--format", "mp4", "--model", "svg")

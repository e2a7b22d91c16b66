"""Planning and the reproduction pipeline, end to end on real (tiny) data and models."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from test_equivalence import skip_on_another_kind_of_host

from gap.envs import ENV_IDS, make_task_env
from gap.planning.cem import CEMConfig, make_generator
from gap.planning.episodes import MPCConfig, run_episodes, trial_seed
from gap.planning.oracle import OraclePlanner
from gap.reproduction.pipeline import reproduce
from gap.reproduction.presets import PRESETS, train_config
from gap.reproduction.report import shortfall_rows
from gap.reproduction.seed_analysis import Versus
from gap.reproduction.stages import VideoData

# The smoke reproduction here plays the scenes before the authors' action repeat, where the
# equivalence values were recorded (tests/test_equivalence.py); test_rig.py and
# test_scaleout.py run the smoke preset in the current scenes.
OLD_SCENES = {"blocks": "gap/Blocks-v0", "door": "gap/Door-v2"}
SMOKE = replace(PRESETS["smoke"], env_ids=OLD_SCENES)


def test_the_smoke_preset_plays_the_current_scenes_by_default():
    assert PRESETS["smoke"].env_ids == ENV_IDS == {"blocks": "gap/Blocks-v2", "door": "gap/Door-v3"}
    assert SMOKE.task_env(2) == "gap/Blocks-v0" and SMOKE.task_env(3) == "gap/Door-v2"


@pytest.fixture(scope="module")
def smoke_reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    video = VideoData(out / "data" / "blocks", "gap")
    return out, reproduce(SMOKE, out, device="cpu", video=video)


def test_smoke_reproduction_writes_every_stage(smoke_reproduction):
    out, report = smoke_reproduction
    text = report.read_text()
    for heading in ("Experiment 2: task success", "Experiment 1", "Theorem 1 study"):
        assert heading in text
    assert "| gap | paper's |" in text and "| standard | paper's |" in text  # the objective
    for model in ("gap", "standard"):
        for task in (1, 2, 3, 4):
            summary = json.loads(
                (out / "eval" / model / f"task{task}" / "summary.json").read_text()
            )
            assert summary["trials"] == 2 and 0 <= summary["rate"] <= 1
            with open(out / "eval" / model / f"task{task}" / "trials.csv") as file:
                rows = list(csv.DictReader(file))
            assert len(rows) == 2 and all(float(r["final_distance"]) >= 0 for r in rows)
            if task == 2:  # the success distance is the farther of the two blocks
                for r in rows:
                    farther = max(float(r["pink_distance"]), float(r["blue_distance"]))
                    assert float(r["final_distance"]) == farther
            if task in (3, 4):  # both thresholds: the paper's pi/6 and the authors' code's
                assert summary["config"]["env_id"] == "gap/Door-v2"
                for r in rows:
                    error = float(r["final_distance"])
                    assert int(r["success"]) == (error < np.pi / 6)
                    assert int(r["success_authors"]) == (error**2 < np.pi / 6)
                authors = np.mean([int(r["success_authors"]) for r in rows])
                assert summary["other_rates"] == {"success_authors": authors}
    assert "under the authors' code's test, squared angle error < pi/6" in report.read_text()
    assert (out / "eval" / "gap" / "task1" / "episodes.gif").stat().st_size > 0
    with open(out / "model-error" / "model_error.csv") as file:
        groups = {r["group"] for r in csv.DictReader(file)}
    assert groups == {"all", "best 10"}


def test_smoke_reproduction_plans_the_trials_the_code_before_the_cleanup_planned(
    smoke_reproduction,
):
    skip_on_another_kind_of_host()
    out, report = smoke_reproduction
    recorded = Path(__file__).parent / "data" / "equivalence" / "smoke"
    tables = sorted(recorded.glob("*/task*/trials.csv"))
    assert len(tables) == 8  # GAP and Standard on Tasks 1-4 (tests/test_equivalence.py)
    for table in tables:
        with open(table) as file:
            expected = list(csv.DictReader(file))
        with open(out / "eval" / table.relative_to(recorded)) as file:
            rows = [{k: r[k] for k in expected[0]} for r in csv.DictReader(file)]
        assert rows == expected, table
    lines = report.read_text().splitlines()
    success = [line for line in lines if line.startswith(("| gap |", "| standard |"))][:2]
    assert success == (recorded / "success_table.md").read_text().splitlines()


def test_smoke_reproduction_gives_each_scene_its_budget(smoke_reproduction):
    out, report = smoke_reproduction
    preset = SMOKE
    for scene, episodes, iterations in (("blocks", 5, 4), ("door", 4, 6)):
        assert preset.episodes_for(scene) == episodes
        metadata = json.loads((out / "data" / scene / "metadata.json").read_text())
        assert metadata["total_episodes"] == episodes
        for model in ("gap", "standard"):
            metrics = json.loads((out / "runs" / f"{scene}-{model}" / "metrics.json").read_text())
            assert metrics["iteration"] == iterations
    assert "blocks 5 episodes, 4 iterations; door 4 episodes, 6 iterations" in report.read_text()


def test_quick_and_paper_training_budgets():
    quick, paper = PRESETS["quick"], PRESETS["paper"]
    blocks = train_config(quick, "blocks", "gap")
    door = train_config(quick, "door", "standard")
    assert (blocks.episodes, blocks.iterations) == (1600, 10_000)
    assert (door.episodes, door.iterations) == (1600, 5000)
    # one objective for every scene, but for the door's action history (issue 55's rule)
    assert (blocks.model_config.action_history, door.model_config.action_history) == (8, 0)
    assert replace(blocks.model_config, action_history=0) == door.model_config
    assert train_config(PRESETS["compare"], "door", "gap").model_config == door.model_config
    assert blocks.model_config.dynamics_init_scale == 0  # rollouts start as copies of z_t
    assert paper.cost == "latent" and quick.cost == "latent-ramp"  # the paper's: the mean
    for scene in ("blocks", "door"):
        config = train_config(paper, scene, "gap")
        assert (config.episodes, config.iterations, config.preset) == (2000, 300_000, "paper")


def test_smoke_reproduction_runs_experiment_3_on_the_block_video(smoke_reproduction):
    out, report = smoke_reproduction
    for variant in ("svg", "svg-gap", "svg-gap-no-residual"):
        stored = json.loads((out / "video" / "runs" / variant / "config.json").read_text())
        assert stored["config"]["svg"]["variant"] == variant
        assert stored["data"]["format"] == "gap"
    with open(out / "video" / "error" / "video_error.csv") as file:
        variants = {r["variant"] for r in csv.DictReader(file)}
    assert variants == {"svg", "svg-gap", "svg-gap-no-residual"}
    text = report.read_text()
    assert "## Experiment 3" in text
    assert "| svg-gap | " in text and "video/error/video_error.png" in text


def test_smoke_diagnosis_has_every_row_and_probe(smoke_reproduction):
    out, report = smoke_reproduction
    folder = out / "diagnose" / "task1"
    with open(folder / "diagnose.csv") as file:
        rows = list(csv.DictReader(file))
    planning = {r["name"] for r in rows if r["section"] == "planning"}
    expected = {"oracle", "sim + pixel", "sim + blurred pixel"}
    for run in ("blocks-gap", "blocks-standard"):
        expected |= {run, f"sim + {run} cost"}
    assert planning == expected
    for run in ("blocks-gap", "blocks-standard"):
        metrics = {r["metric"] for r in rows if r["section"] == "probe" and r["name"] == run}
        assert {"latent_rollout_mse", "latent_copy_mse", "cost_spearman"} <= metrics
        assert {"plan_latent_rollout_mse", "plan_latent_copy_mse"} <= metrics
        steps = [r for r in rows if r["name"] == run and r["metric"] == "latent_rollout_mse"]
        assert [int(r["step"]) for r in steps] == list(range(1, 16))
        assert all(float(r["value"]) >= 0 for r in steps)
        # the count of the trainer's last held-out evaluation, carried into the diagnosis
        logged = json.loads((out / "runs" / run / "metrics.json").read_text())
        closer = [r for r in rows if r["name"] == run and r["metric"] == "heldout_steps_closer"]
        assert [int(r["value"]) for r in closer] == [logged["heldout/latent_steps_closer"]]
    scene = {r["name"]: float(r["value"]) for r in rows if r["section"] == "scene"}
    assert set(scene) == {"pixel", "blurred pixel"} and all(-1 <= v <= 1 for v in scene.values())
    assert (folder / "diagnose.png").stat().st_size > 0
    verdict = (folder / "verdict.txt").read_text()
    assert "pixel cost of the true final frames vs the task distance" in verdict
    assert "oracle" in verdict and "blocks-gap" in verdict and "along its own CEM plans" in verdict
    assert verdict.count("on its trainer's held-out windows at") == 2
    text = report.read_text()
    assert "gap diagnose`: Task 1" in text and "task starts / held-out windows" in text
    assert "Rank correlation of the pixel cost of the true final frames" in text


def test_eval_plays_the_scene_version_of_the_run_or_of_env(smoke_reproduction, tmp_path, capsys):
    out, _ = smoke_reproduction
    oracle = ["eval", "--oracle", "--task", "3", "--trials", "1", "--samples", "12"]
    code, _ = run_main(capsys, *oracle, "--env", "gap/Door-v1", "--out", str(tmp_path / "v1"))
    assert code == 0
    summary = json.loads((tmp_path / "v1" / "summary.json").read_text())
    assert summary["config"]["env_id"] == "gap/Door-v1"
    with open(tmp_path / "v1" / "trials.csv") as file:
        (row,) = csv.DictReader(file)
    assert int(row["seed"]) == trial_seed(0, 0) and "success_authors" in row
    code, err = run_main(capsys, *oracle, "--env", "gap/Blocks-v0", "--out", str(tmp_path / "x"))
    assert code == 2 and "task 3 is played in gap/Door-v1 or gap/Door-v2" in err
    door_run = ["--run", str(out / "runs" / "door-gap")]
    code, err = run_main(
        capsys, "eval", *door_run, *oracle[2:], "--env", "gap/Door-v1", "--out", str(tmp_path / "y")
    )
    assert code == 2 and "was trained on gap/Door-v2 data" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_diagnose_refuses_a_run_of_the_other_scene(smoke_reproduction, capsys):
    from gap.cli import main

    out, _ = smoke_reproduction
    code = main(["diagnose", "--run", str(out / "runs" / "door-gap"), "--task", "1"])
    assert code == 2
    assert "task 1 needs gap/Blocks-v2" in capsys.readouterr().err


def test_diagnose_replans_every_row_as_asked(smoke_reproduction, tmp_path):
    from gap.cli import main

    out, _ = smoke_reproduction
    args = ["diagnose", "--run", str(out / "runs" / "blocks-gap"), "--task", "1", "--trials", "1"]
    args += ["--samples", "8", "--sequences", "2", "--starts", "1", "--workers", "1"]
    assert main([*args, "--replan-every", "5", "--out", str(tmp_path)]) == 0
    rows = sorted((tmp_path / "planning").glob("*/summary.json"))
    assert {row.parent.name for row in rows} == {
        "oracle",
        "sim-pixel",
        "sim-pixel-blur",
        "sim-blocks-gap",
        "learned-blocks-gap",
    }
    for row in rows:
        assert json.loads(row.read_text())["config"]["mpc"]["replan_every"] == 5


def test_diagnose_refuses_a_replan_interval_outside_the_plan(smoke_reproduction, capsys):
    from gap.cli import main

    out, _ = smoke_reproduction
    run = str(out / "runs" / "blocks-gap")
    assert main(["diagnose", "--run", run, "--task", "1", "--replan-every", "16"]) == 2
    assert "--replan-every must be between 1 and the plan's 15 steps" in capsys.readouterr().err


def test_eval_plans_with_a_shorter_horizon_and_refuses_a_longer_interval(
    smoke_reproduction, tmp_path, capsys
):
    from gap.cli import main

    out, _ = smoke_reproduction
    args = ["eval", "--run", str(out / "runs" / "blocks-gap"), "--task", "1", "--trials", "2"]
    args += ["--samples", "8", "--elites", "2", "--videos", "0", "--plan-horizon", "4"]
    assert main([*args, "--replan-every", "4", "--out", str(tmp_path)]) == 0
    stored = json.loads((tmp_path / "summary.json").read_text())["config"]
    assert stored["cem"]["horizon"] == 4 and stored["mpc"]["replan_every"] == 4
    capsys.readouterr()
    assert main([*args, "--replan-every", "5", "--out", str(tmp_path / "refused")]) == 2
    assert "--replan-every must be between 1 and the plan's 4 steps" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()


def test_damaged_files_of_a_reproduction_are_named_and_their_stages_run_again(
    smoke_reproduction, tmp_path, capsys
):
    out = tmp_path / "copy"
    shutil.copytree(smoke_reproduction[0], out)  # copy2 keeps the checkpoints' times
    evaluation = out / "eval" / "gap" / "task1" / "summary.json"

    def trials() -> list[dict]:  # what each trial did, without its planning time
        with open(evaluation.parent / "trials.csv") as file:
            return [{**row, "planning_seconds": None} for row in csv.DictReader(file)]

    before = trials()
    for damaged in (evaluation, out / "timings.json", out / "diagnose" / "task1" / "summary.json"):
        damaged.write_text(damaged.read_text()[:40])  # truncated mid-file
    capsys.readouterr()
    reproduce(SMOKE, out, device="cpu", video=VideoData(out / "data" / "blocks", "gap"))
    err = capsys.readouterr().err
    assert f"cannot read {evaluation}" in err and "Traceback" not in err
    assert json.loads(evaluation.read_text())["trials"] == 2  # evaluated again, whole
    assert trials() == before  # the same trials
    assert json.loads((out / "timings.json").read_text())
    table = out / "eval" / "standard" / "task2" / "trials.csv"
    whole = table.read_text()
    table.write_text(whole[: len(whole) - 30])  # its last row cut short
    capsys.readouterr()
    reproduce(SMOKE, out, device="cpu", video=VideoData(out / "data" / "blocks", "gap"))
    err = capsys.readouterr().err
    assert f"cannot read {table}: line 3 does not have the header's fields" in err
    assert "Traceback" not in err and table.read_text().count("\n") == whole.count("\n")
    (out / "preset.json").write_text("{")
    code, err = run_main(capsys, "reproduce", "--preset", "smoke", "--out", str(out))
    assert code == 2 and f"cannot read {out / 'preset.json'}" in err
    assert len(err.strip().splitlines()) == 1


def test_rerun_resumes_without_redoing_work(smoke_reproduction):
    out, report = smoke_reproduction
    checkpoint = out / "runs" / "blocks-gap" / "checkpoint.pt"
    stamp = checkpoint.stat().st_mtime_ns
    summary = (out / "eval" / "gap" / "task3" / "summary.json").read_text()
    video = VideoData(out / "data" / "blocks", "gap")
    again = reproduce(SMOKE, out, device="cpu", video=video)
    assert again == report
    assert checkpoint.stat().st_mtime_ns == stamp
    assert (out / "eval" / "gap" / "task3" / "summary.json").read_text() == summary
    (out / "timings.json").unlink()  # outputs there, but no times: the stages are not timed
    reproduce(SMOKE, out, device="cpu", video=video)
    table = (out / "report.md").read_text().split("## Time per stage")[1]
    assert "| experiment 2: gap on task 1 | found done, not timed |" in table
    assert "train gap on blocks" not in table  # nothing needed the model: not even visited
    assert "| 0.0 |" not in table


def _without_blocks_standard(source: Path, out: Path) -> Path:
    """A copy of the reproduction ``source`` without Standard's block run and its Task 1
    evaluation, so that the model is needed again."""
    shutil.copytree(source, out)
    shutil.rmtree(out / "runs" / "blocks-standard")
    shutil.rmtree(out / "eval" / "standard" / "task1")
    return out


def test_a_killed_reproduction_keeps_the_times_of_the_stages_it_finished(
    smoke_reproduction, tmp_path, monkeypatch
):
    from gap.reproduction import pipeline as module

    out = _without_blocks_standard(smoke_reproduction[0], tmp_path / "killed")
    (out / "timings.json").unlink()
    evaluate = module.evaluate_stage

    def killed(preset, folder, run, model, *args):
        if model == "standard":
            raise KeyboardInterrupt
        return evaluate(preset, folder, run, model, *args)

    monkeypatch.setattr(module, "evaluate_stage", killed)  # killed at Standard's evaluation
    with pytest.raises(KeyboardInterrupt):
        reproduce(SMOKE, out, device="cpu")
    times = json.loads((out / "timings.json").read_text())
    assert "train standard on blocks" in times and "collect blocks" in times
    assert (out / "runs" / "blocks-standard" / "checkpoint.pt").is_file()
    assert "experiment 2: standard on task 1" not in times


def test_a_stage_cut_off_keeps_its_time_and_its_resumed_run_adds_to_it(
    smoke_reproduction, tmp_path, monkeypatch
):
    from gap.reproduction import pipeline as module
    from gap.reproduction import stage_clock

    out = _without_blocks_standard(smoke_reproduction[0], tmp_path / "cut")
    monkeypatch.setattr(stage_clock, "HEARTBEAT_SECONDS", 0.05)
    train = module.train_stage

    def cut_off(preset, folder, scene, model, *args, **kwargs):
        if model == "standard":
            time.sleep(0.5)
            raise KeyboardInterrupt
        return train(preset, folder, scene, model, *args, **kwargs)

    monkeypatch.setattr(module, "train_stage", cut_off)
    with pytest.raises(KeyboardInterrupt):
        reproduce(SMOKE, out, device="cpu")
    name = "train standard on blocks"
    spent = json.loads((out / "timings-running.json").read_text())[name]
    assert spent >= 0.5
    resumed = {}

    def timed_train(preset, folder, scene, model, *args, **kwargs):
        began = time.perf_counter()
        run = train(preset, folder, scene, model, *args, **kwargs)
        resumed.setdefault((scene, model), time.perf_counter() - began)
        return run

    monkeypatch.setattr(module, "train_stage", timed_train)
    reproduce(SMOKE, out, device="cpu")
    times = json.loads((out / "timings.json").read_text())
    trained = resumed["blocks", "standard"]
    assert spent + trained <= times[name] <= spent + trained + 0.2
    assert not (out / "timings-running.json").exists()
    assert "a stage cut off by a kill keeps" in (out / "report.md").read_text()


def test_rerun_with_other_replanning_evaluates_again(smoke_reproduction, tmp_path):
    import shutil
    from dataclasses import replace

    source, _ = smoke_reproduction
    out = tmp_path / "copy"
    shutil.copytree(source, out)
    summary_file = out / "eval" / "gap" / "task1" / "summary.json"
    assert json.loads(summary_file.read_text())["config"]["mpc"]["replan_every"] == 15
    diagnosis = out / "diagnose" / "task1" / "summary.json"
    diagnosed_at = diagnosis.stat().st_mtime_ns
    preset = replace(SMOKE, replan_every=5, tasks=(1,))  # Task 1 is enough here
    text = reproduce(preset, out, device="cpu").read_text()
    assert json.loads(summary_file.read_text())["config"]["mpc"]["replan_every"] == 5
    assert "replanning every 5 steps" in text
    assert diagnosis.stat().st_mtime_ns == diagnosed_at  # its own settings did not change
    preset = replace(preset, diagnose=replace(preset.diagnose, trials=1))  # its own changed
    reproduce(preset, out, device="cpu")
    assert json.loads(diagnosis.read_text())["config"]["trials"] == 1


def test_oracle_moves_the_block_toward_its_goal():
    env = make_task_env(1)
    _, info = env.reset(seed=3)
    before = info["distances"]["block_distance"]
    planner = OraclePlanner(CEMConfig(samples=60, elites=6, iterations=2))
    records = run_episodes(
        [env], planner, [3], MPCConfig(replan_every=15, episode_steps=30), make_generator(0)
    )
    env.close()
    assert records[0].final_distance < before - 0.05


def test_simulator_planner_gives_the_same_plans_with_two_worker_processes():
    from gap.planning.oracle import SimulatorPlanner, pixel_frame_cost

    envs = [make_task_env(1) for _ in range(2)]
    observations = [env.reset(seed=s)[0] for env, s in zip(envs, (3, 4), strict=True)]
    starts = np.stack([o["observation"] for o in observations])
    config = CEMConfig(samples=12, elites=3, iterations=2)
    plans = []
    for workers in (1, 2):
        planner = SimulatorPlanner(config, pixel_frame_cost, workers=workers)
        try:
            plans.append(planner.plan(envs, observations, starts, make_generator(0)))
        finally:
            planner.close()
    assert np.array_equal(plans[0][0], plans[1][0]) and np.array_equal(plans[0][1], plans[1][1])
    assert np.array_equal(envs[0].render(), observations[0]["observation"])  # state restored


def test_latent_planner_plans_a_batch_inside_the_box(smoke_reproduction):
    from gap.models.registry import load_model
    from gap.planning.latent_mpc import LatentPlanner

    out, _ = smoke_reproduction
    model = load_model(out / "runs" / "blocks-gap", "cpu")
    planner = LatentPlanner(model, CEMConfig(samples=30, elites=3))
    envs = [make_task_env(1) for _ in range(3)]
    observations = [env.reset(seed=s)[0] for s, env in enumerate(envs)]
    starts = np.stack([o["observation"] for o in observations])
    actions, costs = planner.plan(envs, observations, starts, make_generator(0))
    again, _ = planner.plan(envs, observations, starts, make_generator(0))
    assert actions.shape == (3, 15, 4) and costs.shape == (3,)
    assert np.abs(actions).max() <= 1.0
    assert np.array_equal(actions, again)
    predicted = planner.predict_images(observations[0], starts[0], actions[0])
    assert predicted.shape == (15, 64, 64, 3) and predicted.dtype == np.uint8
    for env in envs:
        env.close()


def test_bf16_latent_planner_predicts_the_fp32_cost_of_its_plan(smoke_reproduction):
    from gap.models.registry import load_model
    from gap.planning.latent_mpc import LatentPlanner

    out, _ = smoke_reproduction
    model = load_model(out / "runs" / "door-standard", "cpu")
    config = CEMConfig(samples=64, elites=6)
    fast = LatentPlanner(model, config, precision="bf16")
    envs = [make_task_env(4) for _ in range(2)]
    observations = [env.reset(seed=s)[0] for s, env in enumerate(envs)]
    starts = np.stack([o["observation"] for o in observations])
    actions, costs = fast.plan(envs, observations, starts, make_generator(0))
    assert actions.shape == (2, 15, 4) and np.abs(actions).max() <= 1.0
    with torch.no_grad():
        z, z_goal = fast.latents(
            starts, np.stack([o["desired_goal"] for o in observations]), starts
        )
        exact = model.rollout_cost(z, torch.as_tensor(actions), z_goal).numpy()
    np.testing.assert_allclose(costs, exact, rtol=0.05)
    for env in envs:
        env.close()


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "gap.cli", *args], capture_output=True, text=True, timeout=120
    )


def run_main(capsys, *args: str) -> tuple[int, str]:
    """`gap ARGS` in this process (no interpreter start-up): its exit code and stderr."""
    from gap.cli import main

    try:
        code = main(list(args))
    except SystemExit as exit:  # argparse's own errors
        code = exit.code
    return code, capsys.readouterr().err


def test_eval_refuses_missing_model_and_wrong_scene(smoke_reproduction, tmp_path, capsys):
    out, _ = smoke_reproduction
    code, err = run_main(capsys, "eval", "--task", "1", "--trials", "1")
    assert code == 2 and "give --run" in err
    code, err = run_main(capsys, "eval", "--run", str(tmp_path), "--task", "1", "--trials", "1")
    assert code == 2 and "no checkpoint" in err
    door_run = str(out / "runs" / "door-gap")
    args = ["--task", "1", "--trials", "1", "--samples", "20", "--out", str(tmp_path / "e")]
    code, err = run_main(capsys, "eval", "--run", door_run, *args)
    assert code == 2 and "trained on gap/Door-v2" in err
    assert not (tmp_path / "e").exists()
    for flag in ("--cem-iterations", "--elites"):
        args = ["--oracle", "--task", "1", flag, "0", "--out", str(tmp_path / "e")]
        code, err = run_main(capsys, "eval", *args)
        assert code == 2 and f"{flag} must be a positive integer" in err
        assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_compare_pairs_two_evaluations_trial_by_trial(smoke_reproduction, tmp_path, capsys):
    from gap.cli import main
    from gap.experiments.compare import read_successes

    out, report = smoke_reproduction
    gap_eval, standard_eval = (out / "eval" / m / "task1" for m in ("gap", "standard"))
    gap_solved, standard_solved = (
        read_successes(f / "trials.csv") for f in (gap_eval, standard_eval)
    )
    only_gap = sum(gap_solved[s] and not standard_solved[s] for s in gap_solved)
    only_standard = sum(standard_solved[s] and not gap_solved[s] for s in gap_solved)
    assert main(["compare", str(gap_eval), str(standard_eval)]) == 0
    table = capsys.readouterr().out
    row = next(line for line in table.splitlines() if line.startswith(f"| {standard_eval} |"))
    assert row.split(" | ")[3:5] == [str(only_standard), str(only_gap)]
    trials = len(gap_solved)
    verdict = f"{trials} paired trials: {only_gap} only GAP solved, {only_standard} only Standard"
    assert verdict in report.read_text()  # the report's verdict pairs the same trials
    code, err = run_main(capsys, "compare", str(gap_eval), str(out / "eval" / "gap" / "task4"))
    assert code == 2 and "different tasks" in err
    # the same evaluation, as if run with another --seed
    other_seeds = [seed + 1 for seed in standard_solved]  # in the file's row order
    other = copy_evaluation(standard_eval, tmp_path / "other-trials", "seed", other_seeds)
    code, err = run_main(capsys, "compare", str(gap_eval), str(other))
    assert code == 2 and "different trials" in err and len(err.strip().splitlines()) == 1
    code, err = run_main(capsys, "compare", str(gap_eval), str(tmp_path))
    assert code == 2 and "not a `gap eval` output" in err


def copy_evaluation(evaluation: Path, folder: Path, column: str, values: list) -> Path:
    """A copy of a `gap eval` folder with one column of its trials.csv replaced."""
    shutil.copytree(evaluation, folder)
    with open(evaluation / "trials.csv") as file:
        rows = list(csv.DictReader(file))
    for row, value in zip(rows, values, strict=True):
        row[column] = str(value)
    with open(folder / "trials.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return folder


def test_compare_against_tests_two_groups_of_runs(smoke_reproduction, tmp_path, capsys):
    from gap.stats import compare_runs

    out, _ = smoke_reproduction
    source = out / "eval" / "standard" / "task1"
    solved = {"a1": [1, 1], "a2": [1, 0], "a3": [1, 1], "b1": [0, 0], "b2": [0, 1]}
    runs = {
        name: copy_evaluation(source, tmp_path / name, "success", s) for name, s in solved.items()
    }
    first, second = [str(runs[n]) for n in ("a1", "a2", "a3")], [str(runs["b1"]), str(runs["b2"])]
    from gap.cli import main

    assert main(["compare", *first, "--against", *second]) == 0
    table = capsys.readouterr().out
    assert "| first | 3 | 100%, 50%, 100% | 83.3% |" in table
    assert "| --against | 2 | 0%, 50% | 25.0% |" in table
    expected = compare_runs([1, 0.5, 1], [0, 0.5])
    assert (
        f"p = {expected.p_value:.2g} " in table and f"can give: {expected.smallest_p:.2g})" in table
    )
    code, err = run_main(capsys, "compare", first[0], "--against", *second)
    assert code == 2 and "at least two training runs each" in err
    code, err = run_main(capsys, "compare", first[0], first[0], "--against", *second)
    assert code == 2 and "given twice" in err
    door = str(out / "eval" / "standard" / "task4")
    code, err = run_main(capsys, "compare", *first, "--against", second[0], door)
    assert code == 2 and "different tasks" in err and len(err.strip().splitlines()) == 1


def test_eval_plans_with_weight_snapshots_and_compare_averages_them_per_run(
    tiny_blocks_path, tmp_path, capsys
):
    from gap.cli import main

    run = tmp_path / "run"
    training = ["train", "--data", str(tiny_blocks_path), "--model", "standard"]
    training += ["--preset", "smoke", "--out", str(run), "--no-progress", "--iterations", "4"]
    assert main([*training, "--snapshot-every", "2"]) == 0
    evaluation = ["eval", "--run", str(run), "--task", "1", "--trials", "2", "--samples", "20"]
    evaluation += ["--videos", "0"]
    code, err = run_main(capsys, *evaluation, "--iteration", "2", "3")
    assert code == 2 and "no weight snapshot of iteration 3; it has 2, 4" in err
    assert not (run / "eval").exists()  # refused before the first snapshot is planned with
    code, err = run_main(capsys, *evaluation, "--oracle", "--iteration", "2")
    assert code == 2 and "give --run" in err
    assert main([*evaluation, "--iteration", "2", "4"]) == 0
    printed = capsys.readouterr().out
    assert "at iteration 2" in printed and "mean over the 2 snapshots" in printed
    folders = [run / "eval" / f"task1-iter{i}" for i in (2, 4)]
    for iteration, folder in zip((2, 4), folders, strict=True):
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["model"] == {"run": str(run.resolve()), "iteration": iteration}
    # the snapshot of the last iteration is the checkpoint's model: the same plans
    assert main([*evaluation, "--out", str(tmp_path / "latest")]) == 0

    def outcomes(folder: Path) -> list[dict]:
        with open(folder / "trials.csv") as file:
            rows = list(csv.DictReader(file))
        return [{k: v for k, v in row.items() if k != "planning_seconds"} for row in rows]

    assert outcomes(folders[1]) == outcomes(tmp_path / "latest")
    assert outcomes(folders[0]) != outcomes(folders[1])  # another model, other final distances

    # two snapshots of one run are one observation, their mean; other runs count once each
    solved = {"x2": [1, 1], "x4": [1, 0], "y": [0, 0], "z": [1, 1], "w": [0, 1]}
    copies = {
        name: copy_evaluation(folders[0], tmp_path / name, "success", s)
        for name, s in solved.items()
    }
    for name in ("y", "z", "w"):  # other training runs
        summary_file = copies[name] / "summary.json"
        summary = json.loads(summary_file.read_text())
        summary["model"] = {"run": str(tmp_path / f"run-{name}"), "iteration": 2}
        summary_file.write_text(json.dumps(summary))
    first = [str(copies[n]) for n in ("x2", "x4", "y")]
    assert main(["compare", *first, "--against", str(copies["z"]), str(copies["w"])]) == 0
    table = capsys.readouterr().out
    assert "| first | 2 | 75% (2 snapshots, 50%-100%), 0% | 37.5% |" in table
    assert "2 training runs against 2" in table
    code, err = run_main(
        capsys, "compare", *first[:2], "--against", str(copies["z"]), str(copies["w"])
    )
    assert code == 2 and "at least two training runs each" in err
    code, err = run_main(
        capsys, "compare", first[0], first[2], "--against", first[1], str(copies["z"])
    )
    assert code == 2 and "evaluated on both sides" in err


def test_reproduce_refuses_another_preset_in_the_same_folder(smoke_reproduction):
    out, _ = smoke_reproduction
    result = run_cli("reproduce", "--preset", "quick", "--out", str(out))
    assert result.returncode == 2 and "another preset" in result.stderr


def test_reproduce_with_an_extra_model_trains_and_evaluates_only_that_one(
    smoke_reproduction, tmp_path
):
    import shutil
    from dataclasses import replace

    source, _ = smoke_reproduction
    out = tmp_path / "copy"
    shutil.copytree(source, out)
    checkpoint = out / "runs" / "blocks-gap" / "checkpoint.pt"
    trained_at = checkpoint.stat().st_mtime_ns
    models = ("gap", "standard", "gap-no-goal")
    preset = replace(SMOKE, models=models, tasks=(1, 4))  # one task per scene
    text = reproduce(preset, out, device="cpu").read_text()
    assert checkpoint.stat().st_mtime_ns == trained_at
    assert (out / "runs" / "door-gap-no-goal" / "checkpoint.pt").is_file()
    success_rows = [line for line in text.splitlines() if line.startswith("| gap-no-goal |")]
    assert len(success_rows) == 1 and success_rows[0].count("%]") == 2
    assert "| gap-no-goal (blocks-gap-no-goal) |" in text  # Experiment 1 was rerun


def test_reproduce_trains_seeds_and_gives_the_close_rivals_more(smoke_reproduction, tmp_path):
    source, _ = smoke_reproduction
    out = tmp_path / "seeds"
    shutil.copytree(source, out)
    models = ("gap", "standard", "gap-no-goal")
    preset = replace(SMOKE, models=models, tasks=(1,), diagnose_tasks=(), seeds=2, rival_seeds=True)
    text = reproduce(preset, out, device="cpu").read_text()
    for model in ("gap", "standard"):  # seeded: a second training with seed 1
        config = json.loads((out / "runs" / f"blocks-{model}-seed1" / "config.json").read_text())
        assert config["config"]["seed"] == 1
        assert (out / "eval" / f"{model}-seed1" / "task1" / "trials.csv").is_file()
    rates = {
        m: json.loads((out / "eval" / m / "task1" / "summary.json").read_text())["rate"]
        for m in ("gap", "gap-seed1", "standard", "standard-seed1", "gap-no-goal")
    }
    gap, standard = (
        (rates["gap"] + rates["gap-seed1"]) / 2,
        (rates["standard"] + rates["standard-seed1"]) / 2,
    )
    rival = rates["gap-no-goal"]
    close = abs(rival - gap) <= 0.10 and max(rival, gap) >= 0.05  # not both failing
    assert (out / "runs" / "blocks-gap-no-goal-seed1").is_dir() == (rival > standard or close)
    assert "| 1 | Standard |" in text and "GAP at or above every comparison" in text
    assert (out / "fig7.png").stat().st_size > 0


def test_each_training_seed_trains_on_its_own_collection_where_the_preset_says_so(tmp_path):
    out = tmp_path / "own-data"
    preset = replace(
        SMOKE, models=("gap",), tasks=(3,), diagnose_tasks=(), seeds=2, collection_per_seed=True
    )
    text = reproduce(preset, out, device="cpu").read_text()
    fingerprints = set()
    for seed, run in ((0, "door-gap"), (1, "door-gap-seed1")):
        data = json.loads((out / "runs" / run / "config.json").read_text())["data"]
        assert Path(data["path"]) == out / "data" / f"door-c{seed}"
        fingerprints.add(data["fingerprint"])
        description = json.loads((out / "data" / f"door-c{seed}" / "metadata.json").read_text())
        assert f"(seed {seed})" in description["description"]
    assert len(fingerprints) == 2 and not (out / "data" / "door").exists()
    assert "each training seed on its own collection" in text


def test_the_report_says_why_where_gap_is_significantly_below_a_rival(smoke_reproduction):
    out, _ = smoke_reproduction  # the smoke preset diagnoses Task 1
    summary = json.loads((out / "diagnose" / "task1" / "summary.json").read_text())
    below = Versus("standard", 1, -0.5, 0, 20, 20, 1e-6, None)
    even = Versus("standard", 2, 0.0, 3, 3, 20, 1.0, None)  # not significant: no row
    lines = shortfall_rows(out, [below, even])
    planning = summary["planning"]
    dynamics, cost = planning["blocks-gap"], planning["sim + blocks-gap cost"]
    rows = [line for line in lines if line.startswith(("| 1 |", "| 2 |"))]
    assert len(rows) == 1
    oracle = planning["oracle"]
    assert rows[0].startswith(f"| 1 | Standard | {dynamics:.0%} | {cost:.0%} | {oracle:.0%} |")
    reading = rows[0].rsplit(" | ", 1)[1].rstrip(" |")
    assert ("its cost" in reading) == (oracle - cost > 0.2)
    assert ("its dynamics" in reading) == (cost - dynamics > 0.2)
    assert reading == "neither link alone" or reading.startswith("its ")
    assert shortfall_rows(out, [even]) == []


def test_reproduce_refuses_no_video_with_video_data(tmp_path):
    result = run_cli(
        "reproduce", "--preset", "smoke", "--no-video", "--video-data", str(tmp_path),
        "--video-format", "bair", "--out", str(tmp_path / "r"),
    )  # fmt: skip
    assert result.returncode == 2 and "contradict" in result.stderr
    assert not (tmp_path / "r").exists()


@pytest.fixture
def planned_preset(monkeypatch):
    """The preset `gap reproduce` would run with, recorded instead of running it (the
    stages themselves are tested above): a dict whose "preset" each call sets."""
    from gap.commands import reproduce as module

    planned = {}

    def record(preset, out, device, video, ray, tables):
        planned["preset"], planned["tables"] = preset, tables
        return out / "report.md"

    monkeypatch.setattr(module, "reproduce", record)
    return planned


def test_reproduce_cost_flag_sets_every_evaluation_s_cost(tmp_path, planned_preset, capsys):
    args = ["--preset", "smoke", "--no-video", "--out", str(tmp_path)]
    code, _ = run_main(capsys, "reproduce", *args, "--cost", "latent-ramp")
    expected = replace(PRESETS["smoke"], cost="latent-ramp")
    assert code == 0 and planned_preset["preset"] == expected
    code, _ = run_main(capsys, "reproduce", *args)
    assert code == 0 and planned_preset["preset"].cost == PRESETS["smoke"].cost == "latent"
    code, err = run_main(capsys, "reproduce", *args, "--cost", "pixels")
    assert code == 2 and "invalid choice: 'pixels'" in err


def test_reproduce_seeds_flag_sets_the_seed_count(tmp_path, planned_preset, capsys):
    args = ["--preset", "compare", "--no-video", "--out", str(tmp_path)]
    code, _ = run_main(capsys, "reproduce", *args, "--seeds", "1")
    assert code == 0 and planned_preset["preset"] == replace(PRESETS["compare"], seeds=1)
    assert planned_preset["preset"].seeds_of("gap") == (0,)
    code, _ = run_main(capsys, "reproduce", *args)
    assert code == 0 and planned_preset["preset"].seeds_of("gap") == (0, 1, 2)
    for bad in ("0", "two"):
        code, err = run_main(capsys, "reproduce", *args, "--seeds", bad)
        assert code == 2 and f"--seeds {bad!r}: give a whole number" in err


def test_reproduce_tables_flag_names_a_folder_beside_out(tmp_path, planned_preset, capsys):
    args = ["--preset", "smoke", "--no-video", "--out", str(tmp_path / "out")]
    code, _ = run_main(capsys, "reproduce", *args, "--tables", str(tmp_path / "tables"))
    assert code == 0 and planned_preset["tables"] == tmp_path / "tables"
    code, err = run_main(capsys, "reproduce", *args, "--tables", str(tmp_path / "out"))
    assert code == 2 and "--tables must be another folder than --out" in err


def test_reproduce_refuses_an_unknown_model(tmp_path):
    result = run_cli(
        "reproduce", "--preset", "smoke", "--models", "gap,vae", "--out", str(tmp_path)
    )
    assert result.returncode == 2 and "unknown model 'vae'" in result.stderr


def test_reproduce_models_all_are_the_paper_s_six_systems():
    from gap.commands.reproduce import _model_list

    assert _model_list("all") == PRESETS["compare"].models == PRESETS["paper"].models
    assert set(_model_list("all")) == {
        "gap",
        "gap-no-goal",
        "gap-no-residual",
        "standard",
        "inverse",
        "rig",
    }


@pytest.mark.parametrize("residual", [False, True])
def test_fast_rollout_cost_equals_stepping_the_dynamics(residual):
    from gap.models.blocks import Dynamics

    torch.manual_seed(0)
    dynamics = Dynamics(256, 4, residual=residual).eval()
    z, target = torch.randn(7, 256), torch.randn(7, 256)
    actions = torch.rand(7, 5, 4) * 2 - 1
    state, expected = z, torch.zeros(7)
    with torch.no_grad():
        for h in range(5):
            state = dynamics(state, actions[:, h])
            expected += (state - target).square().mean(dim=-1) / 5
        fast = dynamics.rollout_cost(z, actions, target)
    torch.testing.assert_close(fast, expected, rtol=1e-5, atol=1e-6)


def test_report_names_the_dynamics_init_of_new_and_older_run_folders(tmp_path):
    from gap.reproduction.report import _objective

    cases = {
        "a": ({"dynamics_init_scale": 0.0}, "paper's + zero-initialised dynamics"),
        "b": (
            {"dynamics_init_scale": 0.03},
            "paper's + dynamics' last layer initialised at 0.03 x He",
        ),
        "c": ({"zero_init_dynamics": True}, "paper's + zero-initialised dynamics"),
        "d": ({"zero_init_dynamics": False}, "paper's"),
        "f": ({"action_contrast_weight": 0.0}, "paper's"),  # a removed option, off
    }
    for model, (model_config, expected) in cases.items():
        run = tmp_path / "runs" / f"blocks-{model}"
        run.mkdir(parents=True)
        (run / "config.json").write_text(json.dumps({"config": {"model_config": model_config}}))
        assert _objective(tmp_path, model) == expected


def test_rerun_with_a_larger_budget_resumes_training_and_redoes_what_used_the_model(
    smoke_reproduction, tmp_path
):
    import shutil
    from dataclasses import replace

    source, _ = smoke_reproduction
    out = tmp_path / "copy"
    shutil.copytree(source, out)  # copy2: the modification times stay
    outputs = [
        out / "eval" / "gap" / "task1" / "summary.json",
        out / "diagnose" / "task1" / "summary.json",
        out / "model-error" / "model_error.csv",
    ]
    before = [path.stat().st_mtime_ns for path in outputs]
    door_eval = out / "eval" / "gap" / "task4" / "summary.json"
    door_before = door_eval.stat().st_mtime_ns
    budgets = {**SMOKE.scene_budgets, "blocks": (5, 6)}  # 4 -> 6 iterations
    preset = replace(SMOKE, tasks=(1, 4), scene_budgets=budgets)
    reproduce(preset, out, device="cpu")
    metrics = json.loads((out / "runs" / "blocks-gap" / "metrics.json").read_text())
    assert metrics["iteration"] == 6  # resumed, not trained again from the start
    assert all(path.stat().st_mtime_ns > t for path, t in zip(outputs, before, strict=True))
    assert door_eval.stat().st_mtime_ns == door_before  # the door's models did not change


def test_an_output_is_out_of_date_once_a_latent_or_rig_run_it_used_trained_further(tmp_path):
    import os

    from gap.reproduction.folder import trained_since

    latent, rig = tmp_path / "latent", tmp_path / "rig"
    (rig / "policy").mkdir(parents=True)
    latent.mkdir()
    checkpoint, pointer = latent / "checkpoint.pt", rig / "policy" / "latest.json"
    output = tmp_path / "summary.json"
    for path in (checkpoint, pointer, output):
        path.write_text("{}")
    os.utime(output, ns=(2_000, 2_000))
    for run, model_file in ((latent, checkpoint), (rig, pointer)):
        os.utime(model_file, ns=(1_000, 1_000))
        assert not trained_since(output, [run, None])
        os.utime(model_file, ns=(3_000, 3_000))  # the model trained after the output
        assert trained_since(output, [run])
        os.utime(model_file, ns=(1_000, 1_000))
    assert not trained_since(tmp_path / "missing.json", [latent, rig])


def test_a_latent_run_trained_again_from_the_start_leaves_its_outputs_standing(tmp_path):
    import os
    from datetime import UTC, datetime

    from gap.reproduction.folder import trained_since

    run, output = tmp_path / "run", tmp_path / "summary.json"
    run.mkdir()
    output.write_text("{}")
    os.utime(output, (1_000, 1_000))
    (run / "checkpoint.pt").write_text("newer than the output in every case")

    def starts(*entries: tuple[int, int, int]) -> None:
        history = [
            {
                "started": datetime.fromtimestamp(at, UTC).isoformat(timespec="seconds"),
                "from_iteration": start,
                "iterations": budget,
            }
            for at, start, budget in entries
        ]
        (run / "config.json").write_text(json.dumps({"history": history}))

    starts((500, 0, 10), (2_000, 0, 10))  # the same training again, on another machine
    assert not trained_since(output, [run])
    starts((500, 0, 10), (2_000, 10, 10))  # a start that found the training done
    assert not trained_since(output, [run])
    starts((500, 0, 10), (900, 10, 20))  # trained further before the output was written
    assert not trained_since(output, [run])
    starts((500, 0, 10), (2_000, 4, 10), (2_100, 10, 20))  # resumed, then trained further
    assert trained_since(output, [run])

"""Scale-out: Ray for collection, evaluation and the reproduction's runs; `gap train --nproc`.

Real clusters on this machine: one started with `ray start --head` and joined by address,
and one inside this process (`ray.init`, 2 CPUs, no dashboard); real 2-process Gloo training.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from gap.commands.train import train
from gap.data.collect import CollectConfig, collect
from gap.errors import GapError
from gap.experiments import evaluate_ray
from gap.experiments.evaluate import EvalConfig, build_planner, evaluate
from gap.planning.cem import CEMConfig
from gap.reproduction.presets import PRESETS
from gap.reproduction.stages import train_stage
from gap.scaleout import ray_cluster as cluster_support
from gap.training.distributed import spawn
from gap.training.presets import smoke

GAP = [sys.executable, "-m", "gap.cli"]
SMALL = CollectConfig("blocks", episodes=4, steps=3, workers=1, shard_episodes=1)
CEM = CEMConfig(samples=20, elites=4)


def contents(folder: Path) -> dict[str, bytes]:
    """A dataset folder's bytes: every file but the HDF5 one as is, and of that every array
    and attribute, decoded. h5py's LZF compressor does not reproduce its output bytes (two
    local collections of the same seed were measured to differ by 6 bytes in one chunk,
    with equal arrays), so the container itself is not compared."""
    import h5py

    found = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.suffix != ".hdf5"}

    def visit(name: str, item) -> None:
        found[f"attrs:{name}"] = repr(sorted((k, repr(v)) for k, v in item.attrs.items())).encode()
        if isinstance(item, h5py.Dataset):
            array = item[()]
            found[name] = repr((array.dtype, array.shape)).encode() + array.tobytes()

    with h5py.File(folder / "main_data.hdf5", "r") as file:
        file.visititems(visit)
    return found


def trials(folder: Path) -> list[dict]:
    """The per-trial table without the planning times (wall clock)."""
    with open(folder / "trials.csv") as file:
        return [
            {k: v for k, v in row.items() if k != "planning_seconds"}
            for row in csv.DictReader(file)
        ]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def local_dataset(tmp_path_factory):
    return collect(SMALL, tmp_path_factory.mktemp("local") / "blocks")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, tiny_blocks_path):
    run_dir = tmp_path_factory.mktemp("run") / "gap"
    train(None, smoke("gap"), str(tiny_blocks_path), str(run_dir), None, False)
    return run_dir


@pytest.fixture(scope="module")
def ray_cluster():
    import ray

    ray.init(
        num_cpus=2, include_dashboard=False, runtime_env={"env_vars": cluster_support.WORKER_ENV}
    )
    yield ray
    ray.shutdown()


# Runs first, before the in-process cluster exists: `ray stop` ends every Ray process here.
def test_cluster_started_by_address_collects_the_same_dataset(local_dataset, tmp_path):
    port = free_port()
    ray_cli = Path(sys.executable).with_name("ray")
    start = [str(ray_cli), "start", "--head", "--node-ip-address", "127.0.0.1"]
    start += ["--port", str(port), "--num-cpus", "2", "--include-dashboard", "false"]
    # token authentication (Ray's default) needs a token shared by head and driver: off here
    env = os.environ | {"RAY_AUTH_MODE": "disabled"}
    subprocess.run(
        [*start, "--disable-usage-stats"], check=True, capture_output=True, timeout=120, env=env
    )
    try:
        args = ["collect", "blocks", "--episodes", "4", "--steps", "3", "--seed", "0"]
        args += ["--ray", f"127.0.0.1:{port}", "--out", str(tmp_path / "blocks")]
        result = subprocess.run([*GAP, *args], capture_output=True, text=True, timeout=180, env=env)
        assert result.returncode == 0, result.stderr
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], capture_output=True, timeout=120, env=env)
    # shard_episodes differ (10 by default here, 1 locally): the dataset may not depend on it
    assert contents(tmp_path / "blocks") == contents(local_dataset) | {
        "collect_config.json": (tmp_path / "blocks" / "collect_config.json").read_bytes()
    }
    stored = json.loads((tmp_path / "blocks" / "collect_config.json").read_text())
    assert stored == json.loads((local_dataset / "collect_config.json").read_text()) | {
        "workers": 2,
        "shard_episodes": 10,
    }


def test_ray_collection_matches_a_local_one(ray_cluster, local_dataset, tmp_path):
    path = collect(SMALL, tmp_path / "blocks", ray="local")
    assert contents(path) == contents(local_dataset)
    assert not (tmp_path / "blocks.partial").exists()


def test_ray_evaluation_matches_local(ray_cluster, smoke_run, tmp_path):
    config = EvalConfig(task=1, trials=3, batch=2, videos=1, cem=CEM)  # two batches
    planner, name = build_planner(str(smoke_run), False, "cpu", CEM)
    local = evaluate(planner, name, config, tmp_path / "local", progress=False)
    spec = evaluate_ray.PlannerSpec(str(smoke_run), oracle=False, device="cpu")
    remote = evaluate_ray.evaluate("local", spec, config, tmp_path / "ray", progress=False)
    assert trials(tmp_path / "ray") == trials(tmp_path / "local")
    assert (remote.successes, remote.mean_final_distance) == (
        local.successes,
        local.mean_final_distance,
    )
    assert (tmp_path / "ray" / "episodes.gif").stat().st_size > 0


def test_ray_evaluation_of_a_weight_snapshot_matches_local(ray_cluster, smoke_run, tmp_path):
    import shutil

    from gap.models.config import ModelConfig
    from gap.models.registry import build_model
    from gap.runs import save_checkpoint, snapshot_path

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    torch.manual_seed(1)  # a snapshot whose weights are not the checkpoint's
    other = build_model(payload["model_name"], ModelConfig.from_dict(payload["model_config"]))
    snapshot = {key: payload[key] for key in ("model_name", "model_config")}
    save_checkpoint(
        snapshot_path(run, 1), {**snapshot, "iteration": 1, "model": other.state_dict()}
    )
    config = EvalConfig(task=1, trials=2, batch=2, videos=0, cem=CEM)
    for name, iteration in (("checkpoint", None), ("local", 1)):
        planner, planner_name = build_planner(str(run), False, "cpu", CEM, iteration=iteration)
        evaluate(planner, planner_name, config, tmp_path / name, progress=False)
    spec = evaluate_ray.PlannerSpec(str(run), oracle=False, device="cpu", iteration=1)
    evaluate_ray.evaluate("local", spec, config, tmp_path / "ray", progress=False)
    assert trials(tmp_path / "ray") == trials(tmp_path / "local")
    assert trials(tmp_path / "local") != trials(tmp_path / "checkpoint")


def _ray_worker_pids(name: str) -> list[int]:
    """Ray workers titled ``ray::<name>`` while they run that task."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                title = (entry / "cmdline").read_bytes().split(b"\0")[0].decode()
            except OSError:
                continue
            if title.startswith("ray::") and name in title:
                pids.append(int(entry.name))
    return pids


def test_killed_training_task_is_retried_and_resumes(ray_cluster, tiny_blocks_path, tmp_path):
    # a checkpoint every 3; no per-scene budget, so the blocks train for 30
    preset = replace(PRESETS["smoke"], iterations=30, scene_budgets={})
    job = cluster_support.Job(
        "train gap",
        train_stage,
        (preset, tmp_path, "blocks", "gap", tiny_blocks_path, "cpu", False),
    )
    done: dict = {}
    runner = threading.Thread(
        target=lambda: done.update(cluster_support.fan_out("local", [job], "train"))
    )
    runner.start()
    checkpoint = tmp_path / "runs" / "blocks-gap" / "checkpoint.pt"
    deadline = time.time() + 60
    while time.time() < deadline and not checkpoint.exists():
        time.sleep(0.05)
    pids = _ray_worker_pids("_run_job")
    assert checkpoint.exists() and len(pids) == 1
    os.kill(pids[0], signal.SIGKILL)
    runner.join(timeout=120)
    assert not runner.is_alive()
    run_dir, _ = done["train gap"]
    history = json.loads((run_dir / "config.json").read_text())["history"]
    assert len(history) == 2 and 0 < history[1]["from_iteration"] < 30
    assert torch.load(checkpoint, weights_only=False)["iteration"] == 30


def _parameters(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path / "checkpoint.pt", weights_only=False)["model"]


def _noise_free(context, *args):
    """`train` with the posterior mean for every sample, so that no run draws noise."""
    from gap.models.blocks import DiagonalGaussian

    DiagonalGaussian.rsample = lambda self, generator=None: self.mean
    return train(context, *args)


def test_two_gloo_processes_match_one_on_the_same_global_batch(
    tiny_blocks_path, tmp_path, monkeypatch
):
    """Without the posterior noise (each rank draws its own for its half of the batch), 2
    ranks on halves of the global batch of 8 train like 1 process on all of it: after 4
    Adam steps the parameters differ by under 5 % of how far they moved (2.7 % measured; not
    float-exact, see the README). The 2-rank run then resumes from its checkpoint."""
    from gap.models.blocks import DiagonalGaussian
    from gap.models.registry import build_model

    monkeypatch.setattr(DiagonalGaussian, "rsample", lambda self, generator=None: self.mean)
    config = replace(smoke("gap"), iterations=4, batch_size=8, precision="fp32")
    data = str(tiny_blocks_path)
    one = train(None, config, data, str(tmp_path / "one"), None, False)
    two = spawn(2, "cpu", _noise_free, config, data, str(tmp_path / "two"), None, False)
    assert one.iteration == two.iteration == 4
    torch.manual_seed(config.seed)
    initial = build_model("gap", config.model_config).state_dict()
    a, b = _parameters(tmp_path / "one"), _parameters(tmp_path / "two")
    moved = sum(float((a[k] - initial[k]).square().sum()) for k in a) ** 0.5
    apart = sum(float((a[k] - b[k]).square().sum()) for k in a) ** 0.5
    assert moved > 0 and apart < 0.05 * moved, (apart, moved)
    assert (tmp_path / "two" / "metrics.json").is_file()
    assert list((tmp_path / "two" / "tb").iterdir())
    more = replace(config, iterations=6)
    resumed = spawn(2, "cpu", train, more, data, str(tmp_path / "two"), None, False)
    assert (resumed.resumed_from, resumed.iteration) == (4, 6)
    assert torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=False)["iteration"] == 6


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*GAP, *args], capture_output=True, text=True, timeout=120)


def test_bad_inputs_give_one_clear_line(tiny_blocks_path, tmp_path):
    unreachable = run_cli(
        "collect",
        "blocks",
        "--episodes",
        "1",
        "--ray",
        f"127.0.0.1:{free_port()}",
        "--out",
        str(tmp_path / "x"),
    )
    assert unreachable.returncode == 2
    lines = unreachable.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and "gap collect: error: cannot reach a Ray cluster at 127.0.0.1:" in lines[0]
    )
    base = ["train", "--data", str(tiny_blocks_path), "--model", "gap", "--preset", "smoke"]
    zero = run_cli(*base, "--out", str(tmp_path / "r0"), "--nproc", "0")
    assert zero.returncode == 2
    assert zero.stderr.strip().splitlines() == [
        "gap train: error: --nproc must be at least 1, got 0"
    ]
    gpus = torch.cuda.device_count()
    wanted = max(2, gpus + 1)
    many = run_cli(*base, "--out", str(tmp_path / "r1"), "--nproc", str(wanted), "--device", "cuda")
    assert many.returncode == 2
    assert many.stderr.strip().splitlines() == [
        f"gap train: error: --nproc {wanted} needs {wanted} GPUs, but this machine has {gpus}"
    ]
    uneven = run_cli(*base, "--out", str(tmp_path / "r2"), "--nproc", "3")
    assert uneven.returncode == 2 and "does not split evenly over --nproc 3" in uneven.stderr
    assert not any((tmp_path / name).exists() for name in ("x", "r0", "r1", "r2"))


def test_missing_ray_is_one_clear_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with (
        pytest.raises(GapError, match=r"--ray needs the ray package: pip install"),
        cluster_support.cluster("auto"),
    ):
        pass


def test_training_imports_no_mujoco():
    code = "import sys, gap.training.trainer, gap.commands.train, gap.data; "
    code += "print('mujoco' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.stdout.strip() == "False"

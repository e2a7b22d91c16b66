"""Ray against the local path (collection, evaluation) and 2 Gloo ranks against 1 process.

    python bench/scaleout.py --data DATA --run RUN  (e.g. reproduce/quick/data/blocks and
    reproduce/quick/runs/blocks-gap)

Collection: 40 block episodes x 50 steps in shards of 5, 2 local processes against a local
Ray cluster of 2 CPUs. Evaluation: 20 Task 1 trials in batches of 10 with the paper's CEM,
one process against 2 Ray actors. Training: the quick preset at horizon 15 (batch 32),
ms per iteration from TensorBoard after iteration 20, 1 process against `--nproc 2`.
Prints one JSON object; time it alone (other torch processes slow it 10-60x).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def collection(root: Path) -> dict:
    import ray

    from gap.data.collect import CollectConfig, collect
    from gap.scaleout.ray_cluster import WORKER_ENV

    config = CollectConfig("blocks", episodes=40, steps=50, workers=2, shard_episodes=5)
    began = time.perf_counter()
    collect(config, root / "local")
    local = time.perf_counter() - began
    began = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": WORKER_ENV})
    init = time.perf_counter() - began
    began = time.perf_counter()
    collect(config, root / "ray", ray="local")
    remote = time.perf_counter() - began
    n = config.episodes
    return {"local_episodes_per_s": n / local, "ray_episodes_per_s": n / remote, "ray_init_s": init}


def evaluation(root: Path, run: str) -> dict:
    import ray

    from gap.experiments import evaluate_ray
    from gap.experiments.evaluate import EvalConfig, build_planner, evaluate

    config = EvalConfig(task=1, trials=20, batch=10, videos=0)
    planner, name = build_planner(run, False, "cpu", config.cem)
    began = time.perf_counter()
    evaluate(planner, name, config, root / "eval-local", progress=False)
    local = time.perf_counter() - began
    spec = evaluate_ray.PlannerSpec(run, False, "cpu")
    began = time.perf_counter()
    evaluate_ray.evaluate("local", spec, config, root / "eval-ray", progress=False)
    remote = time.perf_counter() - began
    ray.shutdown()
    rows = [
        [line.rsplit(",", 1)[0] for line in (root / d / "trials.csv").read_text().splitlines()]
        for d in ("eval-local", "eval-ray")
    ]
    return {
        "local_trials_per_s": config.trials / local,
        "ray_trials_per_s": config.trials / remote,
        "same_trials": rows[0] == rows[1],
    }


def training(root: Path, data: str) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from gap.commands.train import train
    from gap.training.distributed import spawn
    from gap.training.presets import quick

    never = 10**6
    config = replace(
        quick("gap"),
        iterations=60,
        horizon_every=1,
        log_every=10,
        eval_every=never,
        eval_samples=4,
        checkpoint_every=never,
        image_every=never,
    )
    result = {}
    for nproc in (1, 2):
        job = (config, data, str(root / f"train{nproc}"), None, False)
        train(None, *job) if nproc == 1 else spawn(nproc, "cpu", train, *job)
        events = EventAccumulator(str(root / f"train{nproc}" / "tb")).Reload()
        rates = [e.value for e in events.Scalars("perf/iterations_per_s") if e.step > 20]
        result[f"ms_per_iteration_nproc{nproc}"] = 1000 * len(rates) / sum(rates)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a block dataset (gap collect)")
    parser.add_argument("--run", required=True, help="a trained block-scene run directory")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        figures = {**collection(root), **evaluation(root, args.run), **training(root, args.data)}
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()

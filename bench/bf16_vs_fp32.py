"""Do bf16 autocast and fp32 give equivalent training? Two short runs, one seed, both curves.

Trains the same model twice from the same initialisation and batches, once with
``--precision fp32`` and once with ``--precision bf16`` (channels-last in both), and plots
the training loss and the held-out multi-step error of both against iterations, with the
wall-clock time of each run, into a PNG (docs/bf16_vs_fp32.png by default).

    .venv/bin/python bench/bf16_vs_fp32.py --data DATASET [--model gap] [--iterations 1500]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from gap.data import load  # noqa: E402
from gap.training.presets import quick  # noqa: E402
from gap.training.trainer import Trainer  # noqa: E402


def scalars(run_dir: Path, tag: str) -> tuple[list[int], list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tb")).Reload()
    points = events.Scalars(tag)
    return [p.step for p in points], [p.value for p in points]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--model", default="gap")
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--out", default="docs/bf16_vs_fp32.png")
    args = parser.parse_args()

    dataset = load(args.data)
    base = replace(
        quick(args.model),
        iterations=args.iterations,
        episodes=min(args.episodes, dataset.num_episodes),
        device="cpu",
        log_every=25,
        eval_every=max(args.iterations // 10, 1),
        checkpoint_every=args.iterations,
        image_every=args.iterations,
    )
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for precision in ("fp32", "bf16"):
            run_dir = Path(tmp) / precision
            started = time.perf_counter()
            Trainer(replace(base, precision=precision), dataset, run_dir, progress=True).run()
            seconds = time.perf_counter() - started
            metric = "heldout/image_mse" if args.model != "inverse" else "heldout/action_mse"
            held = [
                json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()
            ]
            results[precision] = {
                "seconds": seconds,
                "loss": scalars(run_dir, "loss/total"),
                "heldout": (
                    [m["iteration"] for m in held],
                    [m.get(metric, float("nan")) for m in held],
                ),
                "metric": metric,
            }
            last = held[-1].get(metric)
            print(
                f"{precision}: {seconds:.0f} s, final loss {results[precision]['loss'][1][-1]:.3f},"
                f" final {metric} {last:.5f}"
            )

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for precision, style in (("fp32", "-"), ("bf16", "--")):
        r = results[precision]
        label = f"{precision} ({r['seconds']:.0f} s)"
        axes[0].plot(*r["loss"], style, label=label)
        axes[1].plot(*r["heldout"], style + "o", label=label, markersize=3)
    axes[0].set(title=f"{args.model}: training loss (per 25 iterations)", xlabel="iteration")
    axes[1].set(title=f"held-out {results['fp32']['metric'].split('/')[-1]}", xlabel="iteration")
    axes[0].set_yscale("log")
    for ax in axes:
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

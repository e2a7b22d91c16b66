"""`gap ensemble`: train a dynamics ensemble on a trained model's frozen encoder, for the
planner's disagreement penalty (`gap eval --disagreement`; docs/models.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gap.training.ensemble import EnsembleConfig


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = EnsembleConfig()
    parser.add_argument("--run", required=True, help="run directory of a trained model")
    parser.add_argument("--data", help="its dataset (default: the one its config.json names)")
    parser.add_argument("--members", type=int, default=defaults.members)
    parser.add_argument(
        "--windows",
        type=int,
        default=defaults.windows,
        help="training windows of the model's episodes, encoded once",
    )
    parser.add_argument("--iterations", type=int, default=defaults.iterations)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument(
        "--eval-windows",
        type=int,
        default=defaults.eval_windows,
        help="held-out windows the members are scored on",
    )
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from gap.models.ensemble import ENSEMBLE_FILE, save_ensemble
    from gap.training.checkpoint import git_commit
    from gap.training.ensemble import describe, load_trained_run, train_ensemble
    from gap.training.runtime import resolve_device

    run_dir = Path(args.run)
    config = EnsembleConfig(
        members=args.members,
        windows=args.windows,
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        eval_windows=args.eval_windows,
    )
    config.validate()
    device = resolve_device(args.device)
    model, data, data_path, dataset = load_trained_run(run_dir, args.data, device)
    ensemble, info = train_ensemble(
        model, dataset, data, config, device, progress=not args.no_progress
    )
    info |= {"data": data_path, "git_commit": git_commit()}
    save_ensemble(run_dir / ENSEMBLE_FILE, ensemble, info)
    print(
        f"gap ensemble: {config.members} members; {describe(info)}; wrote {run_dir / ENSEMBLE_FILE}"
    )
    return 0

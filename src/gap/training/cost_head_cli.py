"""`gap cost-head`: train a head that predicts a trained model's blurred pixel planning cost
from its latents, so that `gap eval --cost image-blur-head` plans at a latent cost's speed
(docs/models.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gap.training.cost_head import CostHeadConfig


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = CostHeadConfig()
    parser.add_argument("--run", required=True, help="run directory of a trained model")
    parser.add_argument("--data", help="its dataset (default: the one its config.json names)")
    parser.add_argument(
        "--windows",
        type=int,
        default=defaults.windows,
        help="training windows of the model's episodes; each gives 1 + (2 + R) H decoded latents",
    )
    parser.add_argument(
        "--random-rollouts",
        type=int,
        default=defaults.random_rollouts,
        help="rollouts along uniformly random actions per window",
    )
    parser.add_argument(
        "--episode-goals",
        type=float,
        default=defaults.episode_goal_fraction,
        help="at least this share of the windows' goals drawn from anywhere in the episode",
    )
    parser.add_argument("--iterations", type=int, default=defaults.iterations)
    parser.add_argument(
        "--rounds",
        type=int,
        default=defaults.rounds,
        help="rounds of planning with the head from training starts, what CEM reached then"
        " decoded and added, and the head fitted again (0: none)",
    )
    parser.add_argument(
        "--round-starts", type=int, default=defaults.round_starts, help="starts per round"
    )
    parser.add_argument(
        "--round-iterations",
        type=int,
        default=defaults.round_iterations,
        help="fitting iterations after each round",
    )
    parser.add_argument(
        "--eval-windows",
        type=int,
        default=defaults.eval_windows,
        help="held-out windows and starts the head is scored on",
    )
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument(
        "--blur", type=float, default=defaults.blur, help="the cost's blur sigma, in pixels"
    )
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from gap.models.cost_head import COST_HEAD_FILE, save_cost_head
    from gap.training.checkpoint import git_commit
    from gap.training.cost_head import describe, train_cost_head
    from gap.training.ensemble import load_trained_run
    from gap.training.runtime import resolve_device

    run_dir = Path(args.run)
    config = CostHeadConfig(
        windows=args.windows,
        random_rollouts=args.random_rollouts,
        episode_goal_fraction=args.episode_goals,
        iterations=args.iterations,
        rounds=args.rounds,
        round_starts=args.round_starts,
        round_iterations=args.round_iterations,
        eval_windows=args.eval_windows,
        batch_size=args.batch_size,
        lr=args.lr,
        blur=args.blur,
        seed=args.seed,
    )
    config.validate()
    device = resolve_device(args.device)
    model, data, data_path, dataset = load_trained_run(run_dir, args.data, device)
    head, info = train_cost_head(
        model, dataset, data, config, device, progress=not args.no_progress
    )
    info |= {"data": data_path, "git_commit": git_commit()}
    save_cost_head(run_dir / COST_HEAD_FILE, head, info)
    print(f"gap cost-head: {describe(info)}; wrote {run_dir / COST_HEAD_FILE}")
    return 0

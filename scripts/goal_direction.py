"""Do relabelled goals tell a model which way a block should move? Over training samples
drawn by `gap train`'s own sampler (an episode, a 30-frame chunk, a window of W steps inside
it), the share of block moves in the window that take the block farther from its position
in the goal frame, and the share of blocks away from their goal position at the window's
start that end it closer (the arrival a model can predict without reading the actions):
with the chunk-end goal (the paper's), and with goal frames drawn from the whole episode
for half or all of the samples (`gap train --episode-goals P`; docs/models.md).

    .venv/bin/python scripts/goal_direction.py --data reproduce/quick/data/blocks
"""

from __future__ import annotations

import argparse

import numpy as np

from gap.data.storage import load
from gap.training.batches import SubTrajectorySampler


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="a block dataset written by `gap collect`")
    parser.add_argument("--samples", type=int, default=200_000)
    parser.add_argument("--window", type=int, default=15, help="actions in the window")
    parser.add_argument("--chunk-length", type=int, default=30)
    parser.add_argument("--min-move", type=float, default=0.01, help="metres moved that count")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    dataset = load(args.data)
    blocks = dataset.states["block_pos"]  # (episodes, frames, blocks, 2)
    for fraction in (0.0, 0.5, 1.0):
        sampler = SubTrajectorySampler(dataset, args.chunk_length, 0, fraction)
        # the same seed for every fraction: the same windows, only the goals differ
        rng = np.random.default_rng(args.seed)
        episode, chunk_start, offset, goal_frame = sampler.indices(args.samples, args.window, rng)
        first = chunk_start + offset
        before, after = blocks[episode, first], blocks[episode, first + args.window]
        goal = blocks[episode, goal_frame]
        moved = np.linalg.norm(after - before, axis=-1) > args.min_move
        if fraction == 0.0:
            print(
                f"a block moves more than {args.min_move} m in {moved.mean():.1%} of the"
                " (sample, block) pairs"
            )
        start_gap = np.linalg.norm(before - goal, axis=-1)
        end_gap = np.linalg.norm(after - goal, axis=-1)
        away = start_gap > args.min_move
        arrives = end_gap[away] < start_gap[away] - args.min_move
        name = "chunk-end goal (the paper's)"
        if fraction > 0:
            name = f"--episode-goals {fraction:g}"
        print(
            f"{name}: the move takes the block away from its goal position in"
            f" {(end_gap[moved] > start_gap[moved]).mean():.1%} of moves"
            f" (mean change of its distance {np.mean(end_gap[moved] - start_gap[moved]):+.3f} m);"
            f" {arrives.mean():.1%} of the blocks away from it end the window closer"
        )


if __name__ == "__main__":
    main()

"""Decoding throughput: what the image planning costs (`image-final`, `image-blur`) spend.

Prints ms per decoded frame for the paper's decoder (random weights) at batch 512 in
contiguous (NCHW) and channels-last memory, and the blurred pixel cost of the frames.

    .venv/bin/python bench/decode_throughput.py
"""

from __future__ import annotations

import argparse
import time

import torch

from gap.models.registry import build_model
from gap.planning.latent_mpc import image_costs


def per_row_ms(function, rows: int, repeats: int) -> float:
    function()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        function()
    return 1000 * (time.perf_counter() - start) / (repeats * rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.manual_seed(0)
    model = build_model("gap").eval().requires_grad_(False)
    z = torch.randn(args.rows, model.latent_dim)
    goal = torch.rand(args.rows, 3, 64, 64)
    with torch.inference_mode():
        contiguous = per_row_ms(lambda: model.decode(z), args.rows, args.repeats)
        blurred = per_row_ms(
            lambda: image_costs(model, z, goal, goal, 2.0), args.rows, args.repeats
        )
        model.to(memory_format=torch.channels_last)
        last = per_row_ms(lambda: model.decode(z), args.rows, args.repeats)
    print(f"decode, NCHW:             {contiguous:.3f} ms per frame")
    print(f"decode, channels-last:    {last:.3f} ms per frame")
    print(f"image-blur cost, NCHW:    {blurred:.3f} ms per latent")


if __name__ == "__main__":
    main()

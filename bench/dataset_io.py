"""Dataset storage: write and load a paper-sized dataset (2,000 x 50 steps = 102,000 frames).

Collects 10 real random-policy episodes, repeats them to the paper's size through the same
Minari writer that `gap collect` uses (so compression sees real frames), then times
`gap.data.load` into contiguous arrays and prints the size on disk.

    .venv/bin/python bench/dataset_io.py [--episodes 2000] [--steps 50] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from gap.data import Dataset, load
from gap.data.collect import CollectConfig, collect
from gap.data.storage import write_dataset


def repeated_episodes(real: Dataset, count: int):
    for index in range(count):
        e = index % real.num_episodes
        yield {
            "seed": index,
            "frames": real.frames[e],
            "actions": real.actions[e],
            "states": {k: v[e] for k, v in real.states.items()},
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--dir", default=tempfile.gettempdir())
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(dir=args.dir))
    try:
        real = load(collect(CollectConfig("blocks", 10, args.steps, workers=2), root / "real"))
        path = root / "dataset"
        start = time.perf_counter()
        write_dataset(path, "gap/Blocks-v0", repeated_episodes(real, args.episodes), "")
        written = time.perf_counter() - start
        size = sum(f.stat().st_size for f in path.iterdir())
        start = time.perf_counter()
        data = load(path)
        loaded = time.perf_counter() - start
        frames = data.frames.shape[0] * data.frames.shape[1]
        raw = data.frames.nbytes + data.actions.nbytes
        print(f"frames {frames}, on disk {size / 2**20:.0f} MiB (raw arrays {raw / 2**20:.0f} MiB)")
        print(f"write {written:.1f} s, load {loaded:.1f} s ({frames / loaded:,.0f} frames/s)")
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()

"""`gap merge`: several datasets of one scene into one, e.g. random and planned episodes."""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

from gap.data.storage import METADATA_FILE, write_dataset
from gap.errors import GapError


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sources", nargs="+", help="dataset folders, in the order to keep")
    parser.add_argument("--out", required=True, help="dataset folder to create")


def source_episodes(path: Path):
    """The stored episodes of one dataset, one at a time, as `write_dataset` takes them."""
    import h5py

    with h5py.File(path / "main_data.hdf5", "r") as file:
        for index in range(len(file.keys())):
            group = file[f"episode_{index}"]
            yield {
                "seed": int(group.attrs["seed"]),
                "frames": group["observations"][()],
                "actions": group["actions"][()],
                "states": {k: v[()] for k, v in group["infos"].items()},
            }


def merge(sources: list[str | Path], out: str | Path) -> Path:
    """Write the episodes of ``sources`` (one scene, one episode length) into ``out``."""
    out, sources = Path(out), [Path(s) for s in sources]
    if out.exists():
        raise GapError(f"{out} already exists; choose another --out")
    metadata = []
    for source in sources:
        if not (source / METADATA_FILE).is_file():
            raise GapError(f"{source} is not a dataset (no {METADATA_FILE})")
        metadata.append(json.loads((source / METADATA_FILE).read_text()))
    env_ids = {m["env_id"] for m in metadata}
    if len(env_ids) > 1:
        raise GapError(f"the datasets come from different scenes: {', '.join(sorted(env_ids))}")
    lengths = {m["total_steps"] // m["total_episodes"] for m in metadata}
    if len(lengths) > 1:
        raise GapError(f"the datasets' episodes differ in length: {sorted(lengths)} steps")
    episodes = (episode for source in sources for episode in source_episodes(source))
    description = "; ".join(
        f"{m['total_episodes']} from {s} ({m['description']})"
        for s, m in zip(sources, metadata, strict=True)
    )
    kinds = {m["dataset_id"].rsplit("-", 1)[-1] for m in metadata}
    temporary = out.with_name(out.name + ".tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    write_dataset(
        temporary,
        env_ids.pop(),
        episodes,
        f"merged: {description}",
        " + ".join(m["algorithm_name"] for m in metadata),
        kinds.pop() if len(kinds) == 1 else "mixed",
    )
    os.replace(temporary, out)
    return out


def run(args: argparse.Namespace) -> int:
    path = merge(args.sources, args.out)
    print(f"wrote the episodes of {len(args.sources)} datasets to {path}")
    return 0

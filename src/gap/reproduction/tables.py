"""A reproduction's finished outputs kept in a second folder (`gap reproduce --tables DIR`).

Each stage that ends copies its small outputs (tables, summaries, configs, figures: no
data, checkpoint or GIF) into DIR, in the reproduction's own layout; a reproduction that
starts brings DIR's files that its folder lacks. Commit DIR, and a reproduction cut off
with its machine goes on on another one: a stage whose outputs DIR holds stands there, and
a training runs again only where a stage still to run needs its model.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from gap.errors import GapError
from gap.reproduction.folder import DATA, TIMINGS_RUNNING, ReproductionFolder
from gap.rig.checkpoint import POLICY
from gap.runs import SNAPSHOTS, read_json

KEPT_SUFFIXES = (".json", ".jsonl", ".csv", ".md", ".png")
# model files (RIG's policy, weight snapshots), the datasets, the seconds of a stage cut off
# (whose work is lost with its machine), and the tables folder's own README
LEFT_OUT = (POLICY, SNAPSHOTS, DATA, TIMINGS_RUNNING, "README.md")


def small_files(root: Path, part: Path) -> Iterator[Path]:
    """The files of ``part`` (a file or folder under ``root``) that a tables folder keeps."""
    paths = [part] if part.is_file() else sorted(part.rglob("*"))
    for path in paths:
        relative = path.relative_to(root)
        left_out = any(name in LEFT_OUT or name.startswith(".") for name in relative.parts)
        if path.is_file() and path.suffix in KEPT_SUFFIXES and not left_out:
            yield relative


def keep(out: Path, tables: Path, *parts: Path) -> None:
    """Copy the small files of each of ``parts`` (under ``out``) into ``tables``; a kill
    leaves no half-copied table."""
    for part in parts:
        if not part.exists():
            continue
        for relative in small_files(out, part):
            _copy(out / relative, tables / relative)


def bring(tables: Path, out: Path, preset: str) -> int:
    """Copy each kept file of ``tables`` that ``out`` lacks into ``out``; how many. Refuses
    the tables of another preset."""
    if not tables.exists():
        return 0
    if not tables.is_dir():
        raise GapError(f"--tables {tables} is a file, not a folder")
    saved = ReproductionFolder(tables).preset
    if saved.is_file() and read_json(saved).get("name") != preset:
        raise GapError(f"--tables {tables} holds the tables of another preset")
    brought = 0
    for relative in small_files(tables, tables):
        if not (out / relative).exists():
            _copy(tables / relative, out / relative)
            brought += 1
    return brought


def _copy(source: Path, target: Path) -> None:
    """``source`` onto ``target``, under a temporary name until the copy is whole."""
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    shutil.copyfile(source, temporary)
    os.replace(temporary, target)

"""`gap reproduce`: the whole pipeline, resumable, ending in report.md."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from gap.errors import GapError
from gap.models.registry import MODEL_NAMES
from gap.planning.latent_mpc import COSTS
from gap.reproduction.folder import ReproductionFolder
from gap.reproduction.pipeline import reproduce
from gap.reproduction.presets import ALL_MODELS, PRESETS
from gap.reproduction.stages import VideoData
from gap.runs import read_json
from gap.training.config import DEVICES


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="quick",
        help="quick: GAP and Standard at the CPU budget (`make demo`); compare: the paper's"
        " comparison at that budget (all six systems, 200 trials, three training seeds of"
        " GAP, Standard and GAP's closest rivals); paper: the paper's budget, for a GPU",
    )
    parser.add_argument("--out", required=True, help="folder for data, runs and the report")
    parser.add_argument(
        "--tables",
        metavar="DIR",
        help="keep each finished stage's small outputs (tables, summaries, configs, figures;"
        " no data or model) in DIR too, and start from those DIR holds: commit DIR, and the"
        " reproduction goes on on another machine, training again only the models a stage"
        " still to run needs",
    )
    parser.add_argument(
        "--models",
        type=_model_list,
        help="comma-separated models instead of the preset's (e.g. gap,standard,inverse), or"
        " all: the six of gap,gap-no-goal,gap-no-residual,standard,inverse,rig; rerunning with"
        " more models into the same --out trains and evaluates only the new ones",
    )
    parser.add_argument(
        "--tasks",
        type=_task_list,
        help="comma-separated tasks instead of all four (e.g. 3,4: the door scene alone);"
        " a later run into the same --out with more tasks adds the rest",
    )
    parser.add_argument(
        "--seeds",
        type=_seed_count,
        help="training seeds of GAP, Standard and GAP's closest rivals instead of the"
        " preset's (compare: 3); a first pass with --seeds 1 fills every cell, and a later"
        " run into the same --out with more seeds adds the rest",
    )
    parser.add_argument(
        "--cost",
        choices=COSTS,
        help="planning cost of every model's evaluations and diagnoses instead of the"
        " preset's (quick: latent-ramp; paper: latent, the paper's; docs/history.md, 'The"
        " planning cost, not the init'); rerunning into the same --out with another cost"
        " plans again without retraining",
    )
    parser.add_argument("--device", default="auto", choices=DEVICES)
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the collections, trainings, Experiment 1 and the evaluations on a Ray"
        " cluster (auto, local or host:port); --out must be on a filesystem every node sees",
    )
    parser.add_argument(
        "--no-video",
        action="store_true",
        help="skip Experiment 3 (SVG, SVG+GAP, SVG+GAP -Residual on the block scene's video;"
        " quick: about 25 minutes, measured; docs/video.md); `make demo` skips it",
    )
    parser.add_argument(
        "--video-data", help="run Experiment 3 on this BAIR or RoboNet folder instead"
    )
    parser.add_argument(
        "--video-format", choices=("bair", "robonet"), help="the format of --video-data"
    )


def _model_list(text: str) -> tuple[str, ...]:
    if text.strip() == "all":
        return ALL_MODELS
    models = tuple(dict.fromkeys(m.strip() for m in text.split(",") if m.strip()))
    names = (*(m for m in MODEL_NAMES if m != "vae"), "rig")
    unknown = [m for m in models if m not in names]
    if unknown or not models:
        choices = ", ".join(names)
        raise argparse.ArgumentTypeError(
            f"unknown model {unknown[0] if unknown else text!r}; choose from: {choices}"
        )
    return models


def _seed_count(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: give a whole number of at least 1")
    return int(text)


def _task_list(text: str) -> tuple[int, ...]:
    try:
        tasks = tuple(sorted({int(t) for t in text.split(",") if t.strip()}))
    except ValueError:
        tasks = ()
    if not tasks or not set(tasks) <= {1, 2, 3, 4}:
        raise argparse.ArgumentTypeError(f"--tasks {text!r}: give tasks from 1, 2, 3 and 4")
    return tasks


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise GapError(f"{out} is a file, not a folder")
    folder = ReproductionFolder(out)
    saved = folder.preset
    if saved.is_file() and read_json(saved).get("name") != args.preset:
        raise GapError(f"{out} holds a reproduction with another preset; use another --out")
    overrides = {"models": args.models, "cost": args.cost, "seeds": args.seeds}
    preset = replace(PRESETS[args.preset], **{k: v for k, v in overrides.items() if v})
    if args.tasks:
        diagnosed = tuple(t for t in preset.diagnose_tasks if t in args.tasks)
        preset = replace(preset, tasks=args.tasks, diagnose_tasks=diagnosed)
    video = None
    if args.video_data or args.video_format:
        if not (args.video_data and args.video_format):
            raise GapError("--video-data and --video-format go together")
        if args.no_video:
            raise GapError("--no-video and --video-data contradict each other")
        video = VideoData(Path(args.video_data), args.video_format)
        if not video.path.exists():
            raise GapError(f"video data {video.path} does not exist")
    elif not args.no_video:
        video = VideoData(folder.data("blocks", preset.collection(0)), "gap")
    tables = None if args.tables is None else Path(args.tables)
    if tables is not None and tables.resolve() == out.resolve():
        raise GapError("--tables must be another folder than --out")
    report = reproduce(preset, out, args.device, video, args.ray, tables)
    print(f"\nreport: {report}")
    return 0

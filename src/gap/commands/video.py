"""`gap video`: train the Experiment 3 video models and score their per-step error."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from gap.data.dataset import fingerprint
from gap.errors import GapError
from gap.training.config import DEVICES
from gap.video.error import per_step_errors  # skimage and matplotlib, only when scoring
from gap.video.sources import FORMAT_WINDOWS, FORMATS, load_held_out, load_sequences
from gap.video.svg import VARIANTS
from gap.video.train import PRESETS, VideoTrainer, read_run, with_data


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the ``train`` and ``error`` subcommands to the ``video`` command's parser."""
    sub = parser.add_subparsers(dest="video_command", required=True, metavar="SUBCOMMAND")
    text = "train one SVG-LP variant"
    train = sub.add_parser("train", help=text, description=text)
    train.add_argument("--data", required=True, help="a `gap collect` dataset, BAIR or RoboNet")
    train.add_argument("--format", required=True, choices=FORMATS, help="how --data is stored")
    train.add_argument("--model", required=True, choices=tuple(VARIANTS), help="the variant")
    train.add_argument(
        "--preset",
        default="quick",
        choices=tuple(PRESETS),
        help="paper (official SVG-LP, for a GPU), quick (the CPU budget), smoke (seconds)",
    )
    train.add_argument("--out", required=True, help="run directory; re-running on it resumes")
    train.add_argument("--iterations", type=int, help="total training iterations")
    train.add_argument("--device", choices=DEVICES, help="auto picks cuda when available")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(video_run=run_train)

    text = "per-step MSE, PSNR and SSIM on held-out windows (Fig. 8, 9)"
    error = sub.add_parser("error", help=text, description=text)
    error.add_argument("--runs", nargs="+", required=True, help="video run directories")
    error.add_argument("--out", required=True, help="folder for the CSV and the figures")
    error.add_argument("--samples", type=int, default=10, help="prior samples per window")
    error.set_defaults(video_run=run_error)


def run(args: argparse.Namespace) -> int:
    """Run the chosen ``video`` subcommand."""
    return args.video_run(args)


def run_train(args: argparse.Namespace) -> int:
    """`gap video train`: the preset for the variant and the data, trained into ``--out``."""
    config = PRESETS[args.preset](args.model, FORMAT_WINDOWS[args.format])
    overrides = {"iterations": args.iterations, "device": args.device}
    config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    train, test = load_sequences(args.data, args.format, config.window)
    config = with_data(config, train)
    trainer = VideoTrainer(
        config,
        train,
        test,
        args.out,
        data_path=str(Path(args.data).resolve()),
        data_format=args.format,
        progress=not args.no_progress,
    )
    if trainer.resumed_from:
        print(f"resuming {args.out} from iteration {trainer.resumed_from}", file=sys.stderr)
    result = trainer.run()
    print(
        f"trained {args.model} to iteration {result.iteration} in {args.out}:"
        f" held-out MSE {result.metrics['held_out/mse']:.4g}"
    )
    return 0


def run_error(args: argparse.Namespace) -> int:
    """`gap video error`: score the runs on the held-out windows they were trained beside."""
    stored = [read_run(run) for run in args.runs]
    sources = {(s["data"]["path"], s["data"]["format"], s["config"].window) for s in stored}
    if len(sources) > 1:
        raise GapError("the runs were trained on different data or windows; score them apart")
    path, data_format, window = sources.pop()
    if path is None or data_format is None:
        raise GapError(f"{args.runs[0]} does not record where its data is")
    test = load_held_out(path, data_format, window)
    held_out = fingerprint(test.source, test.frames, test.actions)
    if any(s["data"]["test_fingerprint"] != held_out for s in stored):
        raise GapError(f"the held-out data at {path} changed since the runs were trained")
    report = per_step_errors(args.runs, test, args.out, samples=args.samples, progress=True)
    for result in report.runs:
        mse = result.values["mse_best"].mean(axis=0)
        print(f"{result.run} ({result.variant}): MSE per step (best) {mse.round(5).tolist()}")
    print(f"wrote {report.csv}, {report.plot} and {report.grid}")
    return 0

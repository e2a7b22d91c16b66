"""`gap model-error`: Experiment 1, the model error by true-cost group of random sequences."""

from __future__ import annotations

import argparse
from pathlib import Path

from gap.commands import config_from_args
from gap.experiments.model_error import ModelErrorConfig, group_label, run_experiment, write_outputs
from gap.training.config import DEVICES


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = ModelErrorConfig()
    parser.add_argument("--runs", nargs="+", required=True, help="run directories of models")
    parser.add_argument("--task", type=int, default=defaults.task, choices=(1, 2, 3, 4))
    parser.add_argument("--sequences", type=int, default=defaults.sequences)
    parser.add_argument("--horizon", type=int, default=defaults.horizon)
    parser.add_argument("--starts", type=int, default=defaults.starts, help="start states K")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--device", default="auto", choices=DEVICES)
    parser.add_argument("--out", default="out/model-error", help="output folder")


def run(args: argparse.Namespace) -> int:
    config = config_from_args(ModelErrorConfig, args)
    results = run_experiment(args.runs, config, args.device)
    write_outputs(results, config, Path(args.out))
    for name, groups in results.items():
        summary = ", ".join(f"{group_label(g)} {v.mean():.5f}" for g, v in groups.items())
        print(f"{name}: mean image MSE {summary}")
    print(f"wrote {args.out}/model_error.csv and model_error.png")
    return 0

"""`gap eval`: success rate of latent MPC (or the oracle) on one of Tasks 1-4, here or with
its batches on a Ray cluster (`gap.experiments.evaluate_ray`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gap.commands import config_from_args
from gap.env_ids import ENV_IDS, KNOWN_ENV_IDS
from gap.errors import GapError
from gap.experiments import evaluate_ray
from gap.experiments.evaluate import (
    TASKS,
    EvalConfig,
    EvalSummary,
    build_planner,
    check_replan_every,
    evaluate,
    model_source,
    task_env_id,
)
from gap.planning.cem import CEMConfig
from gap.planning.episodes import MPCConfig
from gap.planning.latent_mpc import COSTS, PRECISIONS
from gap.runs import model_file
from gap.training.config import DEVICES


def output_folder(args: argparse.Namespace, iteration: int | None) -> Path:
    """--out (OUT/iterI when several iterations are evaluated), else RUN_DIR/eval/taskN for a
    model (taskN-iterI for its snapshot of iteration I), .../taskN-oracle or out/oracle/taskN
    for the oracle."""
    if args.out:
        several = args.iteration is not None and len(args.iteration) > 1
        return Path(args.out) / f"iter{iteration}" if several else Path(args.out)
    if args.run is None:
        return Path("out") / "oracle" / f"task{args.task}"
    suffix = "-oracle" if args.oracle else "" if iteration is None else f"-iter{iteration}"
    return Path(args.run) / "eval" / f"task{args.task}{suffix}"


def add_planning_options(
    parser: argparse.ArgumentParser, samples: int, precision: str, cost: str, replan_every: int
) -> None:
    """The latent planner's flags that `gap eval` and `gap diagnose` share, with defaults."""
    parser.add_argument("--samples", type=int, default=samples, help="CEM samples")
    parser.add_argument("--device", default="auto", choices=DEVICES)
    parser.add_argument(
        "--precision",
        default=precision,
        choices=PRECISIONS,
        help="latent rollout precision: bf16 runs a compiled bfloat16 copy of the dynamics "
        "(about 3x faster planning on a CPU with AMX; needs a C++ compiler)",
    )
    parser.add_argument(
        "--cost",
        default=cost,
        choices=COSTS,
        help="planning cost: latent (the paper's, mean over steps), latent-final (last step),"
        " latent-ramp (step h of H weighted by h), image-final (decoded last frame to the"
        " goal image) or image-blur (the same after a Gaussian blur of both)",
    )
    parser.add_argument(
        "--replan-every",
        type=int,
        default=replan_every,
        help="execute this many actions of each plan before replanning (the paper's 15: "
        "replan once per 30-step episode; smaller is receding-horizon MPC)",
    )


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", help="run directory of a trained model")
    parser.add_argument("--task", type=int, required=True, choices=TASKS)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--oracle", action="store_true", help="score candidates in the simulator")
    parser.add_argument(
        "--env",
        choices=KNOWN_ENV_IDS,
        help="the scene version to play the task in (default: the run's, else the current"
        f" one: {ENV_IDS['blocks']} for Tasks 1 and 2, {ENV_IDS['door']} for Tasks 3 and 4)",
    )
    parser.add_argument("--batch", type=int, default=50, help="episodes planned together")
    parser.add_argument(
        "--plan-horizon",
        type=int,
        default=CEMConfig.horizon,
        help="actions in each plan (the paper's 15; at least --replan-every)",
    )
    parser.add_argument(
        "--cem-iterations",
        type=int,
        default=CEMConfig.iterations,
        help="CEM refits per plan (the paper's 3)",
    )
    parser.add_argument(
        "--elites",
        type=int,
        default=CEMConfig.elites,
        help="CEM elites the Gaussian is refitted to (the paper's 10; at most --samples)",
    )
    add_planning_options(parser, CEMConfig.samples, "fp32", "latent", MPCConfig.replan_every)
    parser.add_argument("--videos", type=int, default=3, help="episodes in the GIF")
    parser.add_argument(
        "--iteration",
        type=int,
        nargs="+",
        metavar="I",
        help="plan with the run's weight snapshots of these iterations (`gap train"
        " --snapshot-every`), each evaluated on the same trials, instead of its checkpoint",
    )
    parser.add_argument(
        "--out",
        help="output folder (default RUN_DIR/eval/taskN, or taskN-iterI; with several"
        " --iteration, OUT/iterI each)",
    )
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="plan the batches on a Ray cluster (auto, local or host:port): one planner per"
        " CPU, the same trials and seeds",
    )


def cem_from_args(args: argparse.Namespace) -> CEMConfig:
    """The CEM settings from `--plan-horizon`, `--samples`, `--cem-iterations`, `--elites`."""
    try:
        return CEMConfig(
            horizon=args.plan_horizon,
            samples=args.samples,
            elites=min(args.elites, args.samples),
            iterations=args.cem_iterations,
        )
    except ValueError as error:
        message = str(error).replace("CEMConfig.iterations", "--cem-iterations")
        message = message.replace("CEMConfig.horizon", "--plan-horizon")
        raise GapError(message.replace("CEMConfig.", "--")) from None


def run(args: argparse.Namespace) -> int:
    if args.batch < 1:
        raise GapError(f"--batch must be at least 1, got {args.batch}")
    cem_config = cem_from_args(args)
    check_replan_every(args.replan_every, cem_config.horizon)
    if args.iteration is not None:
        if args.oracle or args.run is None:
            raise GapError("--iteration picks a trained run's weight snapshots: give --run")
        if len(set(args.iteration)) < len(args.iteration):
            raise GapError("--iteration lists an iteration twice")
        for iteration in args.iteration:  # every snapshot is there before any is planned with
            model_file(args.run, iteration)
    env_id = task_env_id(None if args.oracle else args.run, args.task, args.env)
    mpc = MPCConfig(replan_every=args.replan_every)
    config = config_from_args(EvalConfig, args, env_id=env_id, cem=cem_config, mpc=mpc)
    rates = []
    for iteration in args.iteration or [None]:
        out = output_folder(args, iteration)
        summary = evaluate_source(args, config, iteration, out)
        rates.append(summary.rate)
        at = "" if iteration is None else f" at iteration {iteration}"
        print(
            f"task {summary.task} {summary.planner}{at}: success {summary.successes}/"
            f"{summary.trials} = {summary.rate:.1%} (95% CI {summary.low:.1%}-{summary.high:.1%}),"
            f" planning {summary.mean_planning_seconds:.2f} s/trial; wrote {out}"
            + "".join(f"; {name}: {rate:.1%}" for name, rate in summary.other_rates.items())
        )
    if len(rates) > 1:
        print(
            f"mean over the {len(rates)} snapshots: {np.mean(rates):.1%}"
            f" (from {min(rates):.0%} to {max(rates):.0%})"
        )
    return 0


def evaluate_source(
    args: argparse.Namespace, config: EvalConfig, iteration: int | None, out: Path
) -> EvalSummary:
    """One evaluation of the planner that ``args`` name, with the run's checkpoint or its
    snapshot of ``iteration``, locally or on a Ray cluster."""
    source = model_source(args.run, args.oracle, iteration)
    if args.ray is not None:
        spec = evaluate_ray.PlannerSpec(
            args.run, args.oracle, args.device, args.precision, args.cost, iteration
        )
        return evaluate_ray.evaluate(args.ray, spec, config, out, source=source)
    planner, name = build_planner(
        args.run, args.oracle, args.device, config.cem, args.precision, args.cost, iteration
    )
    return evaluate(planner, name, config, out, source=source)

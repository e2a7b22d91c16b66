"""`gap train`: train one model on a collected dataset into a (resumable) run directory."""

from __future__ import annotations

import argparse
import sys

from gap.data import load
from gap.env_ids import ENV_IDS
from gap.errors import GapError
from gap.models.config import DYNAMICS_INITS
from gap.models.registry import MODEL_NAMES
from gap.rig.config import PRESETS as RIG_PRESETS
from gap.training.config import DEVICES, PRECISIONS, START_OFFSETS
from gap.training.distributed import check_nproc, spawn
from gap.training.presets import PRESETS, at_budget
from gap.training.trainer import Trainer


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset directory written by `gap collect`")
    parser.add_argument(
        "--model",
        required=True,
        choices=(*MODEL_NAMES, "rig"),
        help="which model to train (rig: a VAE, then SAC in its latent space; docs/rig.md)",
    )
    parser.add_argument(
        "--preset",
        default="quick",
        choices=tuple(dict.fromkeys([*PRESETS, *RIG_PRESETS])),
        help="schedule: paper (300k iterations), quick (the CPU budget), authors (the authors'"
        " objective at the quick budget; docs/departures.md), smoke (seconds)",
    )
    parser.add_argument("--out", required=True, help="run directory; re-running on it resumes")
    parser.add_argument("--iterations", type=int, help="total training iterations")
    parser.add_argument("--batch-size", type=int, help="sub-trajectories per iteration")
    parser.add_argument("--lr", type=float, help="Adam learning rate")
    parser.add_argument("--seed", type=int, help="seed for initialisation, batches and noise")
    parser.add_argument("--device", choices=DEVICES, help="auto picks cuda when available")
    parser.add_argument(
        "--precision", choices=PRECISIONS, help="auto: bf16 autocast where the hardware has it"
    )
    parser.add_argument("--horizon-every", type=int, help="K: the horizon grows every K iterations")
    parser.add_argument("--horizon-cap", type=int, help="largest prediction horizon")
    parser.add_argument("--episodes", type=int, help="train on the first N episodes only")
    parser.add_argument("--beta", type=float, help="KL weight (see docs/models.md)")
    parser.add_argument(
        "--episode-goals",
        type=float,
        metavar="P",
        help="fraction of samples whose goal is any frame of their episode instead of the"
        " chunk's last (0: the paper's hindsight relabelling; docs/models.md)",
    )
    parser.add_argument(
        "--snapshot-every",
        type=int,
        metavar="N",
        help="also keep the planning weights of every N-th iteration in RUN/snapshots/, for"
        " `gap eval --iteration` (0: none); may change when a run resumes",
    )
    parser.add_argument(
        "--consistency",
        type=float,
        help="weight of the latent consistency term (0: the paper's objective; docs/models.md)",
    )
    parser.add_argument(
        "--consistency-steps",
        type=int,
        help="rollout steps the consistency term scores per sample, drawn at random (0: all)",
    )
    parser.add_argument(
        "--prediction-weight",
        type=float,
        help="weight of decoded predictions h >= 1 against the reconstruction (1: the paper's;"
        " 0: decode h = 0 only)",
    )
    parser.add_argument(
        "--action-history",
        type=int,
        help="previous actions the dynamics also sees (0: the paper's; docs/models.md)",
    )
    parser.add_argument(
        "--residual-dynamics",
        choices=("on", "off"),
        help="z_{t+1} = z_t + f(z_t, a_t) (on) or f(z_t, a_t) (off, the paper's)",
    )
    parser.add_argument(
        "--dynamics-init-scale",
        type=float,
        metavar="S",
        help="scale of the dynamics' He-initialised last layer, in [0, 1]: 1 = He init (the"
        " paper's), 0 = zero init (the quick preset's; with residual dynamics rollouts then"
        " start as copies of z_t)",
    )
    parser.add_argument(
        "--dynamics-init",
        choices=DYNAMICS_INITS,
        help="the dynamics' init: he (every layer's) or default (PyTorch's, the authors')",
    )
    parser.add_argument(
        "--start-offsets",
        choices=START_OFFSETS,
        help="rollouts of a chunk: random (one start offset per sample, quick's) or every"
        " (all 30 - H offsets, the authors' and the paper preset's; 26-30x the compute)",
    )
    parser.add_argument(
        "--env",
        help="refuse data from any other env (blocks, door, or a full id like gap/Blocks-v0)",
    )
    parser.add_argument(
        "--vae", help="rig: reuse this trained VAE run instead of training one (same scene)"
    )
    parser.add_argument("--steps", type=int, help="rig: total SAC environment steps")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--nproc",
        type=int,
        default=1,
        help="data-parallel processes (torch.distributed: one GPU each on CUDA, Gloo on CPU);"
        " the global --batch-size is split among them",
    )


def switch(value: str | None) -> bool | None:
    """An on/off flag as a bool; None where it was not given."""
    return None if value is None else value == "on"


def build_config(args: argparse.Namespace):
    """The preset for ``args.model`` with the command-line overrides applied."""
    from dataclasses import replace

    if args.preset not in PRESETS:
        raise GapError(
            f"preset {args.preset!r} is rig's; {args.model} trains with {', '.join(PRESETS)}"
        )
    config = PRESETS[args.preset](args.model)
    if args.iterations is not None:
        config = at_budget(config, args.iterations)
    config = config.with_overrides(
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        precision=args.precision,
        horizon_every=args.horizon_every,
        horizon_cap=args.horizon_cap,
        episodes=args.episodes,
        snapshot_every=args.snapshot_every,
        episode_goal_fraction=args.episode_goals,
        start_offsets=args.start_offsets,
    )
    model_overrides = {
        "beta": args.beta,
        "consistency_weight": args.consistency,
        "consistency_steps": args.consistency_steps,
        "prediction_weight": args.prediction_weight,
        "action_history": args.action_history,
        "residual_dynamics": switch(args.residual_dynamics),
        "dynamics_init_scale": args.dynamics_init_scale,
        "dynamics_init": args.dynamics_init,
    }
    model_overrides = {k: v for k, v in model_overrides.items() if v is not None}
    if model_overrides:
        config = replace(config, model_config=replace(config.model_config, **model_overrides))
    return config


def train(context, config, data_path: str, out: str, expected_env: str | None, progress: bool):
    """Train one run: in this process (``context`` None) or as one rank of `--nproc`."""
    trainer = Trainer(
        config,
        load(data_path),
        out,
        data_path=data_path,
        expected_env=expected_env,
        progress=progress,
        distributed=context,
    )
    if trainer.resumed_from and trainer.is_main:
        print(f"resuming {out} from iteration {trainer.resumed_from}", file=sys.stderr)
    return trainer.run()


def run(args: argparse.Namespace) -> int:
    if args.model == "rig":
        return _run_rig(args)
    config = build_config(args)
    check_nproc(args.nproc, config.device)
    if config.batch_size % args.nproc:
        raise GapError(
            f"the batch of {config.batch_size} does not split evenly over --nproc {args.nproc}"
        )
    expected_env = ENV_IDS.get(args.env, args.env) if args.env else None
    job = (config, str(args.data), args.out, expected_env, not args.no_progress)
    result = train(None, *job) if args.nproc == 1 else spawn(args.nproc, config.device, train, *job)
    summary = ", ".join(f"{k}={v:.4g}" for k, v in result.metrics.items() if k != "iteration")
    print(f"trained {config.model} to iteration {result.iteration} in {args.out}: {summary}")
    return 0


def _run_rig(args: argparse.Namespace) -> int:
    """RIG: the VAE (the VAE flags above apply to it) and then SAC in the live scene."""
    # imported here only: SAC trains in the live scene, which brings MuJoCo, and training a
    # latent model must run where MuJoCo cannot (tests/test_scaleout.py)
    from gap.rig.train import RigTrainer

    if args.preset not in RIG_PRESETS:
        raise GapError(f"rig has no preset {args.preset!r}; choose one of {', '.join(RIG_PRESETS)}")
    config = RIG_PRESETS[args.preset]().with_overrides(
        steps=args.steps, seed=args.seed, device=args.device, vae_iterations=args.iterations
    )
    vae_overrides = {"batch_size": args.batch_size, "lr": args.lr, "episodes": args.episodes}
    trainer = RigTrainer(
        config,
        args.data,
        args.out,
        vae_run=args.vae,
        vae_overrides=vae_overrides,
        expected_env=ENV_IDS.get(args.env, args.env) if args.env else None,
        progress=not args.no_progress,
    )
    result = trainer.run()
    rate = result.timing.get("steps_per_s")
    speed = f" at {rate:.0f} steps/s" if rate else ""
    print(f"trained rig to step {result.steps}{speed} in {args.out}")
    return 0

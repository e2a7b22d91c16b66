"""`gap train`: train one model on a collected dataset into a (resumable) run directory."""

from __future__ import annotations

import argparse
import sys

from gap.env_ids import ENV_IDS
from gap.errors import GapError
from gap.models.registry import MODEL_NAMES
from gap.training.config import DEVICES, GOAL_SOURCES, PRECISIONS
from gap.training.presets import PRESETS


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
        choices=tuple(PRESETS),
        help="schedule: paper (300k iterations), quick (the CPU budget), smoke (seconds)",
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
        "--episode-goals-from",
        choices=GOAL_SOURCES,
        help="where --episode-goals draws its goals: episode (any frame, the quick preset's) or"
        " past (a frame at or before the window's first; docs/models.md)",
    )
    parser.add_argument(
        "--sibling-goals",
        type=float,
        metavar="Q",
        help="fraction of samples that start an episode sharing its reset with others (data"
        " of `gap collect --branches K`) and take a sibling's chunk-end frame as the goal"
        " (0: the paper's; docs/models.md)",
    )
    parser.add_argument(
        "--start-windows",
        type=float,
        metavar="F",
        help="fraction of samples whose window starts the episode, with the chunk-end goal:"
        " the states planning starts from (0: the paper's sampler; docs/models.md)",
    )
    parser.add_argument(
        "--push-windows",
        type=float,
        metavar="F",
        help="fraction of samples whose window pushes a block more than --push-threshold"
        " along +x, -x, +y or -y, the four equally often (block data only; 0: the paper's"
        ' sampler; docs/models.md, "Push windows")',
    )
    parser.add_argument(
        "--push-threshold",
        type=float,
        metavar="M",
        help="the net displacement, in metres over the window, that makes a push window"
        " (default 0.1)",
    )
    parser.add_argument(
        "--lr-decay",
        type=int,
        metavar="N",
        help="the learning rate falls to 0 along a half cosine over the last N iterations"
        " (0: constant, the paper's); may change when a run resumes, so a decay can branch"
        " off a constant-rate run's checkpoint",
    )
    parser.add_argument(
        "--snapshot-every",
        type=int,
        metavar="N",
        help="also keep the planning weights of every N-th iteration in RUN/snapshots/, for"
        " `gap eval --iteration` (0: none); may change when a run resumes",
    )
    parser.add_argument(
        "--ema",
        type=float,
        help="decay of a moving average of the weights that evaluation and planning use"
        " (0: off, the paper's; e.g. 0.999)",
    )
    parser.add_argument(
        "--consistency",
        type=float,
        help="weight of the latent consistency term (0: the paper's objective; docs/models.md)",
    )
    parser.add_argument(
        "--consistency-warmup",
        type=int,
        metavar="N",
        help="the consistency weight ramps linearly from 0 over the first N iterations"
        " (0: full weight from the start; docs/models.md)",
    )
    parser.add_argument(
        "--consistency-steps",
        type=int,
        help="rollout steps the consistency term scores per sample, drawn at random (0: all)",
    )
    parser.add_argument(
        "--consistency-relative",
        choices=("on", "off"),
        help="on: divide the consistency term by the batch's error of copying z_t, a"
        " scale-free term (off: the plain one; docs/models.md)",
    )
    parser.add_argument(
        "--action-contrast",
        type=float,
        metavar="W",
        help="weight of an InfoNCE term: the rollout under a sample's own actions must land"
        " nearer the encoder's latent of the true frames than under other samples' actions"
        " (0: off, the paper's; docs/models.md)",
    )
    parser.add_argument(
        "--action-contrast-negatives",
        type=int,
        metavar="N",
        help="other samples' action sequences each sample is contrasted with (default 4)",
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
        "--dynamics-width",
        type=int,
        help="units in each of the dynamics' three hidden layers (the paper's 128)",
    )
    parser.add_argument(
        "--rollout-noise",
        type=float,
        metavar="S",
        help="Gaussian noise on each latent the dynamics steps from while training, S times"
        " the batch's spread per dimension (0: none, the paper's; docs/models.md)",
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
        "--dynamics-trains-encoder",
        choices=("on", "off"),
        help="on (the paper's): the rollout's losses train the encoder through the start"
        " latent; off: the rollout starts from a stop-gradient latent, so only the"
        " reconstruction and the KL shape the encoder",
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

    config = PRESETS[args.preset](args.model)
    config = config.with_overrides(
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        precision=args.precision,
        horizon_every=args.horizon_every,
        horizon_cap=args.horizon_cap,
        episodes=args.episodes,
        ema_decay=args.ema,
        lr_decay_iterations=args.lr_decay,
        snapshot_every=args.snapshot_every,
        episode_goal_fraction=args.episode_goals,
        episode_goals_from=args.episode_goals_from,
        sibling_goal_fraction=args.sibling_goals,
        start_window_fraction=args.start_windows,
        push_window_fraction=args.push_windows,
        push_threshold=args.push_threshold,
        consistency_warmup=args.consistency_warmup,
    )
    model_overrides = {
        "beta": args.beta,
        "consistency_weight": args.consistency,
        "consistency_steps": args.consistency_steps,
        "consistency_relative": switch(args.consistency_relative),
        "action_contrast_weight": args.action_contrast,
        "action_contrast_negatives": args.action_contrast_negatives,
        "prediction_weight": args.prediction_weight,
        "action_history": args.action_history,
        "dynamics_width": args.dynamics_width,
        "rollout_noise": args.rollout_noise,
        "residual_dynamics": switch(args.residual_dynamics),
        "dynamics_init_scale": args.dynamics_init_scale,
        "dynamics_trains_encoder": switch(args.dynamics_trains_encoder),
    }
    model_overrides = {k: v for k, v in model_overrides.items() if v is not None}
    if model_overrides:
        config = replace(config, model_config=replace(config.model_config, **model_overrides))
    return config


def train(context, config, data_path: str, out: str, expected_env: str | None, progress: bool):
    """Train one run: in this process (``context`` None) or as one rank of `--nproc`."""
    from gap import data  # the lead's loader; imported here so this module always imports

    load = getattr(data, "load", None)
    if load is None:
        raise GapError("this build has no dataset loader (gap.data.load)")
    from gap.training.trainer import Trainer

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
    from gap.training.distributed import check_nproc, spawn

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
    from gap.rig.config import PRESETS as RIG_PRESETS
    from gap.rig.train import RigTrainer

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

"""`gap train`: train one model on a collected dataset into a (resumable) run directory.

Every flag is one row of `OPTIONS`: the parser is made from it, the configs are built from
it, and a flag the chosen model does not use is refused with one line (issue 56).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from gap.data import load
from gap.env_ids import ENV_IDS
from gap.errors import GapError
from gap.models.config import DYNAMICS_INITS
from gap.models.registry import MODEL_NAMES
from gap.rig.config import PRESETS as RIG_PRESETS
from gap.rig.config import RigConfig
from gap.training.config import DEVICES, PRECISIONS, START_OFFSETS, TrainConfig
from gap.training.distributed import check_nproc, spawn
from gap.training.presets import PRESETS, at_budget
from gap.training.trainer import Trainer

LATENT = tuple(MODEL_NAMES)  # the latent models, trained by gap.training.Trainer
RIG = ("rig",)  # a VAE, then SAC in its latent space (gap.rig)
EVERY = (*LATENT, *RIG)


@dataclass(frozen=True)
class Option:
    """One `gap train` flag: how it is parsed, which models use it and which field it sets.

    A latent model's flag sets a field of its ``TrainConfig`` (``train``) or of that
    config's ``model_config`` (``model_config``); rig's sets a ``RigConfig`` field (``rig``)
    or one of the ``TrainConfig`` of rig's own VAE (``vae``). A flag without a field is read
    by `run` itself. ``convert`` turns the parsed value into the field's.
    """

    flag: str
    help: str
    models: tuple[str, ...] = EVERY
    train: str | None = None
    model_config: str | None = None
    rig: str | None = None
    vae: str | None = None
    type: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    default: Any = None
    required: bool = False
    switch: bool = False  # a flag without a value (store_true)
    convert: Callable[[Any], Any] | None = None

    @property
    def dest(self) -> str:
        return self.flag.removeprefix("--").replace("-", "_")


OPTIONS: tuple[Option, ...] = (
    Option("--data", "dataset directory written by `gap collect`", required=True),
    Option(
        "--model",
        "which model to train (rig: a VAE, then SAC in its latent space; docs/rig.md)",
        choices=EVERY,
        required=True,
    ),
    Option(
        "--preset",
        "schedule: paper (300k iterations), quick (the CPU budget), authors (the authors'"
        " objective at the quick budget; docs/departures.md), smoke (seconds)",
        choices=tuple(dict.fromkeys([*PRESETS, *RIG_PRESETS])),
        default="quick",
    ),
    Option("--out", "run directory; re-running on it resumes", required=True),
    Option(
        "--iterations",
        "total training iterations",
        train="iterations",
        rig="vae_iterations",
        type=int,
    ),
    Option(
        "--batch-size",
        "sub-trajectories per iteration",
        train="batch_size",
        vae="batch_size",
        type=int,
    ),
    Option("--lr", "Adam learning rate", train="lr", vae="lr", type=float),
    Option(
        "--seed", "seed for initialisation, batches and noise", train="seed", rig="seed", type=int
    ),
    Option(
        "--device", "auto picks cuda when available", train="device", rig="device", choices=DEVICES
    ),
    Option(
        "--precision",
        "auto: bf16 autocast where the hardware has it",
        LATENT,
        train="precision",
        choices=PRECISIONS,
    ),
    Option(
        "--horizon-every",
        "K: the horizon grows every K iterations",
        LATENT,
        train="horizon_every",
        type=int,
    ),
    Option("--horizon-cap", "largest prediction horizon", LATENT, train="horizon_cap", type=int),
    Option(
        "--episodes",
        "train on the first N episodes only",
        train="episodes",
        vae="episodes",
        type=int,
    ),
    Option("--beta", "KL weight (see docs/models.md)", LATENT, model_config="beta", type=float),
    Option(
        "--snapshot-every",
        "also keep the planning weights of every N-th iteration in RUN/snapshots/, for"
        " `gap eval --iteration` (0: none); may change when a run resumes",
        LATENT,
        train="snapshot_every",
        type=int,
        metavar="N",
    ),
    Option(
        "--consistency",
        "weight of the latent consistency term (0: the paper's objective; docs/models.md)",
        LATENT,
        model_config="consistency_weight",
        type=float,
    ),
    Option(
        "--consistency-steps",
        "rollout steps the consistency term scores per sample, drawn at random (0: all)",
        LATENT,
        model_config="consistency_steps",
        type=int,
    ),
    Option(
        "--prediction-weight",
        "weight of decoded predictions h >= 1 against the reconstruction (1: the paper's;"
        " 0: decode h = 0 only)",
        LATENT,
        model_config="prediction_weight",
        type=float,
    ),
    Option(
        "--action-history",
        "previous actions the dynamics also sees (0: the paper's; docs/models.md)",
        LATENT,
        model_config="action_history",
        type=int,
    ),
    Option(
        "--residual-dynamics",
        "z_{t+1} = z_t + f(z_t, a_t) (on) or f(z_t, a_t) (off, the paper's)",
        LATENT,
        model_config="residual_dynamics",
        choices=("on", "off"),
        convert=lambda value: value == "on",
    ),
    Option(
        "--dynamics-init-scale",
        "scale of the dynamics' He-initialised last layer, in [0, 1]: 1 = He init (the"
        " paper's), 0 = zero init (the quick preset's; with residual dynamics rollouts then"
        " start as copies of z_t)",
        LATENT,
        model_config="dynamics_init_scale",
        type=float,
        metavar="S",
    ),
    Option(
        "--dynamics-init",
        "the dynamics' init: he (every layer's) or default (PyTorch's, the authors')",
        LATENT,
        model_config="dynamics_init",
        choices=DYNAMICS_INITS,
    ),
    Option(
        "--start-offsets",
        "rollouts of a chunk: random (one start offset per sample, quick's) or every"
        " (all 30 - H offsets, the authors' and the paper preset's; 26-30x the compute)",
        LATENT,
        train="start_offsets",
        choices=START_OFFSETS,
    ),
    Option(
        "--env", "refuse data from any other env (blocks, door, or a full id like gap/Blocks-v0)"
    ),
    Option("--vae", "rig: reuse this trained VAE run instead of training one (same scene)", RIG),
    Option("--steps", "rig: total SAC environment steps", RIG, rig="steps", type=int),
    Option("--no-progress", "no progress bar", switch=True, default=False),
    Option(
        "--nproc",
        "data-parallel processes (torch.distributed: one GPU each on CUDA, Gloo on CPU);"
        " the global --batch-size is split among them",
        LATENT,
        type=int,
        default=1,
    ),
)


class _Given(argparse.Action):
    """Stores a flag's value and adds the flag to ``args.given_flags``, so that a flag the
    model does not use is refused even where its value is the default (`--nproc 1`)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)
        namespace.given_flags = (*namespace.given_flags, self.option_strings[0])


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.set_defaults(given_flags=())
    for option in OPTIONS:
        if option.switch:
            kinds = {"nargs": 0, "const": True}
        else:
            kinds = {"type": option.type, "choices": option.choices, "metavar": option.metavar}
        parser.add_argument(
            option.flag,
            action=_Given,
            help=option.help,
            default=option.default,
            required=option.required,
            **kinds,
        )


def refuse_flags_that_do_not_apply(args: argparse.Namespace) -> None:
    """One line naming each given flag that ``args.model`` does not use, and those it does."""
    models = {option.flag: option.models for option in OPTIONS}
    given = dict.fromkeys(getattr(args, "given_flags", ()))
    refused = [flag for flag in given if args.model not in models[flag]]
    if refused:
        uses = [o.flag for o in OPTIONS if args.model in o.models and not o.required]
        verb = "does" if len(refused) == 1 else "do"
        raise GapError(
            f"{', '.join(refused)} {verb} not apply to {args.model} (it uses: {', '.join(uses)})"
        )


def _fields(args: argparse.Namespace, target: str) -> dict[str, Any]:
    """The fields that the given flags set in ``target`` (an `Option` attribute: "train",
    "model_config", "rig" or "vae"), with their values; a flag left out sets none."""
    values = {}
    for option in OPTIONS:
        field, value = getattr(option, target), getattr(args, option.dest)
        if field is not None and value is not None:
            values[field] = option.convert(value) if option.convert else value
    return values


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The preset for ``args.model`` with the command-line overrides applied."""
    if args.preset not in PRESETS:
        raise GapError(
            f"preset {args.preset!r} is rig's; {args.model} trains with {', '.join(PRESETS)}"
        )
    config = PRESETS[args.preset](args.model)
    overrides = _fields(args, "train")
    if "iterations" in overrides:  # before the others: `authors` rescales its curriculum
        config = at_budget(config, overrides.pop("iterations"))
    config = config.with_overrides(**overrides)
    model_overrides = _fields(args, "model_config")
    if model_overrides:
        config = replace(config, model_config=replace(config.model_config, **model_overrides))
    return config


def build_rig_config(args: argparse.Namespace) -> tuple[RigConfig, dict[str, Any]]:
    """Rig's preset with the command-line overrides applied, and the overrides of its VAE's
    training config."""
    if args.preset not in RIG_PRESETS:
        raise GapError(f"rig has no preset {args.preset!r}; choose one of {', '.join(RIG_PRESETS)}")
    config = RIG_PRESETS[args.preset]().with_overrides(**_fields(args, "rig"))
    return config, _fields(args, "vae")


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
    refuse_flags_that_do_not_apply(args)
    expected_env = ENV_IDS.get(args.env, args.env) if args.env else None
    if args.model == "rig":
        return _run_rig(args, expected_env)
    config = build_config(args)
    check_nproc(args.nproc, config.device)
    if config.batch_size % args.nproc:
        raise GapError(
            f"the batch of {config.batch_size} does not split evenly over --nproc {args.nproc}"
        )
    job = (config, str(args.data), args.out, expected_env, not args.no_progress)
    result = train(None, *job) if args.nproc == 1 else spawn(args.nproc, config.device, train, *job)
    summary = ", ".join(f"{k}={v:.4g}" for k, v in result.metrics.items() if k != "iteration")
    print(f"trained {config.model} to iteration {result.iteration} in {args.out}: {summary}")
    return 0


def _run_rig(args: argparse.Namespace, expected_env: str | None) -> int:
    """RIG: the VAE (the VAE flags of `OPTIONS` apply to it) and then SAC in the live scene."""
    # imported here only: SAC trains in the live scene, which brings MuJoCo, and training a
    # latent model must run where MuJoCo cannot (tests/test_scaleout.py)
    from gap.rig.train import RigTrainer

    config, vae_overrides = build_rig_config(args)
    result = RigTrainer(
        config,
        args.data,
        args.out,
        vae_run=args.vae,
        vae_overrides=vae_overrides,
        expected_env=expected_env,
        progress=not args.no_progress,
    ).run()
    rate = result.timing.get("steps_per_s")
    speed = f" at {rate:.0f} steps/s" if rate else ""
    print(f"trained rig to step {result.steps}{speed} in {args.out}")
    return 0

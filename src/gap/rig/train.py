"""Train RIG into a run directory: the VAE (or a given one), then SAC in its latent space.

A RIG run directory holds ``config.json`` (the RigConfig, the VAE run, the data, the git
commit and the history of starts), ``vae/`` (its own VAE run, unless ``--vae`` named one),
``policy/`` (the latest checkpoint, `gap.rig.checkpoint`), ``tb/`` (TensorBoard,
`gap.rig.callbacks`), ``eval.jsonl`` (periodic evaluation), ``imagined_goals.png`` and
``latent_scale.json`` (`RigTrainer._imagined_goals`) and ``timing.json`` (steps/s and where
the time went, per session). The same command on the same directory resumes.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import gap.runs as ckpt
from gap.data import load
from gap.data.dataset import fingerprint
from gap.errors import GapError
from gap.models.registry import load_model
from gap.rig.callbacks import RigCallback, read_eval_log
from gap.rig.checkpoint import latest_checkpoint, save_checkpoint
from gap.rig.config import RESUMABLE_FIELDS, RigConfig
from gap.rig.curve import plot_learning_curve
from gap.rig.env import make_training_env
from gap.rig.latent import LatentCoder
from gap.rig.plateau import flattened
from gap.rig.sac import build_sac, load_sac
from gap.training.config import config_differences
from gap.training.presets import PRESETS
from gap.training.runtime import resolve_device
from gap.training.signals import stop_signals, stopped
from gap.training.trainer import Trainer, check_env

VAE_DIR = "vae"
TIMING = "timing.json"


def check_vae_run(vae_run: Path, env_id: str) -> None:
    """Refuse a missing VAE, a run of another model, or one trained on another scene."""
    config_file = vae_run / ckpt.CONFIG
    if not (vae_run / ckpt.CHECKPOINT).is_file() or not config_file.is_file():
        raise GapError(f"no trained VAE at {vae_run} (train one with `gap train --model vae`)")
    stored = ckpt.read_json(config_file)
    model = stored.get("config", {}).get("model")
    if model != "vae":
        raise GapError(f"{vae_run} is a {model!r} run, not a VAE; RIG needs `--model vae`")
    trained_on = stored.get("data", {}).get("env_id")
    if trained_on != env_id:
        raise GapError(f"the VAE {vae_run} was trained on {trained_on} data, not {env_id}")


@dataclass
class RigResult:
    run_dir: Path
    steps: int
    timing: dict[str, float]


class RigTrainer:
    """Trains (or resumes) one RIG run on the scene of a dataset."""

    def __init__(
        self,
        config: RigConfig,
        data_path: str | Path,
        run_dir: str | Path,
        *,
        vae_run: str | Path | None = None,
        vae_overrides: dict[str, Any] | None = None,
        expected_env: str | None = None,
        progress: bool = True,
    ) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.progress = progress
        self.dataset = load(data_path)
        check_env(self.dataset, expected_env)  # data of an unknown scene: one line
        self.env_id = self.dataset.env_id
        self.device = resolve_device(config.device)
        self.data_info = {
            "path": str(data_path),
            "env_id": self.env_id,
            "fingerprint": fingerprint(self.env_id, self.dataset.frames, self.dataset.actions),
        }
        self.own_vae = vae_run is None
        self.vae_run = self.run_dir / VAE_DIR if self.own_vae else Path(vae_run).resolve()
        self.vae_overrides = vae_overrides or {}
        if not self.own_vae:
            check_vae_run(self.vae_run, self.env_id)
        self._stop_reason: str | None = None
        self._prepare_run_dir()

    # ---- run directory -----------------------------------------------------------------------
    def _prepare_run_dir(self) -> None:
        vae = VAE_DIR if self.own_vae else str(self.vae_run)

        def differences(stored: dict[str, Any]) -> list[str]:
            if stored.get("config", {}).get("model") != "rig":
                raise GapError(f"{self.run_dir} holds a run of another model; use another --out")
            old = RigConfig.from_dict({k: v for k, v in stored["config"].items() if k != "model"})
            found = config_differences(old, self.config, RESUMABLE_FIELDS)
            if stored["vae"]["run"] != vae:
                found.append(f"vae: {stored['vae']['run']} -> {vae}")
            if stored["data"]["fingerprint"] != self.data_info["fingerprint"]:
                found.append(f"data: {stored['data']['path']} -> {self.data_info['path']}")
            return found

        record = {
            "config": {"model": "rig", **self.config.to_dict()},
            "vae": {"run": vae, "own": self.own_vae},
            "data": self.data_info,
        }
        ckpt.prepare_run_dir(self.run_dir, differences, record, {"steps": self.config.steps})

    # ---- the VAE -----------------------------------------------------------------------------
    def train_vae(self) -> Path:
        """The run's own VAE, trained (or resumed) with the VAE preset; a given one as is."""
        if not self.own_vae:
            return self.vae_run

        vae_config = PRESETS[self.config.vae_preset]("vae")
        vae_config = replace(
            vae_config,
            device=self.config.device,
            seed=self.config.seed,
            iterations=self.config.vae_iterations or vae_config.iterations,
        ).with_overrides(**self.vae_overrides)
        Trainer(
            vae_config,
            self.dataset,
            self.vae_run,
            data_path=self.data_info["path"],
            expected_env=self.env_id,
            progress=self.progress,
        ).run()
        check_vae_run(self.vae_run, self.env_id)
        return self.vae_run

    # ---- SAC ---------------------------------------------------------------------------------
    def run(self) -> RigResult:
        from stable_baselines3.common.logger import configure

        config = self.config
        checkpoint = latest_checkpoint(self.run_dir)
        done = checkpoint is not None and checkpoint.step >= config.steps
        if checkpoint is not None and not done:
            history = read_eval_log(self.run_dir)
            done = flattened(history, config.plateau_patience) and history[-1]["step"] <= (
                checkpoint.step
            )
        if done:
            print(f"{self.run_dir} is trained (step {checkpoint.step})", file=sys.stderr)
            return RigResult(self.run_dir, checkpoint.step, {})
        coder = LatentCoder(load_model(self.train_vae(), self.device), self.device)
        if checkpoint is None:
            self._imagined_goals(coder)
        self.dataset = None  # only the VAE and the latent statistics needed the frames
        env = make_training_env(
            self.env_id, coder, config.workers, config.episode_steps, config.seed
        )
        try:
            if checkpoint is None:
                sac = build_sac(config, env, self.device)
            else:
                sac = load_sac(checkpoint.sac, env, self.device, checkpoint.buffer)
                print(f"resuming {self.run_dir} from step {sac.num_timesteps}", file=sys.stderr)
            sac.set_logger(configure(str(self.run_dir / "tb"), ["tensorboard"]))
            callback = RigCallback(
                self.run_dir,
                env.venv,
                self.env_id,
                config,
                should_stop=lambda: self._stop_reason is not None,
                progress=self.progress,
            )
            with stop_signals(
                lambda name: setattr(self, "_stop_reason", name),
                lambda: self._stop_reason is not None,
            ):
                sac.learn(config.steps - sac.num_timesteps, callback, reset_num_timesteps=False)
            saved = latest_checkpoint(self.run_dir)
            if saved is None or saved.step != sac.num_timesteps:
                save_checkpoint(self.run_dir, sac)
            timing, path = callback.timing(), self.run_dir / TIMING
            sessions = ckpt.read_json(path)["sessions"] if path.is_file() else []
            ckpt.write_json(path, {"sessions": [*sessions, timing]})
            plot_learning_curve(self.run_dir)
            if self._stop_reason is not None:
                raise stopped(self._stop_reason, f"step {sac.num_timesteps}")
            if callback.flattened:
                print(
                    f"{self.run_dir}: the learning curve flattened at step {sac.num_timesteps}"
                    f" (no new best in {config.plateau_patience} evaluations)",
                    file=sys.stderr,
                )
            return RigResult(self.run_dir, int(sac.num_timesteps), timing)
        finally:
            env.close()

    def _imagined_goals(self, coder, count: int = 16) -> None:
        """Decode prior samples and save them (``imagined_goals.png``): do they look like
        scenes? Also record how far the data's posterior means sit from the prior's scale."""
        import imageio.v2 as imageio

        generator = torch.Generator().manual_seed(self.config.seed)
        frames = coder.decode(coder.sample_prior(count, generator))
        grid = frames.reshape(2, count // 2, 64, 64, 3).transpose(0, 2, 1, 3, 4)
        imageio.imwrite(self.run_dir / "imagined_goals.png", grid.reshape(128, -1, 3))
        sample = self.dataset.frames[:, :: max(1, self.dataset.steps // 5)].reshape(-1, 64, 64, 3)
        means = coder.encode(sample[:256])
        ckpt.write_json(
            self.run_dir / "latent_scale.json",
            {
                "posterior_mean_std_per_dim": float(means.std(axis=0).mean()),
                "posterior_mean_norm": float(np.linalg.norm(means, axis=1).mean()),
                "prior_norm": float(np.sqrt(coder.latent_dim)),
            },
        )

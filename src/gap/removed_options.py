"""Options removed from gap after they measured no gain (docs/history.md, "Options removed,
and what they measured"); the code that had them is at commit 92fc029 (`LATER_ARCHIVES`:
the ones removed since).

Each table maps a removed field to the value that meant its option was off. Run folders
and checkpoints drop a field at that value and refuse any other (`refuse_removed_fields`);
stored evaluations and diagnoses keep any other (`drop_fields_left_off`), so that they match
no config gap writes now and their stage runs again.
"""

from __future__ import annotations

from typing import Any

from gap.errors import GapError

ARCHIVE_COMMIT = "92fc029"  # the parent of the commit that removed them
# options removed later, each with the parent of its removal
LATER_ARCHIVES = {"episode_goal_fraction": "aa4e6c8"}

MODEL_FIELDS = {  # ModelConfig
    "dynamics_width": 128,
    "residual_activation": "linear",
    "consistency_relative": False,
    "action_contrast_weight": 0.0,
    "action_contrast_negatives": 4,
    "dynamics_trains_encoder": True,
    "rollout_noise": 0.0,
    "inverse_sample": False,
}
TRAIN_FIELDS = {  # TrainConfig
    "episode_goals_from": "episode",
    "sibling_goal_fraction": 0.0,
    "start_window_fraction": 0.0,
    "push_window_fraction": 0.0,
    "push_threshold": 0.1,
    "consistency_warmup": 0,
    "ema_decay": 0.0,
    "lr_decay_iterations": 0,
    "episode_goal_fraction": 0.0,
}
EVAL_FIELDS = {"disagreement": 0.0, "dynamics": "model", "warm_start": False}  # EvalConfig
CEM_FIELDS = {"noise_beta": 0.0}  # CEMConfig, inside a stored EvalConfig
DIAGNOSE_FIELDS = {"disagreement": 0.0}  # DiagnoseConfig
# a checkpoint key of the removed weight average (training config field ema_decay)
WEIGHT_AVERAGE_KEY = "planning_model"


def refuse_removed_fields(values: dict[str, Any], removed: dict[str, Any], kind: str) -> dict:
    """``values`` without the ``removed`` fields (name -> the value that meant off); a removed
    field set to anything else is refused, naming the field and the commit."""
    kept = dict(values)
    for name, off in removed.items():
        if name in kept and kept.pop(name) != off:
            raise GapError(
                f"{kind} field {name} = {values[name]!r} belongs to an option removed from gap"
                f" (it measured no gain); the code that used it is at commit"
                f" {LATER_ARCHIVES.get(name, ARCHIVE_COMMIT)}"
            )
    return kept


def drop_fields_left_off(values: dict[str, Any], removed: dict[str, Any]) -> dict:
    """``values`` without those of the ``removed`` fields that hold their off value; one set
    to anything else stays."""
    return {k: v for k, v in values.items() if k not in removed or v != removed[k]}


def refuse_weight_average(payload: dict[str, Any], file: Any) -> None:
    """Refuse, in one line, a checkpoint that plans with the removed weight average."""
    if WEIGHT_AVERAGE_KEY in payload:
        raise GapError(
            f"{file} plans with a weight average (training config field ema_decay), an"
            f" option removed from gap; the code that used it is at commit {ARCHIVE_COMMIT}"
        )

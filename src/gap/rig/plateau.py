"""When RIG's learning curve has flattened: the stop rule of `RigConfig.plateau_patience`."""

from __future__ import annotations

DISTANCE_GAIN = 0.02  # a new best final latent distance is at least 2 % below the old best


def flattened(history: list[dict[str, float]], patience: int) -> bool:
    """Whether the last ``patience`` periodic evaluations of ``history`` (each with the mean
    ``success`` over the scene's tasks and the training episodes' ``latent_distance``)
    beat neither the best success nor, by ``DISTANCE_GAIN``, the best distance before them."""
    if patience < 1 or len(history) <= patience:
        return False
    before, recent = history[:-patience], history[-patience:]
    best_success = max(row["success"] for row in before)
    best_distance = min(row["latent_distance"] for row in before)
    return all(
        row["success"] <= best_success
        and row["latent_distance"] > best_distance * (1 - DISTANCE_GAIN)
        for row in recent
    )

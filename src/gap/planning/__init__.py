"""Planning: the cross-entropy method over action sequences (latent MPC builds on it)."""

from gap.planning.cem import (
    CEMConfig,
    CEMResult,
    CostFn,
    action_box,
    cem,
    gather_sequences,
    make_generator,
    random_shooting,
    sample_gaussian,
    sample_uniform,
    select_best,
    select_elites,
)

__all__ = [
    "CEMConfig",
    "CEMResult",
    "CostFn",
    "action_box",
    "cem",
    "gather_sequences",
    "make_generator",
    "random_shooting",
    "sample_gaussian",
    "sample_uniform",
    "select_best",
    "select_elites",
]

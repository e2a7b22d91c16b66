"""Planning latency: one CEM call (1000 samples x 15 steps x 3 iterations, latent 256).

Prints ms per call for B = 1 and B = 200 problems with the library's planner cost (the
paper's dynamics network, random weights) at both planning precisions (fp32, and bf16
compiled), the FLOP-bound time at the matmul peak of that precision measured in the same run,
and, when `bench/setup_mbrl.sh` has made its environment, the same settings with mbrl-lib's
`CEMOptimizer` (one problem per call, as once per episode) given the same cost function.

    .venv/bin/python bench/plan_latency.py           # ours
    bash bench/setup_mbrl.sh && bench/.venv-mbrl/bin/python bench/plan_latency.py --mbrl
"""

from __future__ import annotations

import argparse
import time

import torch

from gap.models.blocks import Dynamics
from gap.models.registry import build_model
from gap.planning.cem import CEMConfig, cem
from gap.planning.latent_mpc import PRECISIONS, latent_cost_fn, planning_rollout_cost

LATENT, ACTIONS = 256, 4


def matmul_peak(dtype: torch.dtype, size: int = 2048, repeats: int = 10) -> float:
    a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
    a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * size**3 * repeats / (time.perf_counter() - start)


def dynamics_flops(dynamics: Dynamics) -> int:
    """Multiply-adds x 2 of one dynamics step for one sample."""
    return sum(
        2 * m.in_features * m.out_features
        for m in dynamics.modules()
        if isinstance(m, torch.nn.Linear)
    )


def time_call(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def ours(rollout_cost, config: CEMConfig, batch: int, repeats: int, padded: bool) -> float:
    z = torch.randn(batch, LATENT)
    goal = torch.randn(batch, LATENT)
    cost = latent_cost_fn(rollout_cost, z, goal, pad_chunks=padded)
    low = -torch.ones(ACTIONS)
    return time_call(lambda: cem(cost, low, -low, config, batch=batch, generator=0), repeats)


def mbrl_cem(rollout_cost, config: CEMConfig, repeats: int, padded: bool) -> float:
    from mbrl.planning import CEMOptimizer

    optimizer = CEMOptimizer(
        num_iterations=config.iterations,
        elite_ratio=config.elites / config.samples,
        population_size=config.samples,
        lower_bound=[[-1.0] * ACTIONS] * config.horizon,
        upper_bound=[[1.0] * ACTIONS] * config.horizon,
        alpha=0.0,
        device=torch.device("cpu"),
    )
    z, goal = torch.randn(1, LATENT), torch.randn(1, LATENT)
    cost = latent_cost_fn(rollout_cost, z, goal, pad_chunks=padded)
    x0 = torch.zeros(config.horizon, ACTIONS)
    return time_call(lambda: optimizer.optimize(lambda pop: -cost(pop[None])[0], x0), repeats)


def stepping_cost(model):
    """The cost as a user of the model interface writes it: `rollout`, then the distance."""

    def rollout_cost(z, actions, target):
        latents = model.rollout(z, actions)
        return (latents - target[:, None]).square().mean(dim=(1, 2))

    return rollout_cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--mbrl", action="store_true", help="also time mbrl-lib's CEMOptimizer")
    parser.add_argument("--precision", choices=PRECISIONS, nargs="+", default=list(PRECISIONS))
    args = parser.parse_args()
    torch.manual_seed(0)
    config = CEMConfig()
    model = build_model("standard").eval()  # the paper's dynamics network, as in every model
    call_flops = dynamics_flops(model.dynamics) * config.samples * config.horizon
    call_flops *= config.iterations
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; one call "
        f"{call_flops / 1e9:.2f} GFLOP per problem"
    )
    for precision in args.precision:
        dtype = torch.float32 if precision == "fp32" else torch.bfloat16
        peak = matmul_peak(dtype)
        rollout_cost = planning_rollout_cost(model, precision)
        padded = precision != "fp32"
        print(f"{precision}: matmul peak {peak / 1e9:.0f} GFLOP/s")
        with torch.no_grad():
            for batch in (1, 200):
                repeats = max(1, args.repeats // (batch // 20 + 1))
                seconds = ours(rollout_cost, config, batch, repeats, padded)
                bound = call_flops * batch / peak
                print(
                    f"  ours  B={batch:<4d} {seconds * 1e3:9.1f} ms/call {batch / seconds:8.1f} "
                    f"plans/s {call_flops * batch / seconds / 1e9:6.0f} GFLOP/s  FLOP bound "
                    f"{bound * 1e3:.1f} ms ({seconds / bound:.2f}x)"
                )
            if args.mbrl:
                seconds = mbrl_cem(rollout_cost, config, args.repeats, padded)
                print(
                    f"  mbrl  B=1    {seconds * 1e3:9.1f} ms/call {1 / seconds:8.1f} plans/s "
                    "(CEMOptimizer, one problem per call, the same cost)"
                )
            if args.mbrl and precision == "fp32":
                seconds = mbrl_cem(stepping_cost(model), config, args.repeats, False)
                print(
                    f"  mbrl  B=1    {seconds * 1e3:9.1f} ms/call {1 / seconds:8.1f} plans/s "
                    "(CEMOptimizer, the cost through model.rollout)"
                )


if __name__ == "__main__":
    main()

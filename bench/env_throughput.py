"""Environment throughput: env steps/s with a 64x64 render per step, against bare MuJoCo.

Prints, for each scene: one-process steps/s, two-worker steps/s and their ratio, and the
ratio of one env step to bare MuJoCo on the same model (``mj_step`` x frame skip plus one
plain 64x64 ``mujoco.Renderer`` call), measured in the same run.
Targets: env step <= 1.3x bare; 2 workers >= 1.7x one.

    .venv/bin/python bench/env_throughput.py [--steps 2000]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

import gap  # noqa: F401  (selects headless rendering before mujoco loads)


def env_loop(env_id: str, steps: int) -> tuple[int, float]:
    import gymnasium as gym

    import gap.envs  # noqa: F401

    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 4))
    for action in actions[:50]:  # warm-up
        env.step(action)
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    elapsed = time.perf_counter() - start
    env.close()
    return steps, elapsed


def bare_loop(env_id: str, steps: int) -> float:
    import gymnasium as gym
    import mujoco

    import gap.envs  # noqa: F401
    from gap.envs.sawyer_env import FRAME_SKIP
    from gap.envs.scene import CAMERA_NAME

    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    model, data = env.model, env.data
    renderer = mujoco.Renderer(model, 64, 64)
    for _ in range(50):
        mujoco.mj_step(model, data, FRAME_SKIP)
        renderer.update_scene(data, CAMERA_NAME)
        renderer.render()
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, FRAME_SKIP)
        renderer.update_scene(data, CAMERA_NAME)
        renderer.render()
    elapsed = time.perf_counter() - start
    renderer.close()
    env.close()
    return elapsed / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per measurement")
    args = parser.parse_args()
    context = mp.get_context("spawn")
    print(
        f"{'scene':<8}{'1 proc steps/s':>16}{'2 workers steps/s':>20}{'2w / 1':>8}"
        f"{'env ms':>9}{'bare ms':>9}{'env / bare':>12}"
    )
    from gap.env_ids import ENV_IDS

    for env_id in ENV_IDS.values():
        with context.Pool(1) as pool:
            steps, elapsed = pool.apply(env_loop, (env_id, args.steps))
            bare = pool.apply(bare_loop, (env_id, args.steps))
        one = steps / elapsed
        with context.Pool(2) as pool:
            results = pool.starmap(env_loop, [(env_id, args.steps)] * 2)
        two = sum(s for s, _ in results) / max(e for _, e in results)
        env_ms = 1000 / one
        print(
            f"{env_id.split('/')[1]:<8}{one:>16.0f}{two:>20.0f}{two / one:>8.2f}"
            f"{env_ms:>9.2f}{bare * 1000:>9.2f}{env_ms / (bare * 1000):>12.2f}"
        )


if __name__ == "__main__":
    main()

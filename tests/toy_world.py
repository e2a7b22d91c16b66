"""A tiny structured stand-in for collected video: a 2-D pusher world rendered with numpy.

The video trainer's tests use it where any structured frames will do: a grey square
"hand" moves by (dx, dy) of each action (dz and the gripper are ignored) and pushes a
coloured block it runs into; frames are 64x64 RGB uint8 like the real ones.
"""

from __future__ import annotations

import numpy as np

from gap.data.dataset import Dataset

SIZE = 64
HAND = 6  # half-sizes in pixels
BLOCK = 5
SPEED = 3.0  # pixels per unit action
BLOCK_COLOURS = ((40, 200, 60), (255, 128, 255), (60, 90, 230))


def _render(hand: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    frame = np.full((SIZE, SIZE, 3), (205, 185, 150), dtype=np.uint8)  # a wooden table
    for (x, y), colour in zip(blocks, BLOCK_COLOURS, strict=False):
        xi, yi = int(round(x)), int(round(y))
        frame[max(yi - BLOCK, 0) : yi + BLOCK, max(xi - BLOCK, 0) : xi + BLOCK] = colour
    hx, hy = int(round(hand[0])), int(round(hand[1]))
    frame[max(hy - HAND, 0) : hy + HAND, max(hx - HAND, 0) : hx + HAND] = (70, 70, 70)
    return frame


def _step(hand: np.ndarray, blocks: np.ndarray, action: np.ndarray) -> None:
    lo, hi = HAND, SIZE - HAND
    move = action[:2] * SPEED
    hand += move
    np.clip(hand, lo, hi, out=hand)
    for block in blocks:
        gap = block - hand
        if np.all(np.abs(gap) < HAND + BLOCK):  # overlapping: push along the main axis
            axis = int(np.argmax(np.abs(gap)))
            side = np.sign(gap[axis]) or 1.0
            block[axis] = hand[axis] + side * (HAND + BLOCK)
    np.clip(blocks, BLOCK, SIZE - BLOCK, out=blocks)


def toy_dataset(
    episodes: int = 8,
    steps: int = 40,
    blocks: int = 2,
    seed: int = 0,
    env_id: str = "gap/Blocks-v0",
) -> Dataset:
    """Random-policy episodes in the pusher world (uniform actions in [-1, 1]^4)."""
    rng = np.random.default_rng(seed)
    frames = np.empty((episodes, steps + 1, SIZE, SIZE, 3), dtype=np.uint8)
    actions = rng.uniform(-1.0, 1.0, size=(episodes, steps, 4)).astype(np.float32)
    positions = np.empty((episodes, steps + 1, blocks, 2), dtype=np.float32)
    for e in range(episodes):
        hand = rng.uniform(HAND, SIZE - HAND, size=2)
        pieces = rng.uniform(BLOCK + 8, SIZE - BLOCK - 8, size=(blocks, 2))
        for t in range(steps + 1):
            frames[e, t] = _render(hand, pieces)
            positions[e, t] = pieces
            if t < steps:
                _step(hand, pieces, actions[e, t])
    return Dataset(env_id=env_id, frames=frames, actions=actions, states={"blocks": positions})

"""Offscreen 64x64 rendering from the scene's fixed camera, with the fast visual flags."""

from __future__ import annotations

import mujoco
import numpy as np

from gap.envs.scene import CAMERA_NAME, IMAGE_SIZE

_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
    mujoco.mjtRndFlag.mjRND_FOG,
)


class FrameRenderer:
    """Renders the scene camera to a (64, 64, 3) uint8 image, right side up."""

    def __init__(self, model: mujoco.MjModel, size: int = IMAGE_SIZE):
        self._renderer = mujoco.Renderer(model, size, size)
        self._camera = model.camera(CAMERA_NAME).id
        for flag in _OFF_FLAGS:
            self._renderer.scene.flags[flag] = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        self._renderer.update_scene(data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

"""Offscreen 64x64 rendering from the scene's fixed camera, with the fast visual flags."""

from __future__ import annotations

import atexit
import weakref

import mujoco
import numpy as np

from gap.envs.scene import CAMERA_NAME, IMAGE_SIZE

_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
    mujoco.mjtRndFlag.mjRND_FOG,
)

_LIVE_RENDERERS: weakref.WeakSet[FrameRenderer] = weakref.WeakSet()


def _close_live_renderers() -> None:
    """Free GL contexts before the GL backend tears down at exit (no EGL tracebacks)."""
    for renderer in list(_LIVE_RENDERERS):
        renderer.close()


class FrameRenderer:
    """Renders the scene camera to a (64, 64, 3) uint8 image, right side up."""

    def __init__(self, model: mujoco.MjModel, size: int = IMAGE_SIZE):
        self._renderer = mujoco.Renderer(model, size, size)
        if not _LIVE_RENDERERS:
            # Registered after the GL backend's own exit hook, so it runs before it.
            atexit.unregister(_close_live_renderers)
            atexit.register(_close_live_renderers)
        _LIVE_RENDERERS.add(self)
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


_SHARED: dict[str, FrameRenderer] = {}


def shared_renderer(key: str, model: mujoco.MjModel) -> FrameRenderer:
    """One renderer per ``key`` (a scene) in this process, made from the first ``model``
    seen; it renders the MjData of any copy of that model, with that first model's visuals."""
    renderer = _SHARED.get(key)
    if renderer is None or renderer._renderer is None:
        renderer = _SHARED[key] = FrameRenderer(model)
    return renderer

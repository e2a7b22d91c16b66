"""Goal-Aware Prediction: goal-conditioned latent dynamics models and latent MPC."""

import os

# Headless rendering by default (EGL on Mesa's software renderer: no GPU, no display).
# This must happen before anything imports mujoco, so it lives in the package root.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"

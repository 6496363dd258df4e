"""smolmem: a low-cost community robot toolkit built on LeRobot (SO100/SO101 arms and their MuJoCo twins)."""

import os

# MuJoCo picks its OpenGL backend when first imported; default to headless EGL (set MUJOCO_GL to override).
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

"""The robot model: the KUKA LBR iiwa 14 R820 figures, its MJCF and Pinocchio kinematics.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when it is first imported. A Linux
machine without a display has no GLFW window system, only EGL (or OSMesa), so offscreen
snapshots (:class:`mujoco.Renderer`) default to EGL there when this package is imported
before MuJoCo: every module of the project that imports MuJoCo is in this package or imports
it (:mod:`drivers.mujoco` does). A ``MUJOCO_GL`` that names a backend is left alone.
"""

import os as _os
import platform as _platform
import sys as _sys

if (
    "mujoco" not in _sys.modules
    and _platform.system() == "Linux"
    and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"))
    and not _os.environ.get("MUJOCO_GL")
):
    _os.environ["MUJOCO_GL"] = "egl"

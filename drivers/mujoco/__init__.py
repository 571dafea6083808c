"""The MuJoCo driver: the simulated iiwa 14 (:mod:`.sim`) and its Zenoh shell (:mod:`.driver`).

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when it is first imported. A Linux
machine without a display has no GLFW window system, only EGL (or OSMesa), so offscreen
snapshots (:class:`mujoco.Renderer`) default to EGL there when this package is imported
before MuJoCo (every process of the project imports MuJoCo only through it). A ``MUJOCO_GL``
that names a backend is left alone.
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

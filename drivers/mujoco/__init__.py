"""The MuJoCo driver: the simulated iiwa 14 (:mod:`.sim`) and its Zenoh shell (:mod:`.driver`).

MuJoCo's OpenGL backend for offscreen snapshots defaults to EGL on a Linux machine without a
display when :mod:`cdmp.robot` is imported before MuJoCo; this package imports it first.
"""

import cdmp.robot  # noqa: F401 - before MuJoCo: its OpenGL default (see cdmp.robot)

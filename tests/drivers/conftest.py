"""The driver tests import MuJoCo: let :mod:`drivers.mujoco` choose the headless OpenGL backend
(EGL) first, as every driver process does, or the offscreen snapshot tests would be skipped."""

import drivers.mujoco  # noqa: F401 - before the first `import mujoco` of these tests

"""Demonstrations shared by the generator tests (importable: conftest puts this dir on path)."""

from __future__ import annotations

import numpy as np

GROUPS = {"joints": 7, "position": 3, "quaternion": "quaternion"}


def reach_demo(n: int = 801, duration: float = 2.0, start=(0.2, -0.4), goal=(1.0, 0.3)):
    """A short 2-D reaching motion with a bump (used where speed matters)."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    y = start + np.outer(mj, goal - start) + 0.1 * np.sin(np.pi * u)[:, None] * np.array([1, -1])
    return t, y

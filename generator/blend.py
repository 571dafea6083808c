"""A linear blend of an impedance vector (stiffness, damping) towards a target over time.

Every change of stiffness the generator commands goes through one: the driver never sees a
step in impedance. :meth:`Blend.step` writes into one buffer and allocates nothing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Blend"]


class Blend:
    """Linear blend of a vector towards a target over ``duration`` [s].

    Args:
        value: the starting vector (copied).
        duration: default blend time [s] of :meth:`target` (0 = jump at the next step).
    """

    def __init__(self, value, duration: float) -> None:
        self.value = np.array(value, dtype=float)
        self._from = self.value.copy()
        self._to = self.value.copy()
        self._duration = duration
        self._t = duration

    @property
    def goal(self) -> np.ndarray:
        """The vector being blended to (read it, do not write it)."""
        return self._to

    def target(self, to, duration: float | None = None) -> None:
        """Blend from the current value to ``to`` (no-op when already heading there)."""
        to = np.asarray(to, dtype=float)
        if np.array_equal(to, self._to):
            return
        self._from[:] = self.value
        self._to = to.copy()
        self._t = 0.0
        if duration is not None:
            self._duration = duration

    def step(self, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s]; returns the current value (the blend's own buffer)."""
        if self._t < self._duration:
            self._t = min(self._t + dt, self._duration)
            a = self._t / self._duration if self._duration > 0 else 1.0
            np.multiply(self._from, 1.0 - a, out=self.value)
            self.value += a * self._to
        else:
            self.value[:] = self._to
        return self.value

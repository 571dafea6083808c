"""The tracking error that couples the canonical system to the robot (thesis 3.14, 3.17).

``e2`` is the squared distance between the measured values and the runner's current command
over the coupling's DOFs: scalar DOFs by their difference, a quaternion group by
``2 - 2 |<q_measured, q>|`` (sign-invariant, about angle^2 / 4 for small angles). Evaluated
every step, it allocates nothing.

In robot guidance the scalar part leaves out the error *ahead* along the path (``ahead``: the
DMP's velocity, the path's tangent): an operator pushing the arm along the path is not a
deviation, pushing it off the path or back is. Without this a push more than the log law's
crossing ahead of the command would freeze a DMP whose time is coupled to the rate
(``Coupling.mode`` guidance) for good.
"""

from __future__ import annotations

import numpy as np

from cdmp.errors import DmpError

from .layout import Layout

__all__ = ["TrackingError"]


class TrackingError:
    """``e2(measured)`` against the command buffer ``y`` (read at each call, never copied).

    Args:
        layout: the primitive's DOF layout.
        dofs: group and/or DOF names that enter ``e2``; empty = every DOF.
        y: the runner's command in the layout (its own buffer, updated in place).

    Raises:
        DmpError: an unknown name, or part of a quaternion group only.
    """

    def __init__(self, layout: Layout, dofs: tuple[str, ...], y: np.ndarray) -> None:
        self._y = y
        idx = layout.dof_index(dofs) if dofs else list(range(layout.n_dofs))
        quat_starts = [s.dof.start for s in layout.quaternion_groups]
        q_in = [d for d in quat_starts if all(i in idx for i in range(d, d + 4))]
        for s in layout.quaternion_groups:
            part = [i for i in range(s.dof.start, s.dof.stop) if i in idx]
            if part and len(part) != 4:
                raise DmpError(f"coupling on quaternion group {s.name!r} needs the whole "
                               "group, not single components", value=dofs,
                               allowed=layout.names)
        scalar = [i for i in idx if not any(d <= i < d + 4 for d in q_in)]
        scalar.sort()
        self._q = q_in
        if scalar and scalar == list(range(scalar[0], scalar[-1] + 1)):
            self._slice = slice(scalar[0], scalar[-1] + 1)
            self._idx = None
        else:
            self._slice = None
            self._idx = np.array(scalar, dtype=np.intp)
        self._buf = np.zeros(len(scalar))
        self._buf2 = np.zeros(len(scalar))
        self._any = bool(scalar)

    def __call__(self, measured, ahead: np.ndarray | None = None) -> float:
        """``e2`` for ``measured`` in the layout (same size as ``y``); with ``ahead`` (a
        direction in the layout, e.g. the command's velocity) less the squared part of the
        scalar error along ``ahead`` when it is positive (the arm ahead on the path)."""
        y = self._y
        m = np.asarray(measured, dtype=float)
        if m.shape != y.shape:
            raise DmpError(f"measured must have {y.size} values, got shape {m.shape!r}",
                           value=m.shape, allowed=y.shape)
        e2 = 0.0
        if self._any:
            buf = self._buf
            if self._slice is not None:
                np.subtract(m[self._slice], y[self._slice], out=buf)
            else:
                np.take(m, self._idx, out=buf)
                np.take(y, self._idx, out=self._buf2)
                buf -= self._buf2
            e2 = float(np.dot(buf, buf))
            if ahead is not None:
                d = self._buf2
                if self._slice is not None:
                    np.copyto(d, ahead[self._slice])
                else:
                    np.take(ahead, self._idx, out=d)
                dd = float(np.dot(d, d))
                along = float(np.dot(buf, d))
                if dd > 0.0 and along > 0.0:
                    e2 = max(e2 - along * along / dd, 0.0)
        for d in self._q:
            a = m[d:d + 4].tolist()
            b = y[d:d + 4].tolist()
            e2 += 2.0 - 2.0 * abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        return e2

"""The true contact force between the robot and each obstacle, logged at every physics step.

The driver's published force (``tau_ext``, the TCP wrench) is an estimate, and with a sensor
model a noisy one. A benchmark of the contact reaction needs what the obstacle really felt:
after each physics step (while that step's constraint forces are still in ``MjData``) the log
sums, per obstacle slot, the normal force [N] of every contact between that slot's geom and a
collision geom of the arm or gripper, and writes one row stamped with the robot time the step
ended at [s] (the ``robot_time`` of the state the driver publishes after it).

The rows sit in a ring preallocated at construction (``capacity`` steps, 60 s at 1 kHz by
default): recording allocates no arrays, the oldest rows are overwritten. A robot clock that
goes backwards (a simulation reset starts it again at 0) empties the log at the next step.

Frames and units: normal forces [N] (contact frame, magnitude), robot time [s].
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from cdmp.errors import SimError

if TYPE_CHECKING:  # only for the annotation: the slots are the simulator's
    from .obstacles import ObstacleSlots

__all__ = ["ContactLog", "ContactRows", "DEFAULT_CAPACITY"]

DEFAULT_CAPACITY = 60_000
"""Physics steps the ring keeps: 60 s at the 1 ms time step."""


_SAME_TIME = 1e-6  # robot times closer than this are the same step's [s]


class ContactRows(NamedTuple):
    """Rows of the contact log after a given robot time, oldest first (copies).

    Attributes:
        time: robot time each physics step ended at [s], shape ``(n,)``.
        forces: normal force [N] between the robot and each obstacle now placed (by name),
            each shape ``(n,)``; the column is the obstacle's slot, so rows from before the
            obstacle was placed belong to whatever occupied that slot then.
        total: the sum over every obstacle slot [N], shape ``(n,)``.
        oldest: the oldest robot time the log still holds [s] (``nan`` when empty).
    """

    time: np.ndarray
    forces: dict[str, np.ndarray]
    total: np.ndarray
    oldest: float


class ContactLog:
    """Per physics step, the robot-vs-obstacle normal force of each obstacle slot.

    Args:
        model: the compiled scene.
        data: its data (read after each physics step by :meth:`record`).
        obstacles: the simulation's obstacle slots (which geom is which obstacle).
        capacity: rows the ring keeps (physics steps), at least 2.

    Raises:
        SimError: a capacity that is not a whole number >= 2.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, obstacles: ObstacleSlots,
                 capacity: int = DEFAULT_CAPACITY) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 2:
            raise SimError(f"contact log capacity must be a whole number >= 2, got "
                           f"{capacity!r}", value=capacity, allowed=">= 2")
        self._model, self._data, self._obstacles = model, data, obstacles
        slots = obstacles.slot_geoms
        self._column = np.full(model.ngeom, -1, dtype=np.int64)  # geom -> slot column
        self._column[list(slots)] = np.arange(len(slots))
        self._robot = np.zeros(model.ngeom, dtype=bool)
        self._robot[list(obstacles.robot_geoms)] = True
        self._capacity = capacity
        self._time = np.zeros(capacity)
        self._force = np.zeros((capacity, max(len(slots), 1)))
        self._f6 = np.zeros(6)
        self._next = 0  # the row the next step writes
        self._count = 0  # rows held
        self._last = -math.inf  # robot time of the newest row [s]

    @property
    def capacity(self) -> int:
        """Rows (physics steps) the ring keeps."""
        return self._capacity

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        """Forget every row."""
        self._next = self._count = 0
        self._last = -math.inf

    def record(self) -> None:
        """Log the step that just ended (call after ``mj_step2``, before the next collision
        detection: the contacts and their solved forces then belong to the same step)."""
        m, d = self._model, self._data
        t = float(d.time)
        if t < self._last:  # the robot clock started again (reset)
            self.clear()
        row = self._next
        force = self._force[row]
        force.fill(0.0)
        if d.ncon and self._obstacles.any_placed:
            geoms = d.contact.geom  # (ncon, 2), a view of MjData's contact array
            columns = self._column[geoms]  # a few bytes: the slot of each side, or -1
            if columns.max() >= 0:  # only then walk the contacts (none is an obstacle's
                robot = self._robot  # most of the time)
                for i in np.flatnonzero(columns.max(axis=1) >= 0).tolist():
                    (g1, g2), (c1, c2) = geoms[i].tolist(), columns[i].tolist()
                    col = c1 if c1 >= 0 and robot[g2] else c2 if c2 >= 0 and robot[g1] else -1
                    if col >= 0:
                        mujoco.mj_contactForce(m, d, i, self._f6)
                        force[col] += abs(self._f6[0])
        self._time[row] = t
        self._last = t
        self._next = (row + 1) % self._capacity
        self._count = min(self._count + 1, self._capacity)

    def latest(self, geom: int) -> float:
        """The newest step's true normal force [N] between the robot and the obstacle slot of
        ``geom`` (0 with no step logged, or for a geom that is no slot's)."""
        column = int(self._column[geom]) if 0 <= geom < self._column.size else -1
        if not self._count or column < 0:
            return 0.0
        return float(self._force[(self._next - 1) % self._capacity, column])

    def since(self, since: float) -> ContactRows:
        """The rows stamped after robot time ``since`` [s], oldest first (a row within 1 us
        of ``since`` is the step at ``since``: not after it; robot times are sums of steps).

        Raises:
            SimError: ``since`` not a finite number >= 0, or older than the oldest row the
                ring still holds while it has overwritten rows (the rows asked for are gone;
                the message names the oldest time left).
        """
        if isinstance(since, bool) or not isinstance(since, (int, float)) or not (
                math.isfinite(since) and since >= 0.0):
            raise SimError(f"contact log 'since' must be a robot time >= 0 s, got {since!r}",
                           value=since, allowed=">= 0")
        idx = self._order()
        times = self._time[idx]
        oldest = float(times[0]) if idx.size else math.nan
        step = float(self._model.opt.timestep)
        if self._count == self._capacity and since < oldest - step - 1e-9:
            raise SimError(f"contact log since {since!r} s: the ring of {self._capacity} "
                           f"steps keeps only from {oldest:.3f} s on", value=since,
                           allowed=(oldest, self._last))
        keep = idx[times > since + _SAME_TIME]
        forces = self._force[keep]
        named = {name: forces[:, self._column[self._obstacles.geom(name)]].copy()
                 for name in self._obstacles.placed}
        return ContactRows(self._time[keep], named, forces.sum(axis=1), oldest)

    def _order(self) -> np.ndarray:
        """Row indices, oldest first."""
        start = (self._next - self._count) % self._capacity
        return (start + np.arange(self._count)) % self._capacity

"""Pushes on the simulated robot: world-frame wrenches held on a body for a while.

The operator's hand, a pushing obstacle, a test's disturbance. A push acts at a site (the TCP,
the flange) or at a moving body's centre of mass, until a simulation time; pushes add up. They
are written into ``MjData.xfrc_applied`` before each physics step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from cdmp.errors import SimError
from cdmp.robot import iiwa14

from .inputs import as_vector

__all__ = ["Push", "Pushes"]


class Push(NamedTuple):
    """One push. ``force`` and ``torque`` may be updated in place (the scripted hand does).

    Attributes:
        body: the MuJoCo body id it acts on.
        site: the site id it acts at, ``-1`` for the body's centre of mass.
        force: world-frame force [N], shape (3,).
        torque: world-frame torque [N*m], shape (3,).
        t_end: simulation time [s] it stops at (``inf``: until cleared).
    """

    body: int
    site: int
    force: np.ndarray
    torque: np.ndarray
    t_end: float


def _pushable_bodies(m: mujoco.MjModel) -> dict[str, int]:
    """Robot bodies and free objects (bodies that move), by name."""
    bodies = {}
    for i in range(1, m.nbody):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)
        if name and m.body_mocapid[i] < 0 and m.body_weldid[i] != 0:
            bodies[name] = i
    return bodies


class Pushes:
    """The pushes on one simulation (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._model = model
        self._data = data
        self._sites = {
            name: model.site(name).id for name in (iiwa14.TCP_SITE, iiwa14.FLANGE_SITE)
        }
        self._bodies = _pushable_bodies(model)
        self.active: list[Push] = []
        """The pushes now held (read only; empty when nothing pushes)."""

    @property
    def targets(self) -> tuple[str, ...]:
        """Valid targets: the sites ``tcp``/``flange`` and the moving bodies."""
        return (*self._sites, *self._bodies)

    def add(self, body: str, wrench: np.ndarray, duration: float | None = None) -> Push:
        """Start a push (see :meth:`drivers.mujoco.sim.IiwaSim.apply_wrench`).

        Returns:
            The push, whose ``force``/``torque`` arrays may be changed in place.

        Raises:
            SimError: unknown target, malformed wrench, non-positive duration.
        """
        w = as_vector(wrench, 6, "wrench")
        if duration is None:
            t_end = math.inf
        else:
            if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
                raise SimError(
                    f"duration must be a positive number of seconds, got {duration!r}",
                    value=duration,
                    allowed="> 0 or None",
                )
            t_end = float(self._data.time) + float(duration)
        if body in self._sites:
            site = self._sites[body]
            body_id = int(self._model.site_bodyid[site])
        elif body in self._bodies:
            site, body_id = -1, self._bodies[body]
        else:
            raise SimError(
                f"cannot push {body!r}: not a site or moving body",
                value=body,
                allowed=list(self.targets),
            )
        push = Push(body_id, site, w[:3].copy(), w[3:].copy(), t_end)
        self.active.append(push)
        self.apply()
        return push

    def clear(self) -> None:
        """Remove every push."""
        self.active.clear()
        self._data.xfrc_applied[:] = 0.0

    def apply(self) -> None:
        """Drop the pushes that ended and write the others into ``xfrc_applied``."""
        d = self._data
        now = float(d.time)
        self.active = [p for p in self.active if p.t_end > now]
        d.xfrc_applied[:] = 0.0
        for p in self.active:
            row = d.xfrc_applied[p.body]
            row[:3] += p.force
            row[3:] += p.torque
            if p.site >= 0:  # xfrc_applied acts at the CoM: add the moment of the offset
                row[3:] += np.cross(d.site_xpos[p.site] - d.xipos[p.body], p.force)

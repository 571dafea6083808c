"""A cue's candidates: where a parked obstacle waits for the TCP (or for the arm to press
another obstacle), and which candidate is reached
(:meth:`drivers.mujoco.obstacles.ObstacleSlots.cue` places the obstacle; this is the
per-physics-step test, on arrays made once).

Frames and units: world frame, metres.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CUE_STARTS_MAX", "Cue"]

CUE_STARTS_MAX = 32
"""The most start positions a cue may try."""


class Cue:
    """A parked obstacle waiting for the TCP
    (:meth:`~drivers.mujoco.obstacles.ObstacleSlots.cue`): its candidates, tried in order,
    and the first not yet tried. With ``after`` (another obstacle's name and geom) it waits
    instead for the arm to press that one: every candidate is reached in a physics step whose
    force on it is above ``after_force`` [N] (:attr:`pressed`, set by the caller each step)."""

    __slots__ = ("nears", "radius", "starts", "ends", "speed", "limit", "clearance", "next",
                 "best", "solref", "across", "after", "after_geom", "after_force", "pressed",
                 "_to", "_r2", "_side", "_centre", "_reach")

    def __init__(self, nears: np.ndarray, radius: float, starts: np.ndarray, ends: np.ndarray,
                 speed: float, limit: float, clearance: float, solref: np.ndarray,
                 across: np.ndarray | None, after: tuple[str, int] | None = None,
                 after_force: float = 0.0) -> None:
        self.solref = solref  # its contact softness (parking resets the slot's)
        self.across = across  # (k, 3) unit normals of the planes to reach, or None
        self.nears, self.radius = nears, radius  # (k, 3) [m], [m]
        self.starts, self.ends = starts, ends  # (k, 3) [m]
        self.speed, self.limit, self.clearance = speed, limit, clearance  # [m/s], [N], [m]
        self.next = 0  # the first candidate not yet tried (or passed over)
        self.best = ""  # why the first refused candidate was
        self.after, self.after_geom = after if after is not None else ("", -1)
        self.after_force = after_force  # [N]
        self.pressed = False
        k = nears.shape[0]
        self._to = np.empty((k, 3))  # first_reached's work arrays (made once)
        self._r2 = np.empty(k)
        self._side = np.empty(k)
        # a sphere around every point's radius (and a nanometre for rounding): a TCP outside
        # it has reached none (the usual case, tested on 3 floats)
        centre = nears.mean(axis=0)
        self._centre = centre.tolist()
        self._reach = float(np.linalg.norm(nears - centre, axis=1).max()) + radius + 1e-9

    def first_reached(self, tcp: np.ndarray) -> int:
        """The first candidate from :attr:`next` on whose point the TCP has reached, or -1:
        a point the TCP went by without reaching it (farther than the radius) does not hold
        up the ones after it. A cue ``after`` a contact: :attr:`next` while :attr:`pressed`."""
        if self.after_geom >= 0:
            return self.next if self.pressed and self.next < self.starts.shape[0] else -1
        if math.dist(tcp.tolist(), self._centre) > self._reach:
            return -1
        to = np.subtract(tcp, self.nears, out=self._to)
        ok = np.einsum("ij,ij->i", to, to, out=self._r2) <= self.radius * self.radius
        if self.across is not None:
            ok &= np.einsum("ij,ij->i", to, self.across, out=self._side) >= 0.0
        ok[:self.next] = False
        hit = int(ok.argmax())
        return hit if ok[hit] else -1

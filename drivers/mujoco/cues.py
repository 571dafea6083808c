"""A cue's candidates: where a parked obstacle waits for the TCP (or for the arm to press
another obstacle), and which candidate is reached
(:meth:`drivers.mujoco.obstacles.ObstacleSlots.cue` places the obstacle; this is the
per-physics-step test, on arrays made once).

Frames and units: world frame, metres.
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import SimError

__all__ = ["CUE_STARTS_MAX", "Cue", "candidates", "check_trigger"]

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


def candidates(starts, ends, near, across, radius, clearance, *, contact: bool):
    """A cue's candidates checked: ``(starts, ends, nears, normals)``, arrays of shape
    ``(k, 3)`` (one ``near`` or ``across`` for all repeated; ``normals`` unit, or ``None``).
    A cue after a ``contact`` has no points: its ``nears`` are its starts, unused.

    Raises:
        SimError: starts, ends and points of different or bad shapes (1 to
            :data:`CUE_STARTS_MAX` candidates), a bad ``across``, radius or clearance.
    """
    try:
        a = np.array(starts, dtype=float).reshape(-1, 3)
        b = np.array(ends, dtype=float).reshape(-1, 3)
        c = a if contact else np.array(near, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        a = b = c = np.zeros((0, 3))
    if c.shape[0] == 1:
        c = np.repeat(c, a.shape[0], axis=0)
    normals = None
    if across is not None:
        try:
            normals = np.array(across, dtype=float).reshape(-1, 3)
        except (TypeError, ValueError):
            normals = np.full((1, 3), math.nan)
        if normals.shape[0] == 1:
            normals = np.repeat(normals, a.shape[0], axis=0)
        norm = np.linalg.norm(normals, axis=1, keepdims=True) if normals.size else normals
        if normals.shape != a.shape or not np.isfinite(normals).all() or not (
            norm > 1e-9
        ).all():
            raise SimError(f"cue across must be one non-zero finite [x, y, z] direction or "
                           f"one per start, got {across!r}", value=across)
        normals = normals / norm
    if not (1 <= a.shape[0] <= CUE_STARTS_MAX and a.shape == b.shape == c.shape
            and np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(c).all()):
        raise SimError(f"a cue needs 1 to {CUE_STARTS_MAX} finite [x, y, z] starts, as "
                       f"many ends and one near point or as many, got {starts!r}, "
                       f"{ends!r} and {near!r}", value=[starts, ends, near])
    for what, v, hi in (("radius", 1.0 if contact else radius, 1.0),
                        ("clearance", clearance, 1.0)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not (
            0.0 <= v <= hi and (what != "radius" or v > 0.0)
        ):  # NaN fails too
            lo = "(" if what == "radius" else "["
            raise SimError(f"cue {what} must be a distance in {lo}0, {hi:g}] m, got {v!r}",
                           value=v, allowed=(0.0, hi))
    return a, b, c, normals


def check_trigger(near, radius, across, after, after_force, most: float) -> bool:
    """What a cue waits for, checked as far as it goes without the scene: True for a contact
    (``after``, whose ``after_force`` [N], ``None``: 0, must lie in [0, ``most``]), False for
    the TCP (``near``).

    Raises:
        SimError: both or neither of ``near`` and ``after`` (``radius`` and ``across`` belong
            to ``near``), an ``after_force`` without ``after``, a bool, non-number, NaN or
            out of range one.
    """
    if after is None:
        if near is None:
            raise SimError("a cue needs near (the TCP's point) or after (an obstacle the "
                           "arm presses)", value=None)
        if after_force not in (None, 0.0) or isinstance(after_force, bool):
            raise SimError(f"cue after_force needs after (the obstacle pressed), got "
                           f"{after_force!r}", value=after_force)
        return False
    if near is not None or radius is not None or across is not None:
        raise SimError("a cue waits for the TCP (near, radius, across) or for a contact "
                       "(after), not both", value=after)
    if after_force is not None and (isinstance(after_force, bool) or not isinstance(
            after_force, int | float) or not 0.0 <= after_force <= most):  # NaN fails too
        raise SimError(f"cue after_force must be a force in [0, {most:g}] N, got "
                       f"{after_force!r}", value=after_force, allowed=(0.0, most))
    return True

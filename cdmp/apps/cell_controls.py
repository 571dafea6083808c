"""The simulation's control surface and the library, as a :class:`~cdmp.apps.cell.Cell`
reaches them (``cell.sim``, ``cell.library``): one typed method per request."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from cdmp.errors import LibraryError, SimError
from cdmp.protocol import LibraryRequest, SimRequest

if TYPE_CHECKING:  # the cell imports this module
    from cdmp.apps.cell import Cell

__all__ = ["SimControls", "ContactLogRows", "LibraryAccess", "LIBRARY_KINDS"]

LIBRARY_KINDS = ("demo", "primitive", "task")


class ContactLogRows(NamedTuple):
    """The sim's contact log (:meth:`SimControls.contact_log`), oldest row first.

    Attributes:
        time: robot time each physics step ended at [s], shape ``(n,)``.
        total: robot-vs-obstacle normal force summed over every obstacle [N], shape ``(n,)``.
        forces: the same per obstacle now placed, by name [N], each ``(n,)``.
        dt: the physics step each row spans [s].
    """

    time: np.ndarray
    total: np.ndarray
    forces: dict[str, np.ndarray]
    dt: float


def _vector(values: Any, what: str) -> list[float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise SimError(f"{what} must be finite numbers, got {values!r}", value=values)
    return arr.tolist()


class SimControls:
    """Requests to the simulated driver's ``<ns>/sim/<op>`` surface (sim driver only).

    Every method raises :class:`SimError` with the driver's reason when it refuses.
    """

    def __init__(self, cell: Cell) -> None:
        self._cell = cell

    def request(self, op: str, *, timeout: float = 10.0, **args) -> dict:
        """One sim request (``op`` one of the driver's sim operations); its answer."""
        cell = self._cell
        reply = cell.bus.request(cell.keys.sim(op), SimRequest(
            op=op, args={k: v for k, v in args.items() if v is not None}), timeout=timeout)
        if not reply.ok:
            raise SimError(f"sim {op}: {reply.error}", value=reply.error)
        return reply.data or {}

    # ------------------------------------------------------------------ the operator's hand
    def hand(self, waypoints, **gains) -> dict:
        """Start guiding the TCP along timed ``waypoints`` (rows ``[t, x, y, z(, qw, qx, qy,
        qz)]``, robot time [s], world [m]); ``gains``: the hand's (``max_force`` [N],
        ``hold`` [s] ...). Returns its plan (``duration`` [s])."""
        return self.request("hand", action="start", waypoints=np.asarray(waypoints).tolist(),
                            **gains)

    def hand_report(self) -> dict:
        """The hand's report: the mean and maximum force it needed [N]..."""
        return self.request("hand", action="report")

    def hand_stop(self) -> dict:
        """Let go."""
        return self.request("hand", action="stop")

    def guide(self, waypoints, *, settle: float = 0.0, **gains) -> dict:
        """Guide the TCP by hand along ``waypoints`` (see :meth:`hand`), wait until the hand
        is done (robot time, plus ``settle`` [s]) and return its report."""
        info = self.hand(waypoints, **gains)
        self._cell.wait_robot(info["duration"] + settle + 0.05)
        return self.hand_report()

    def wrench(self, body: str, wrench: Sequence[float], *, duration: float | None = None) -> dict:
        """Push ``body`` with ``wrench`` (force [N], torque [N m], world frame) for
        ``duration`` [s] of robot time (``None``: until :meth:`clear_wrench`)."""
        return self.request("wrench", body=body, wrench=_vector(wrench, "wrench"),
                            duration=duration)

    def clear_wrench(self) -> dict:
        """Remove every push."""
        return self.request("clear_wrench")

    # ------------------------------------------------------------------ the scene
    def obstacle_add(self, name: str, *, shape: str = "box", size: Sequence[float],
                     pos: Sequence[float], quat: Sequence[float] | None = None,
                     time_constant: float | None = None,
                     clearance: float | None = None) -> dict:
        """Add a box (``size``: half sizes [m]) or cylinder (radius, half height) at ``pos``
        [m]; hard, or soft with ``time_constant`` [s]; with ``clearance`` [m] placed only that
        far from every link (else refused)."""
        return self.request("obstacle", action="add", name=name, shape=shape,
                            size=_vector(size, "size"), pos=_vector(pos, "pos"),
                            quat=None if quat is None else _vector(quat, "quat"),
                            time_constant=time_constant, clearance=clearance)

    def obstacle_move(self, name: str, pos: Sequence[float],
                      quat: Sequence[float] | None = None, *,
                      speed: float | None = None, force_limit: float | None = None) -> dict:
        """Move obstacle ``name`` to ``pos`` [m] (and ``quat``) at once, or gliding there at
        ``speed`` [m/s] of robot time (the sim steps it), pushing with at most ``force_limit``
        [N] if given."""
        extra = {k: v for k, v in (("speed", speed), ("force_limit", force_limit))
                 if v is not None}  # (the sim checks them)
        return self.request("obstacle", action="move", name=name, pos=_vector(pos, "pos"),
                            quat=None if quat is None else _vector(quat, "quat"), **extra)

    def obstacle_cue(self, name: str, *, size: Sequence[float], starts, ends, speed: float,
                     near: Sequence[float] | None = None, radius: float | None = None,
                     shape: str = "box", time_constant: float | None = None,
                     force_limit: float | None = None, clearance: float = 0.0, across=None,
                     after: str | None = None, after_force: float | None = None) -> dict:
        """An obstacle that waits parked until the TCP is within ``radius`` [m] of ``near``
        [m], then, in that physics step, appears at the first of ``starts`` ([x, y, z] each,
        [m]) at least ``clearance`` [m] from the arm and glides to the matching one of
        ``ends`` at ``speed`` [m/s] (pushing with at most ``force_limit`` [N]); see
        :meth:`obstacle_cues` for what it did. ``across``: [x, y, z] directions, one or one
        per start: a point is reached only once the TCP is also past the plane through it
        normal to that (a path's tangent). ``after`` instead of ``near``: it waits for the
        arm to press that obstacle (placed, not a waiting cue) with more than ``after_force``
        [N] of true force (default 0: any contact)."""
        extra = {k: v for k, v in (("time_constant", time_constant),
                                   ("force_limit", force_limit), ("radius", radius),
                                   ("after", after), ("after_force", after_force))
                 if v is not None}
        if across is not None:
            extra["across"] = _vector(across, "across")
        if near is not None:
            extra["near"] = _vector(near, "near")
        return self.request("obstacle", action="cue", name=name, shape=shape,
                            size=_vector(size, "size"), starts=_vector(starts, "starts"),
                            ends=_vector(ends, "ends"), speed=speed, clearance=clearance,
                            **extra)

    def obstacle_cues(self) -> dict[str, dict]:
        """What each cued obstacle did, by name: ``state`` waiting, placed (``start``
        index, ``clearance`` [m], ``tcp`` [m] and robot ``time`` [s] it fired at), refused
        (``why``) or dropped (a reset)."""
        return self.request("obstacle", action="list").get("cues", {})

    def obstacle_remove(self, name: str) -> dict:
        """Remove obstacle ``name``."""
        return self.request("obstacle", action="remove", name=name)

    def obstacle_clearance(self, name: str) -> tuple[float, str]:
        """Distance [m] from obstacle ``name`` to the nearest link, and that link's geom."""
        out = self.request("obstacle", action="clearance", name=name)
        return float(out["clearance"]), str(out["geom"])

    def obstacles(self) -> dict[str, dict]:
        """The obstacles in the scene, by name."""
        return self.request("obstacle", action="list")["obstacles"]

    def gliding(self) -> list[str]:
        """The obstacles still gliding (a move with ``speed``), by name."""
        return list(self.request("obstacle", action="list")["gliding"])

    def reset(self, q: Sequence[float] | None = None, *, clear_obstacles: bool = False,
              sensing_seed: int | None = None) -> dict:
        """Put the robot at ``q`` [rad] (default: home) and hold it there; the robot clock
        starts again. ``sensing_seed``: the sensor model's noise starts again from it (a
        lockstep run started at a set robot time then replays)."""
        return self.request("reset", q=None if q is None else _vector(q, "q"),
                            clear_obstacles=clear_obstacles or None,
                            sensing_seed=sensing_seed)

    def burndy(self) -> dict:
        """The burndy scene: the connector's position, the task's poses (``approach``,
        ``grasp``, ``pulled``) and whether the connector is out of its socket."""
        return self.request("burndy")

    def contacts(self) -> list[dict]:
        """The active contacts (geoms, normal force [N])."""
        return self.request("contacts")["contacts"]

    def contact_log(self, since: float = 0.0, *, timeout: float = 30.0) -> ContactLogRows:
        """The TRUE normal force [N] between the robot and each obstacle at every physics
        step stamped after robot time ``since`` [s] (the simulator's contact solution, not
        the driver's estimate). Raises SimError for a bad ``since`` or rows the driver's ring
        no longer holds."""
        out = self.request("contact_log", since=since, timeout=timeout)  # the driver checks it
        return ContactLogRows(np.asarray(out["time"], float), np.asarray(out["total"], float),
                              {n: np.asarray(f, float) for n, f in out["forces"].items()},
                              float(out["dt"]))

    def info(self) -> dict:
        """The simulation's description (bodies, obstacles, clock...)."""
        return self.request("info")

    def snapshot(self, path: str, *, camera: str | None = None, width: int = 640,
                 height: int = 480, timeout: float = 30.0) -> dict:
        """Render ``camera`` offscreen into the PNG file ``path``."""
        return self.request("snapshot", camera=camera, width=width, height=height, path=path,
                            timeout=timeout)


class LibraryAccess:
    """The library service, as the cell reaches it (``<ns>/library/<op>``).

    Every method raises :class:`LibraryError` with the service's reason when it refuses.
    """

    def __init__(self, cell: Cell) -> None:
        self._cell = cell

    def _request(self, op: str, *, kind: str = "", name: str = "", body: dict | None = None,
                 label: str = "", timeout: float = 10.0) -> dict:
        if kind and kind not in LIBRARY_KINDS:
            raise LibraryError(f"unknown library kind {kind!r}", value=kind,
                               allowed=list(LIBRARY_KINDS))
        cell = self._cell
        reply = cell.bus.request(cell.keys.library(op), LibraryRequest(
            op=op, kind=kind, name=name, body=body, label=label, stamp=time.time()),
            timeout=timeout)
        if not reply.ok:
            what = f" {kind}/{name}" if kind else ""
            raise LibraryError(f"library {op}{what}: {reply.error}", value=reply.error)
        return reply.data or {}

    def list(self) -> dict[str, list[dict]]:
        """``{"entries": [...], "broken": [...]}``: every readable item (kind, name, label,
        checksum...) and every file that could not be read (path, reason)."""
        return self._request("list")

    def get(self, kind: str, name: str) -> dict:
        """The stored body of ``kind/name``."""
        return self._request("get", kind=kind, name=name)["body"]

    def put(self, kind: str, name: str, body: dict, *, label: str = "",
            timeout: float = 20.0) -> dict:
        """Store ``body`` as ``kind/name``."""
        return self._request("put", kind=kind, name=name, body=body, label=label,
                             timeout=timeout)

    def delete(self, kind: str, name: str) -> dict:
        """Remove ``kind/name``."""
        return self._request("delete", kind=kind, name=name)

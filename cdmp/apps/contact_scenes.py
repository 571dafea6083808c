"""The contact benchmark's motions and obstacles (``cdmp bench contact``).

Motions: seeded random reaches from the home pose, learned by the cell's supervisor from
synthetic demonstrations stored in its library (as a taught one would be): a TCP reach along
a straight line in task space (min-jerk along the line, the joints by IK sample after sample)
and a joint-space swing (min-jerk in the joints between IK solutions). Every demonstration
holds the joints, the TCP position and its quaternion, so either runs in either space.

Obstacles: callables polled while a primitive runs (``Cell.run_primitive(during=...)``), each
placing boxes from the reference path of the motion (the TCP and link positions recorded in a
free run) at a seeded fraction of its arc length:

- :class:`PathBox`: a box on the gripper's path (or a link's, for the elbow/forearm cases) with
  its near face where that point passes at the fraction; placed before the run, where the
  simulation finds it clear of the arm;
- :class:`MovingBox`: a box that appears beside the path ahead of the TCP once it is at the
  fraction and glides into the path at a set speed (the operator's hand), moved by the
  simulator a physics step at a time (robot time, whatever the polling);
- :class:`SecondBox`: a first :class:`PathBox`, then, once the arm presses it, a second box
  on the path behind the arm (what the retreat runs into), cued in the simulator too.

Frames and units: world frame, metres, seconds of robot time.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.errors import CdmpError, KinematicsError
from cdmp.robot.kinematics import Kinematics
from generator.orientation import make_continuous

__all__ = ["Reach", "PathRef", "make_reach", "path_ref", "PathBox", "MovingBox", "SecondBox",
           "LINKS", "place", "describe", "uniform", "gliding"]

GROUPS: dict[str, Any] = {"joints": 7, "position": 3, "quaternion": "quaternion"}
RATE = 1000.0  # demonstration sample rate [Hz]
LINKS = ("link3", "link4", "link5")  # the elbow and the forearm
GRIPPER_UP = 0.06  # the palm's lower face, this far up the tool axis from the TCP [m]: a box
# on the TCP's own path can pass between the open fingers untouched
LINK_RADIUS = 0.07  # about the iiwa's link radius, to put a box's face at a link's skin [m]
FINGERTIPS = 0.045  # the fingertips, this far down the tool axis from the TCP [m]
_LEADS = {"fingertips": 0.012, "gripper": 0.03, "flange": LINK_RADIUS, "link7": LINK_RADIUS,
          "link6": LINK_RADIUS}
"""Points of the hand end of the arm that may lead a motion, with the skin around each [m]."""
CLEARANCE = 0.003  # a box is placed only this far from every link of the arm [m]
CUE_RADIUS = 0.02  # a moving box's cue fires once the TCP is this near its point, past it [m]
CUE_POLL_S = 0.05  # a cue's report is asked for at most this often, wall time [s]
CUE_LATER = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25)
"""A moving box's cue tries again with the TCP this much more of the path along [arc
fraction] while no gap is clear of the arm (the client that placed it tried while the TCP was
up to 25 % further)."""
_TABLE_MARGIN = 0.12  # the lowest TCP height a reach may go to [m]


class Reach(NamedTuple):
    """A synthetic demonstration (a library ``demo`` body) and what it was made from."""

    name: str
    space: str  # "task" or "joint": the space the bench runs it in
    body: dict
    length: float  # TCP start-to-goal distance [m]
    duration: float  # [s]


class PathRef(NamedTuple):
    """The reference path of a motion, as a free run went: per recorded state, the robot
    time from the run's first state [s], the TCP and link origins [m] and the TCP's
    arc-length fraction [0, 1]."""

    time: np.ndarray  # (n,)
    tcp: np.ndarray  # (n, 3)
    links: dict[str, np.ndarray]  # name -> (n, 3): LINKS, link6, link7, flange, "gripper" (the
    # palm, see GRIPPER_UP) and "fingertips"
    arc: np.ndarray  # (n,)


def _min_jerk(u: np.ndarray) -> np.ndarray:
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def _workspace_ok(p: np.ndarray) -> bool:
    return bool(0.35 <= p[0] <= 0.85 and abs(p[1]) <= 0.45 and _TABLE_MARGIN <= p[2] <= 0.6)


def make_reach(kin: Kinematics, rng: np.random.Generator, *, name: str, space: str,
               length: tuple[float, float] = (0.25, 0.35),
               duration: tuple[float, float] = (2.0, 3.0)) -> Reach:
    """A random reach from the home pose (seeded by ``rng``), ``length`` [m] and
    ``duration`` [s] drawn uniformly; ``space`` "task": straight TCP line, "joint": a swing
    in the joints to the IK solution of the goal.

    Raises:
        RuntimeError: no reachable goal in the workspace after many draws (cannot happen
            with the defaults; a guard against a loop without end).
    """
    q0 = np.array(kin.q_home, float)
    p0, quat0 = kin.fk(q0)
    for _ in range(200):
        direction = rng.normal(size=3)
        direction[2] *= 0.5  # mostly sideways and forwards, not down into the table
        direction /= np.linalg.norm(direction)
        dist = float(rng.uniform(*length))
        goal = p0 + dist * direction
        if not _workspace_ok(goal):
            continue
        try:  # (an unreachable goal raises: draw another)
            q_goal, _ = kin.ik(q0, goal, quat0)
        except KinematicsError:
            continue
        dur = float(rng.uniform(*duration))
        t = np.linspace(0.0, dur, int(round(dur * RATE)) + 1)
        s = _min_jerk(t / dur)
        y = np.empty((t.size, 14))
        if space == "task":
            q = q0.copy()
            ok = True
            for i, si in enumerate(s):
                try:  # the line leaves the reachable workspace on the way: draw another
                    q, _ = kin.ik(q, p0 + si * (goal - p0), quat0, restarts=0,
                                  max_iterations=50)
                except KinematicsError:
                    ok = False
                    break
                y[i, :7] = q
            if not ok or np.max(np.abs(np.diff(y[:, :7], axis=0))) > 0.01:  # no IK jumps
                continue
        else:
            y[:, :7] = q0 + s[:, None] * (np.asarray(q_goal, float) - q0)
        for i in range(t.size):
            pos, quat = kin.fk(y[i, :7])
            y[i, 7:10], y[i, 10:14] = pos, quat
        if y[:, 9].min() < _TABLE_MARGIN:
            continue
        y[:, 10:14] = make_continuous(y[:, 10:14])
        body = {"t": t, "Y": y, "groups": GROUPS,
                "columns": [f"q{i}" for i in range(1, 8)] + ["x", "y", "z", "qw", "qx", "qy",
                                                             "qz"],
                "rate_hz": RATE, "duration": dur, "mean_tcp_force": 0.0, "max_tcp_force": 0.0,
                "source": "generated", "label": f"bench contact {space} reach"}
        return Reach(name, space, body, float(np.linalg.norm(y[-1, 7:10] - p0)), dur)
    raise RuntimeError("no reachable goal found in the workspace")


def path_ref(kin: Kinematics, time_s: np.ndarray, q: np.ndarray) -> PathRef:
    """The reference path of a free run from its recorded robot times ``time_s`` [s] (n,)
    and joint positions ``q`` [rad] (n, 7)."""
    tcp = np.array([kin.fk(qi)[0] for qi in q])
    flange = np.array([kin.fk(qi, "flange")[0] for qi in q])
    axis = (flange - tcp) / np.linalg.norm(flange - tcp, axis=1, keepdims=True)
    links = {name: np.array([kin.fk(qi, name)[0] for qi in q])
             for name in (*LINKS, "link6", "link7")}
    links["gripper"] = tcp + GRIPPER_UP * axis
    links["flange"] = flange
    links["fingertips"] = tcp - FINGERTIPS * axis
    seg = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)]) / max(float(seg.sum()), 1e-9)
    return PathRef(np.asarray(time_s, float) - float(time_s[0]), tcp, links, arc)


def _index(arc: np.ndarray, fraction: float) -> int:
    return int(np.clip(np.searchsorted(arc, fraction), 0, arc.size - 1))


def _tangent(points: np.ndarray, i: int, span: int = 20) -> np.ndarray:
    a, b = points[max(i - span, 0)], points[min(i + span, len(points) - 1)]
    d = b - a
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else np.zeros(3)


def place(cell: Cell, name: str, half: float, pos: np.ndarray, tc: float | None) -> str:
    """Add a cube of half size ``half`` [m] at ``pos`` (contact time constant ``tc`` [s],
    ``None``: hard) if it is clear of the arm; the refusal's reason, or "" when placed."""
    try:
        cell.sim.obstacle_add(name, size=[half] * 3, pos=[float(v) for v in pos],
                              time_constant=tc, clearance=CLEARANCE)
    except CdmpError as e:
        return str(e)
    return ""


class PathBox:
    """A cube on the path of ``point`` (``"lead"``: the hand end's leading point, ``"gripper"``:
    the palm, or a link of :data:`LINKS`), its near face where that point's skin passes at
    ``fraction`` of the TCP's arc length (a link's skin: :data:`LINK_RADIUS`).
    :meth:`setup` places it before the run, moving the fraction later in 2 % steps (up to
    ``slack``) while the arm would touch it at the start.

    After :meth:`setup`: ``placed`` (the obstacles placed), ``at`` (the fraction used),
    ``refused`` (why not, if never placed).
    """

    def __init__(self, ref: PathRef, *, point: str, fraction: float, half: float,
                 tc: float | None, name: str = "box", slack: float = 0.14) -> None:
        self.ref, self.point, self.fraction, self.half, self.tc = ref, point, fraction, half, tc
        self.name, self.slack = name, slack
        self.placed: list[str] = []
        self.at = math.nan
        self.refused = ""
        self.where: list[float] = []

    def centre(self, fraction: float) -> np.ndarray:
        """Where the cube's centre goes for ``fraction`` [m, world]; for ``point`` "lead",
        ahead of whichever point of the hand end leads the motion there (:data:`_LEADS`:
        the one farthest along the TCP's direction, its skin included): what the arm meets
        first."""
        ref = self.ref
        i = _index(ref.arc, fraction)
        if self.point == "lead":
            ahead = _tangent(ref.tcp, i)
            lead = max(_LEADS, key=lambda k: float(np.dot(ref.links[k][i] - ref.tcp[i], ahead))
                       + _LEADS[k])
            return ref.links[lead][i] + ahead * (self.half + _LEADS[lead])
        pts = ref.links[self.point]
        skin = 0.0 if self.point == "gripper" else LINK_RADIUS
        return pts[i] + _tangent(pts, i) * (self.half + skin)

    def setup(self, cell: Cell) -> None:
        f = self.fraction
        while f <= self.fraction + self.slack + 1e-9:
            centre = self.centre(f)
            why = place(cell, self.name, self.half, centre, self.tc)
            if not why:
                self.placed.append(self.name)
                self.at, self.where = f, centre.tolist()
                return
            self.refused = why
            f += 0.02

    def __call__(self) -> None:
        return None


class _CuePoll:
    """Asks the simulator what a cue did, at most every :data:`CUE_POLL_S` of wall time (a
    request its loop serves), but when ``final``."""

    def __init__(self) -> None:
        self._asked = -math.inf  # wall time the report was last asked for [s]

    def report(self, cell: Cell, name: str, final: bool) -> dict | None:
        """Cue ``name``'s report (``state`` always set) once it is done, or when ``final``
        whatever it is; ``None`` before. A cue not placed by then is removed: disarmed (it
        must not fire in the hold) and out of the case's contact log."""
        now = time.monotonic()
        if not final and now - self._asked < CUE_POLL_S:
            return None
        self._asked = now
        report = {"state": "waiting", **cell.sim.obstacle_cues().get(name, {})}
        if report["state"] == "waiting" and not final:
            return None
        if report["state"] != "placed":
            with contextlib.suppress(CdmpError):
                cell.sim.obstacle_remove(name)
        return report


class MovingBox:
    """A cube (the operator's hand) that appears once the TCP is ``fraction`` along, a gap
    (the first of ``gaps`` [m] clear of the arm) beside the gripper's path (from above or
    the side, never from the table) at the point the gripper will reach, by the reference
    run's timing, just when the cube's face does; it glides at ``speed`` [m/s, robot time]
    into the path and ``depth`` [m] beyond it, then stays, pushing with at most ``push`` [N]
    (``None``: a ram, whatever it meets): a hand that meets that much resistance stops until
    the arm gives way.

    The simulator does it all in the physics step (a cue: :meth:`SimControls.obstacle_cue`):
    the cube waits parked until the TCP, within :data:`CUE_RADIUS` of the reference path's
    point at ``fraction``, passes it (and again further along, :data:`CUE_LATER`, while no gap
    is clear, or when it went by that point farther than the radius), then appears at the
    first gap clear of the arm and glides, so the case is the same every run (:attr:`at`:
    where along the path it fired). It used to be placed by this client once a poll saw
    the TCP there: tens of milliseconds of robot time late, a different contact each run (seed
    13's task/phase/hand: 1.111 s of contact in the bench, 0.855 s traced by
    ``scripts/measure/contact_case.py``; cued, two runs of seed 13's hand and push cases agree
    within 0.015 s but one, 0.078 and 0.046 s).
    """

    def __init__(self, ref: PathRef, *, fraction: float, half: float, tc: float | None,
                 speed: float, rng: np.random.Generator,
                 gaps: Sequence[float] = (0.06, 0.09, 0.12, 0.15, 0.18), depth: float = 0.02,
                 name: str = "hand", push: float | None = None) -> None:
        self.ref, self.fraction, self.half, self.tc, self.speed = ref, fraction, half, tc, speed
        self.push = push
        self.name, self.gaps, self.depth = name, tuple(gaps), depth
        self.gap = self.gaps[0]
        self._random = rng.normal(size=3)
        self.target = self.side = np.zeros(3)
        self.placed: list[str] = []
        self.at = math.nan
        self.refused = ""
        self.where: list[float] = []
        self.ends_at = math.nan  # robot time the glide ends [s]
        self._cued = False
        self._poll = _CuePoll()

    def _pos(self, travel: float) -> np.ndarray:
        return self.target + self.side * (self.half + self.gap - travel)

    def _aim(self, i: int) -> None:
        """Aim at where the TCP, now at reference index ``i``, will be when the face meets
        the path."""
        ref = self.ref
        j = int(min(np.searchsorted(ref.time, ref.time[i] + self.gap / self.speed),
                    ref.time.size - 1))
        path = ref.links["gripper"]
        self.target = path[j]
        side = np.cross(_tangent(path, j), self._random)
        side[2] = abs(side[2])
        self.side = side / max(float(np.linalg.norm(side)), 1e-9)

    def setup(self, cell: Cell) -> None:
        """Cue the cube in the simulator (it waits there for the TCP)."""
        self._cell = cell
        ref = self.ref
        self._starts, self._ends, self._cands = [], [], []  # (trigger index, gap) each
        nears, across = [], []
        for later in CUE_LATER:  # where the TCP is then, and again later if no gap is clear
            i = int(min(np.searchsorted(ref.arc, self.fraction + later), ref.arc.size - 1))
            if self._cands and i == self._cands[-1][0]:
                break
            for gap in self.gaps:
                self.gap = gap
                self._aim(i)
                self._starts.append(self._pos(0.0))
                self._ends.append(self._pos(self.gap + self.depth))
                self._cands.append((i, gap))
                nears.append(ref.tcp[i])
                across.append(_tangent(ref.tcp, i))
        try:
            cell.sim.obstacle_cue(self.name, size=[self.half] * 3, near=np.array(nears),
                                  radius=CUE_RADIUS, starts=np.array(self._starts),
                                  ends=np.array(self._ends), speed=self.speed,
                                  time_constant=self.tc, force_limit=self.push,
                                  clearance=CLEARANCE, across=np.array(across))
            self._cued = True
        except CdmpError as e:
            self.refused = str(e)

    def refresh(self, *, final: bool = False) -> None:
        """What the cue did, once it has: ``placed``, ``at``, ``where``, ``ends_at``,
        ``refused``; asked of the simulator at most every :data:`CUE_POLL_S` of wall time
        (a request its loop serves), but when ``final`` (the run is over: a cue still
        waiting never fired, and says so)."""
        if not self._cued or self.placed or self.refused:
            return
        report = self._poll.report(self._cell, self.name, final)
        if report is None:
            return
        if report["state"] == "waiting":
            self.refused = (f"the TCP never passed within {CUE_RADIUS * 1e3:.0f} mm of the "
                            "reference path's point the cube waited for")
        elif report["state"] == "placed":
            k = int(report["start"])
            i, self.gap = self._cands[k]
            self.placed.append(self.name)
            self.at = float(self.ref.arc[i])
            self.where = [float(v) for v in self._starts[k]]
            self.ends_at = float(report["time"]) + (self.gap + self.depth) / self.speed
        else:
            self.refused = str(report.get("why", report["state"]))

    def __call__(self) -> None:
        self.refresh()


class SecondBox:
    """A :class:`PathBox` on the gripper's path, then, once the arm presses it (its true force
    above ``touch`` [N]), a second cube behind the arm, on the line back from the palm against
    the way it came: the first of :data:`SPOTS` spots clear of the arm, from ``behind`` [m]
    back (5 mm apart up to 7.5 cm more, then 15 mm apart up to 31.5 cm: the nearest box the
    retreat can run into).

    The simulator does it in the physics step (a cue after a contact:
    :meth:`SimControls.obstacle_cue`), so the case replays: the spots are taken from the
    reference path where the arm meets the first box (its palm there, the path's direction
    there). It used to be placed by this client once a poll saw the contact or the
    generator's collision, tens of milliseconds of robot time late and never twice alike:
    with the arm's palm where it was then (the reference's, shifted by the TCP's offset), and
    also when the generator reported the collision with the true force under ``touch``.
    """

    SPOTS = tuple(0.005 * k for k in range(16)) + tuple(0.09 + 0.015 * k for k in range(16))
    """How far behind ``behind`` each spot is [m] (32: a cue's most)."""

    def __init__(self, ref: PathRef, *, fraction: float, half: float, tc: float | None,
                 half2: float, tc2: float | None, behind: float, touch: float = 5.0) -> None:
        self.first = PathBox(ref, point="lead", fraction=fraction, half=half, tc=tc)
        self.ref, self.half2, self.tc2, self.behind = ref, half2, tc2, behind
        self.touch = touch
        self.placed = self.first.placed
        self.second_at = math.nan  # robot time the second box appeared [s]
        self.second_refused = ""
        self.where2: list[float] = []
        self._spots: list[np.ndarray] = []
        self._cued = False
        self._poll = _CuePoll()

    @property
    def at(self) -> float:
        return self.first.at

    @property
    def refused(self) -> str:
        return self.first.refused

    @property
    def where(self) -> list[float]:
        return self.first.where

    def spots(self) -> list[np.ndarray]:
        """Where the second box may go [m]: behind the palm where the reference path meets
        the first box (at :attr:`at`), against the path's direction there."""
        ref = self.ref
        i = _index(ref.arc, self.first.at)
        palm = ref.links["gripper"]
        forward = _tangent(palm, i)  # the way the arm came: the retreat goes back along -it
        return [palm[i] - forward * (self.behind + back + self.half2) for back in self.SPOTS]

    def setup(self, cell: Cell) -> None:
        self._cell = cell
        self.first.setup(cell)
        if not self.first.placed:
            return
        self._spots = self.spots()
        try:
            cell.sim.obstacle_cue("second", size=[self.half2] * 3, starts=self._spots,
                                  ends=self._spots, speed=1.0, time_constant=self.tc2,
                                  clearance=CLEARANCE, after=self.first.name,
                                  after_force=self.touch)
            self._cued = True
        except CdmpError as e:
            self.second_refused = str(e)

    def refresh(self, *, final: bool = False) -> None:
        """What the cue did, once it has (asked at most every :data:`CUE_POLL_S` of wall
        time, but when ``final``)."""
        if not self._cued or len(self.placed) > 1 or self.second_refused:
            return
        report = self._poll.report(self._cell, "second", final)
        if report is None:
            return
        state = report["state"]
        if state == "placed":
            self.placed.append("second")
            self.second_at = float(report["time"])
            self.where2 = [float(v) for v in self._spots[int(report["start"])]]
        else:
            self.second_refused = (f"the arm never pressed the first box above "
                                   f"{self.touch:g} N" if state == "waiting"
                                   else str(report.get("why", state)))

    def __call__(self) -> None:
        self.refresh()


def describe(scene: Any) -> dict:
    """What a scene placed, for the report."""
    out = {"placed": list(scene.placed), "at": None if math.isnan(scene.at) else scene.at,
           "where": list(scene.where)}
    if not scene.placed:
        out["refused"] = scene.refused
    if isinstance(scene, MovingBox) and scene.placed:
        out["speed_m_s"], out["push_n"] = scene.speed, scene.push
    if isinstance(scene, SecondBox):
        out["second_at"] = None if math.isnan(scene.second_at) else scene.second_at
        if len(scene.placed) < 2:
            out["second_refused"] = scene.second_refused or "the first box was not placed"
    return out


def gliding(cell: Cell, scene: Any) -> bool:
    """Whether the scene's moving box is still on its way (held up by the arm, if it pushes
    with a force limit)."""
    return isinstance(scene, MovingBox) and bool(scene.placed) and (
        scene.name in cell.sim.gliding())


def uniform(rng: np.random.Generator, span: Sequence[float]) -> float:
    """A uniform draw in ``span`` = (low, high)."""
    return float(rng.uniform(span[0], span[1]))

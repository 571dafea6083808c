"""The 3D scene and plot channels of ``cdmp view`` and of recordings, in Foxglove's schemas.

:class:`Scene` turns the bus's messages into the JSON of Foxglove's well-known message types
(JSON encoding, ``jsonschema`` schemas named ``foxglove.FrameTransforms``,
``foxglove.PoseInFrame``, ``foxglove.SceneUpdate``, ``foxglove.Log``), which Foxglove's 3D
panel and log panel read from a live connection and from an MCAP file alike, plus small JSON
channels for the plots. ``cdmp view`` serves them live (a state's 3D channels in the SDK's
protobuf spelling of the same schemas, below); ``cdmp telemetry --record`` writes them
beside the raw bus channels (:class:`~cdmp.record.Recorder` with ``scene=True``), so one
layout (``deploy/foxglove/cdmp.layout.json``) opens both.

The channels (:data:`TOPICS`; every frame id is a URDF link of :mod:`cdmp.robot.urdf`):

- ``/tf`` (``foxglove.FrameTransforms``): every URDF joint's child link in its parent link
  (:class:`~cdmp.robot.frames.LinkFrames`), from the DriverState's ``q`` and gripper opening;
  each transform's ``timestamp`` is the DriverState's ``stamp`` (so a reader pairs it with the
  state it came from, to the nanosecond: :func:`stamp_ns`).
- ``/tcp/measured``, ``/tcp/commanded`` (``foxglove.PoseInFrame``, frame ``base``): the
  driver's measured TCP pose, and forward kinematics of the setpoint it applied (``q_cmd``).
- ``/wrench`` (``foxglove.SceneUpdate``): the TCP force as an arrow from the TCP along the
  force (world-aligned), 1 cm per newton up to 0.5 m (:data:`WRENCH_M_PER_N`).
- ``/obstacles`` (``foxglove.SceneUpdate``): the sim's obstacles (box or cylinder), all
  replaced at each update.
- ``/plan`` (``foxglove.SceneUpdate``): the running primitive's planned TCP path (a line
  strip, entity ``plan``) and its goal (a sphere at the goal's TCP position), from each
  GeneratorPlan (a RUN, a GOAL: it moves with the goal); deleted when the motion ends (the
  generator's telemetry goes from a motion to IDLE, DONE, FOLLOW or NO_DRIVER).
- ``/log`` (``foxglove.Log``): mode, task and step changes of the supervisor; every event.
- ``/robot_description`` (``{data: URDF}``, as ROS's ``std_msgs/String``): the URDF, for the
  3D panel's URDF layer (source: topic).
- ``/joints`` (``seq, robot_time, q, q_cmd, error`` [rad], error = q_cmd - q), ``/contact``
  (``force, torque`` norms [N, N m], ``wrench`` [N, N m]), ``/generator`` (``phase``,
  ``alpha`` (the phase's rate factor), ``state``, ``primitive``...): for the plots.

Times are ``{sec, nsec}`` since the epoch, as in Foxglove's schemas. Quaternions in these
messages are Foxglove's ``x y z w``; everywhere else in the project ``w x y z``.

The channels a state makes on every tick (``/tf``, the TCP poses, the wrench arrow) are
spelled by a :class:`Spelling`: :class:`JsonSpelling` (the default: the JSON above, what
recordings hold) or the SDK's own message classes (``cdmp view``'s
:class:`~cdmp.apps.view_native.NativeSpelling`: protobuf, encoded in Rust), so what is drawn
and when is decided here once, for both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, Protocol

from cdmp.protocol import (
    DriverState,
    Event,
    GeneratorPlan,
    GeneratorState,
    GeneratorTelemetry,
    Severity,
    SupervisorStatus,
)
from cdmp.robot.frames import JointLink, LinkFrames

__all__ = ["TOPICS", "SCHEMAS", "SPATIAL_TOPICS", "ARM_TOPICS", "WRENCH_M_PER_N",
           "PLAN_GOAL_DIAMETER", "Spelling", "JsonSpelling", "Scene", "SceneDecimator",
           "stamp_ns", "timestamp"]

WRENCH_M_PER_N = 0.01
"""Length of the wrench arrow per newton of TCP force [m/N] (capped at 0.5 m)."""
_WRENCH_MAX_M = 0.5
_WRENCH_MIN_N = 0.05  # below this force [N] the arrow is deleted (no direction to show)
_WRENCH_SHAFT_D, _WRENCH_HEAD_D = 0.008, 0.02  # the arrow's diameters [m]
_WRENCH_RGBA = (1.0, 0.35, 0.1, 0.9)


class _Topics(NamedTuple):
    tf: str = "/tf"
    tcp_measured: str = "/tcp/measured"
    tcp_commanded: str = "/tcp/commanded"
    wrench: str = "/wrench"
    obstacles: str = "/obstacles"
    plan: str = "/plan"
    log: str = "/log"
    description: str = "/robot_description"
    joints: str = "/joints"
    contact: str = "/contact"
    generator: str = "/generator"


TOPICS = _Topics()
"""The Foxglove topic of each channel (see the module doc)."""
SPATIAL_TOPICS = (TOPICS.tf, TOPICS.tcp_measured, TOPICS.tcp_commanded, TOPICS.wrench)
"""The channels of a state a :class:`Spelling` writes (the rest of a state's are plots)."""
ARM_TOPICS = SPATIAL_TOPICS[:3]
"""The channels of the arm's pose (``Scene.state(..., arm=False)`` leaves them out)."""

# --------------------------------------------------------------------------------------------
# JSON schemas (the parts of Foxglove's published schemas these messages use)

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {
    k: {"type": "number"} for k in ("x", "y", "z")}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion", "properties": {
    k: {"type": "number"} for k in ("x", "y", "z", "w")}}
_COLOR = {"type": "object", "title": "foxglove.Color", "properties": {
    k: {"type": "number"} for k in ("r", "g", "b", "a")}}
_POSE = {"type": "object", "title": "foxglove.Pose",
         "properties": {"position": _VEC3, "orientation": _QUAT}}
_DURATION = {"type": "object", "title": "duration", "properties": {
    "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0}}}


def _schema(title: str, description: str, props: dict[str, Any]) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props}


_FRAME_TRANSFORM = _schema("foxglove.FrameTransform", "A transform between two frames", {
    "timestamp": _TIME, "parent_frame_id": {"type": "string"},
    "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT})
_ARROW = _schema("foxglove.ArrowPrimitive", "An arrow", {
    "pose": _POSE, "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
    "head_length": {"type": "number"}, "head_diameter": {"type": "number"}, "color": _COLOR})
_CUBE = _schema("foxglove.CubePrimitive", "A box", {
    "pose": _POSE, "size": _VEC3, "color": _COLOR})
_CYLINDER = _schema("foxglove.CylinderPrimitive", "A cylinder", {
    "pose": _POSE, "size": _VEC3, "bottom_scale": {"type": "number"},
    "top_scale": {"type": "number"}, "color": _COLOR})
_POINT3 = {"type": "object", "title": "foxglove.Point3", "properties": {
    k: {"type": "number"} for k in ("x", "y", "z")}}
_LINE = _schema("foxglove.LinePrimitive", "A line through points", {
    "type": {"type": "integer", "description": "0 line strip, 1 loop, 2 list"},
    "pose": _POSE, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _POINT3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}})
_SPHERE = _schema("foxglove.SpherePrimitive", "A sphere or ellipsoid", {
    "pose": _POSE, "size": _VEC3, "color": _COLOR})
_ENTITY = _schema("foxglove.SceneEntity", "A visual element of the 3D scene", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
    "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
    "arrows": {"type": "array", "items": _ARROW}, "cubes": {"type": "array", "items": _CUBE},
    "cylinders": {"type": "array", "items": _CYLINDER},
    "lines": {"type": "array", "items": _LINE}, "spheres": {"type": "array", "items": _SPHERE}})
_DELETION = _schema("foxglove.SceneEntityDeletion", "Removes entities", {
    "timestamp": _TIME, "type": {"type": "integer", "description": "0 matching id, 1 all"},
    "id": {"type": "string"}})
_NUMBERS = {"type": "array", "items": {"type": "number"}}

_POSE_IN_FRAME = ("foxglove.PoseInFrame", _schema(
    "foxglove.PoseInFrame", "A timestamped pose in a frame", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}))
_SCENE_UPDATE = ("foxglove.SceneUpdate", _schema(
    "foxglove.SceneUpdate", "An update to the entities of the 3D scene", {
        "deletions": {"type": "array", "items": _DELETION},
        "entities": {"type": "array", "items": _ENTITY}}))

SCHEMAS: dict[str, tuple[str, dict]] = {
    TOPICS.tf: ("foxglove.FrameTransforms", _schema(
        "foxglove.FrameTransforms", "An array of FrameTransform messages",
        {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}})),
    TOPICS.tcp_measured: _POSE_IN_FRAME,
    TOPICS.tcp_commanded: _POSE_IN_FRAME,
    TOPICS.wrench: _SCENE_UPDATE,
    TOPICS.obstacles: _SCENE_UPDATE,
    TOPICS.plan: _SCENE_UPDATE,
    TOPICS.log: ("foxglove.Log", _schema("foxglove.Log", "A log message", {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, "
                  "5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}})),
    TOPICS.description: ("std_msgs/String", _schema(
        "std_msgs/String", "The robot's URDF", {"data": {"type": "string"}})),
    TOPICS.joints: ("cdmp.Joints", _schema("cdmp.Joints", "Joint positions [rad]", {
        "timestamp": _TIME, "seq": {"type": "integer"},
        "robot_time": {"type": "number", "description": "[s]"},
        "q": _NUMBERS, "q_cmd": _NUMBERS,
        "error": {**_NUMBERS, "description": "q_cmd - q [rad]"}})),
    TOPICS.contact: ("cdmp.Contact", _schema("cdmp.Contact", "TCP wrench, world-aligned", {
        "timestamp": _TIME, "robot_time": {"type": "number"},
        "force": {"type": "number", "description": "|F| [N]"},
        "torque": {"type": "number", "description": "|T| [N m]"},
        "wrench": {**_NUMBERS, "description": "fx fy fz [N] tx ty tz [N m]"}})),
    TOPICS.generator: ("cdmp.Generator", _schema("cdmp.Generator", "Phase and its rate", {
        "timestamp": _TIME, "robot_time": {"type": "number"}, "state": {"type": "string"},
        "phase": {"type": "number"},
        "alpha": {"type": "number", "description": "the phase's rate factor alpha_s"},
        "force": {"type": "number"}, "error": {"type": "number"}})),
}
"""``{topic: (schema name, JSON schema)}`` of every channel."""

_LEVEL = {Severity.INFO: 2, Severity.WARNING: 3, Severity.ERROR: 4}
_MOTION_OVER = frozenset({GeneratorState.IDLE, GeneratorState.DONE, GeneratorState.FOLLOW,
                          GeneratorState.NO_DRIVER})  # states that end a shown plan
PLAN_GOAL_DIAMETER = 0.03
"""Diameter of the goal's sphere on ``/plan`` [m]."""


def stamp_ns(stamp: float) -> int:
    """A message ``stamp`` [s since epoch] as integer nanoseconds (the one rounding used)."""
    return round(stamp * 1e9)


def timestamp(stamp: float) -> dict[str, int]:
    """``{sec, nsec}`` of a ``stamp`` [s since epoch], as Foxglove's schemas spell time."""
    sec, nsec = divmod(stamp_ns(max(stamp, 0.0)), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _vec(v) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(wxyz) -> dict[str, float]:
    return {"x": float(wxyz[1]), "y": float(wxyz[2]), "z": float(wxyz[3]), "w": float(wxyz[0])}


def _pose(pos, wxyz) -> dict:
    return {"position": _vec(pos), "orientation": _quat(wxyz)}


def _x_to(direction: Sequence[float]) -> tuple[float, float, float, float]:
    """The shortest rotation (w x y z) taking the x axis onto the unit ``direction``."""
    x, y, z = (float(c) for c in direction)
    w = 1.0 + x  # q = (1 + x.d, x cross d) normalised; x cross d = (0, -z, y)
    if w < 1e-9:  # opposite: half a turn about z
        return 0.0, 0.0, 0.0, 1.0
    n = math.sqrt(w * w + z * z + y * y)
    return w / n, 0.0, -z / n, y / n


class Spelling(Protocol):
    """How the per-state 3D messages are written (:class:`JsonSpelling` for recordings, or
    protobuf bytes for ``cdmp view``: :class:`cdmp.apps.view_native.ProtoWriter`). ``t`` is
    what :meth:`time` made of the state's ``stamp``; positions are [m] in ``frame``,
    quaternions ``w x y z``."""

    def time(self, stamp: float) -> Any:
        """A ``stamp`` [s since epoch] as the messages' time."""

    def frame_transforms(self, t: Any, joints: Sequence[JointLink],
                         rows: Sequence[Sequence[float]]) -> Any:
        """``foxglove.FrameTransforms``: each joint's child in its parent, from rows
        ``x y z qw qx qy qz`` (:meth:`~cdmp.robot.frames.LinkFrames.rows`)."""

    def pose_in_frame(self, t: Any, frame: str, pos: Sequence[float],
                      wxyz: Sequence[float]) -> Any:
        """``foxglove.PoseInFrame``."""

    def arrow(self, t: Any, frame: str, entity: str, pos: Sequence[float],
              wxyz: Sequence[float], shaft_length: float, shaft_diameter: float,
              head_length: float, head_diameter: float, rgba: Sequence[float]) -> Any:
        """``foxglove.SceneUpdate`` replacing ``entity`` by one arrow along the pose's x
        axis [m]."""

    def deletion(self, t: Any, entity: str) -> Any:
        """``foxglove.SceneUpdate`` deleting ``entity``."""


class JsonSpelling:
    """:class:`Spelling` as the JSON of Foxglove's schemas (:data:`SCHEMAS`): plain dicts."""

    def time(self, stamp: float) -> dict[str, int]:
        return timestamp(stamp)

    def frame_transforms(self, t, joints, rows) -> dict:
        return {"transforms": [
            {"timestamp": t, "parent_frame_id": j.parent, "child_frame_id": j.child,
             "translation": {"x": x, "y": y, "z": z},
             "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}
            for j, (x, y, z, qw, qx, qy, qz) in zip(joints, rows, strict=True)]}

    def pose_in_frame(self, t, frame, pos, wxyz) -> dict:
        return {"timestamp": t, "frame_id": frame, "pose": _pose(pos, wxyz)}

    def arrow(self, t, frame, entity, pos, wxyz, shaft_length, shaft_diameter, head_length,
              head_diameter, rgba) -> dict:
        r, g, b, a = rgba
        arrow = {"pose": _pose(pos, wxyz), "shaft_length": shaft_length,
                 "shaft_diameter": shaft_diameter, "head_length": head_length,
                 "head_diameter": head_diameter, "color": {"r": r, "g": g, "b": b, "a": a}}
        return {"deletions": [], "entities": [
            {"timestamp": t, "frame_id": frame, "id": entity, "frame_locked": False,
             "arrows": [arrow]}]}

    def deletion(self, t, entity) -> dict:
        return {"deletions": [{"timestamp": t, "type": 0, "id": entity}], "entities": []}


class SceneDecimator:
    """Keeps one message per period of robot time on a fixed grid: ``due(t)`` is True for
    the first ``t`` [s] at or past each grid point, so the kept rate is ``rate_hz`` on
    average whatever the input's period (a grid restarts after a gap or when the robot clock
    went back: a restarted driver).

    Args:
        rate_hz: the kept rate [Hz of robot time].

    Raises:
        ValueError: ``rate_hz`` not a positive number.
    """

    def __init__(self, rate_hz: float) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self._next = -math.inf

    def due(self, t: float) -> bool:
        if t < self._next - 2.0 * self.period:  # the clock went back
            self._next = t
        if t < self._next:
            return False
        self._next += self.period
        if self._next <= t:  # the first one, or after a gap: a new grid from here
            self._next = t + self.period
        return True


class Scene:
    """Builds every channel of :data:`TOPICS` from bus messages.

    Pure: no I/O, no bus. Remembers only the supervisor's last mode, task and step (to log
    changes), whether the wrench arrow is shown, and whether a plan is shown (and its motion
    was seen running, so the telemetry of before the RUN does not clear it).

    Args:
        frames: the link frames (default the cell's arm with its gripper).
        spelling: how the 3D channels of a state are written (default
            :class:`JsonSpelling`); every other channel is JSON.
    """

    def __init__(self, frames: LinkFrames | None = None, *,
                 spelling: Spelling | None = None) -> None:
        self.frames = frames if frames is not None else LinkFrames.iiwa(gripper=True)
        self.spelling = spelling if spelling is not None else JsonSpelling()
        self._tcp = "tcp" if "tcp" in self.frames.links else self.frames.links[-1]
        self._root = self.frames.root
        self._status: tuple | None = None
        self._arrow = False
        self._plan = False  # a plan is shown
        self._plan_moving = False  # ... and the generator was seen in a motion since

    def description(self) -> dict:
        """``/robot_description``: the URDF."""
        return {"data": self.frames.urdf}

    def state(self, s: DriverState, *, arm: bool = True) -> list[tuple[str, Any]]:
        """``[(topic, message)]`` of one DriverState: ``/tf``, ``/tcp/measured``,
        ``/tcp/commanded``, ``/wrench`` (these in the scene's :class:`Spelling`),
        ``/joints``, ``/contact``.

        Args:
            arm: False: no ``/tf`` and TCP poses, so no forward kinematics (a viewer whose
                arm has not moved); the wrench arrow and the plots still.

        Raises:
            KinematicsError: ``q`` or ``q_cmd`` not finite (a decoded message always is).
        """
        out: list[tuple[str, Any]] = []
        wrench = s.wrench_tcp.tolist()
        f = math.hypot(*wrench[:3])
        spell = self.spelling
        t = spell.time(s.stamp)
        pose = s.tcp_pose.tolist()
        q, q_cmd = s.q.tolist(), s.q_cmd.tolist()
        if arm:  # plain Python floats: a tick's caches are cold (cdmp.robot.frames)
            frames = self.frames
            gripper = min(max(float(s.gripper), 0.0), 1.0)
            rows = frames.rows(q, gripper)
            pos_cmd, quat_cmd = frames.root_pose(frames.rows(q_cmd, gripper), self._tcp)
            out.append((TOPICS.tf, spell.frame_transforms(t, frames.joints, rows)))
            out.append((TOPICS.tcp_measured, spell.pose_in_frame(t, self._root, pose[:3],
                                                                 pose[3:])))
            out.append((TOPICS.tcp_commanded, spell.pose_in_frame(t, self._root, pos_cmd,
                                                                  quat_cmd)))
        arrow = self._wrench(t, pose[:3], wrench[:3], f)
        if arrow is not None:
            out.append((TOPICS.wrench, arrow))
        t = timestamp(s.stamp)
        out.append((TOPICS.joints, {"timestamp": t, "seq": s.seq, "robot_time": s.robot_time,
                                    "q": q, "q_cmd": q_cmd,
                                    "error": [c - m for c, m in zip(q_cmd, q, strict=True)]}))
        out.append((TOPICS.contact, {"timestamp": t, "robot_time": s.robot_time, "force": f,
                                     "torque": math.hypot(*wrench[3:]),
                                     "wrench": wrench}))
        return out

    def _wrench(self, t: Any, origin, force: Sequence[float], f: float) -> Any:
        if f < _WRENCH_MIN_N or not math.isfinite(f):
            if not self._arrow:
                return None  # already deleted
            self._arrow = False
            return self.spelling.deletion(t, "wrench")
        self._arrow = True
        length = min(f * WRENCH_M_PER_N, _WRENCH_MAX_M)
        head = min(0.03, 0.4 * length)
        return self.spelling.arrow(t, self._root, "wrench", origin,
                                   _x_to([c / f for c in force]),
                                   length - head, _WRENCH_SHAFT_D, head, _WRENCH_HEAD_D,
                                   _WRENCH_RGBA)

    def plan(self, p: GeneratorPlan) -> tuple[str, dict]:
        """``/plan`` of one GeneratorPlan: the path as a line strip and the goal as a sphere
        (entity ``plan``, replacing the previous plan)."""
        self._plan, self._plan_moving = True, False
        t = timestamp(p.stamp)
        identity = _pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        points = p.path_tcp.reshape(-1, 3).tolist()
        line = {"type": 0, "pose": identity, "thickness": 0.005, "scale_invariant": False,
                "points": [{"x": x, "y": y, "z": z} for x, y, z in points],
                "color": {"r": 0.1, "g": 0.8, "b": 0.3, "a": 0.9}, "colors": [],
                "indices": []}
        d = PLAN_GOAL_DIAMETER
        sphere = {"pose": _pose(p.goal_tcp, (1.0, 0.0, 0.0, 0.0)),
                  "size": {"x": d, "y": d, "z": d},
                  "color": {"r": 0.1, "g": 0.9, "b": 0.3, "a": 0.8}}
        return TOPICS.plan, {"deletions": [], "entities": [
            {"timestamp": t, "frame_id": self._root, "id": "plan", "frame_locked": False,
             "lines": [line], "spheres": [sphere]}]}

    def plan_over(self, g: GeneratorTelemetry) -> tuple[str, dict] | None:
        """``/plan``'s deletion when this telemetry ends the shown plan's motion (else None)."""
        if not self._plan:
            return None
        if g.state not in _MOTION_OVER:
            self._plan_moving = True
            return None
        if not self._plan_moving:
            return None  # telemetry of before the RUN
        self._plan = self._plan_moving = False
        return TOPICS.plan, {"deletions": [{"timestamp": timestamp(g.stamp), "type": 0,
                                            "id": "plan"}], "entities": []}

    def generator(self, g: GeneratorTelemetry) -> tuple[str, dict]:
        """``/generator`` of one GeneratorTelemetry."""
        return TOPICS.generator, {"timestamp": timestamp(g.stamp), "robot_time": g.robot_time,
                                  "state": g.state.value, "phase": g.phase, "alpha": g.alpha,
                                  "force": g.force, "error": g.error}

    def supervisor(self, s: SupervisorStatus) -> tuple[str, dict] | None:
        """``/log`` when the supervisor's mode, task or step changed (else None)."""
        now = (s.mode, s.task, s.step, s.fault)
        if now == self._status:
            return None
        self._status = now
        step = f" step {s.step + 1}/{s.n_steps}" if s.n_steps and s.step >= 0 else ""
        task = f" task {s.task}" if s.task else ""
        fault = f" FAULT {s.fault}" if s.fault else ""
        return TOPICS.log, {"timestamp": timestamp(s.stamp), "level": 4 if s.fault else 2,
                            "message": f"mode {s.mode.value}{task}{step}{fault}"
                                       f"{': ' + s.message if s.message else ''}",
                            "name": "supervisor", "file": "", "line": 0}

    def event(self, e: Event) -> tuple[str, dict]:
        """``/log`` of one event."""
        return TOPICS.log, {"timestamp": timestamp(e.stamp), "level": _LEVEL.get(e.severity, 2),
                            "message": f"{e.kind}: {e.message}" if e.message else e.kind,
                            "name": e.source, "file": "", "line": 0}

    def obstacles(self, obstacles: dict[str, dict], stamp: float) -> tuple[str, dict]:
        """``/obstacles``: every obstacle the sim reports (``{name: {shape, size, pos,
        quat}}``, MuJoCo half-sizes [m], world frame), replacing the previous ones."""
        t = timestamp(stamp)
        entities = []
        for name, o in sorted(obstacles.items()):
            size = [float(v) for v in o.get("size", ())]
            pose = _pose(o.get("pos", (0, 0, 0)), o.get("quat", (1, 0, 0, 0)))
            color = {"r": 0.8, "g": 0.2, "b": 0.2, "a": 0.6}
            entity = {"timestamp": t, "frame_id": self._root, "id": f"obstacle/{name}",
                      "frame_locked": False}
            if o.get("shape") == "cylinder" and len(size) >= 2:
                entity["cylinders"] = [{"pose": pose, "size": {
                    "x": 2 * size[0], "y": 2 * size[0], "z": 2 * size[1]},
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color}]
            elif len(size) >= 3:
                entity["cubes"] = [{"pose": pose, "size": {
                    "x": 2 * size[0], "y": 2 * size[1], "z": 2 * size[2]}, "color": color}]
            else:
                continue
            entities.append(entity)
        return TOPICS.obstacles, {"deletions": [{"timestamp": t, "type": 1, "id": ""}],
                                  "entities": entities}

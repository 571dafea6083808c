"""Every link's frame of the URDF from the measured joints: what a 3D viewer needs.

:class:`LinkFrames` builds a Pinocchio model from the URDF text of :mod:`cdmp.robot.urdf` (the
same links and joints Foxglove's and RViz's URDF layers read) and turns joint positions into
one parent -> child transform per URDF joint, so a viewer that knows the URDF's tree places
every link. The arm's seven joints come from ``q`` [rad]; the gripper's two prismatic fingers
(``gripper=True``) from the driver's normalised opening (0 closed .. 1 open), each finger at
``opening * its upper limit`` [m], as the simulated gripper moves them symmetrically.

Rows of :meth:`LinkFrames.transforms` are ``x y z qw qx qy qz``: the child link's origin [m]
and orientation (unit quaternion, ``w >= 0``) in its parent link's frame. :meth:`world` gives
a link's pose in the root frame (``base``, the world frame of :mod:`cdmp.robot.kinematics`).

:meth:`~LinkFrames.transforms` runs on every tick of ``cdmp view``, so it is closed form: a
URDF joint places its child at ``origin * motion``, the motion a rotation about the joint's
axis by its angle (revolute), a translation along it (prismatic) or none (fixed).
The origins come from Pinocchio (each joint's transform at the neutral configuration), and
the rows of all joints are a handful of numpy operations on ``(n_joints,)`` arrays
(``w = w0 cos(a/2) - sin(a/2) v0.axis``, ``v = v0 cos(a/2) + sin(a/2) (w0 axis + v0 x axis)``,
``t = t0 + d R0 axis``), about 25 us against 150 us for twelve Pinocchio placements (warm). The
constructor checks them against Pinocchio's forward kinematics at random configurations
(1e-9) and refuses a URDF whose joints they do not reproduce.

:meth:`~LinkFrames.rows` is the same closed form in plain Python floats, and
:meth:`~LinkFrames.root_pose` composes its rows from the root to one link: ``cdmp view``'s
tick uses these. A view ticks every 33 ms on a machine that runs other processes, and each
tick finds the CPU caches cold: each alone after a 33 ms sleep, ``transforms`` took 270 us
(22 warm), a Pinocchio TCP pose 288 us (9), ``rows`` 94 us (5) and ``root_pose`` of new rows
113 us (12), each with a first-call-after-wake floor of about 90 us
(``scripts/measure/view_cold.py``).

A :class:`LinkFrames` holds Pinocchio work data and preallocated output: use one per thread.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from cdmp.errors import KinematicsError
from cdmp.robot import iiwa14
from cdmp.robot.urdf import mjcf_to_urdf

__all__ = ["JointLink", "LinkFrames"]

_N = iiwa14.N_JOINTS


class JointLink(NamedTuple):
    """One URDF joint: its name, the parent link and the child link it places."""

    joint: str
    parent: str
    child: str


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    xyzw = pin.Quaternion(rotation).coeffs()
    quat = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
    return -quat if quat[0] < 0.0 else quat


_KINDS = {"fixed": 0, "revolute": 1, "prismatic": 2}  # the URDF joint types it places
_SELF_CHECK_TOL = 1e-9  # the closed form against Pinocchio [m, quaternion components]


def _joint_links(urdf: str) -> list[tuple[JointLink, int, np.ndarray]]:
    """``(JointLink, kind, unit axis)`` of every joint of a URDF, in document order (kind
    0 fixed, 1 revolute, 2 prismatic; the axis is URDF's default ``1 0 0``
    when the joint names none)."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as e:
        raise KinematicsError(f"not a URDF document: {e}", value=urdf[:80]) from None
    out = []
    for joint in root.iter("joint"):
        name = joint.get("name", "")
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise KinematicsError(f"URDF joint {name!r} lacks a parent or child", value=name)
        kind = _KINDS.get(joint.get("type", ""))
        if kind is None:
            raise KinematicsError(f"URDF joint {name!r} is of type {joint.get('type')!r}",
                                  value=joint.get("type"), allowed=sorted(_KINDS))
        axis_el = joint.find("axis")
        try:
            axis = np.array([float(v) for v in (axis_el.get("xyz", "1 0 0") if axis_el
                                                is not None else "1 0 0").split()])
        except ValueError:
            axis = np.zeros(0)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
            raise KinematicsError(f"URDF joint {name!r} has no usable axis", value=name)
        out.append((JointLink(name, parent.get("link", ""), child.get("link", "")), kind,
                    axis / np.linalg.norm(axis)))
    return out


class LinkFrames:
    """Parent -> child transforms of every joint of a URDF of the arm, from joint positions.

    Args:
        urdf: URDF text whose first seven movable joints are the arm's ``joint1`` ..
            ``joint7``; further movable joints must be the gripper's two prismatic fingers.

    Raises:
        KinematicsError: unparsable URDF, other movable joints, a link Pinocchio lacks.
    """

    def __init__(self, urdf: str) -> None:
        try:
            model = pin.buildModelFromXML(urdf)
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
            raise KinematicsError(f"cannot load the URDF: {exc}", value=urdf[:80]) from exc
        names = tuple(model.names)[1:]
        if names[:_N] != iiwa14.ARM_JOINTS or len(names) not in (_N, _N + 2):
            raise KinematicsError(f"the URDF's movable joints must be {iiwa14.ARM_JOINTS} "
                                  f"(and two fingers), got {names}", value=names,
                                  allowed=iiwa14.ARM_JOINTS)
        self._urdf = urdf
        self._model = model
        self._data = model.createData()
        self._q = pin.neutral(model)
        self._finger_idx = [model.joints[model.getJointId(n)].idx_q for n in names[_N:]]
        self._finger_max = np.array([model.upperPositionLimit[i] for i in self._finger_idx])
        frames: dict[str, int] = {}
        for i, frame in enumerate(model.frames):
            if frame.type == pin.FrameType.BODY:
                frames.setdefault(frame.name, i)
        parsed = _joint_links(urdf)
        self._joints = tuple(j for j, _, _ in parsed)
        kinds = np.array([k for _, k, _ in parsed], dtype=np.int64)
        axes = np.array([a for _, _, a in parsed]).reshape(-1, 3)
        missing = sorted({name for j in self._joints for name in (j.parent, j.child)}
                         - set(frames))
        if missing:
            raise KinematicsError(f"links {missing} of the URDF are not Pinocchio bodies",
                                  value=missing, allowed=sorted(frames))
        self._frames = frames
        self._pairs = [(frames[j.parent], frames[j.child]) for j in self._joints]
        children = {j.child for j in self._joints}
        roots = [name for name in frames if name not in children]
        self._root = roots[0] if roots else ""
        self._out = np.zeros((len(self._joints), 7))
        self._closed_form(model, kinds, axes)
        child_row = {j.child: row for row, j in enumerate(self._joints)}
        self._chains: dict[str, tuple[int, ...]] = {}  # link -> rows from the root to it
        for link in self.links:
            chain, at = [], link
            while at in child_row and len(chain) <= len(self._joints):
                chain.append(child_row[at])
                at = self._joints[child_row[at]].parent
            self._chains[link] = tuple(reversed(chain))

    def _closed_form(self, model: Any, kinds: np.ndarray, axes: np.ndarray) -> None:
        """The constants of :meth:`transforms` (origins from Pinocchio at the neutral
        configuration), checked against Pinocchio at random configurations.

        Raises:
            KinematicsError: a joint's child does not move as ``origin * motion`` of the
                joint's own coordinate.
        """
        n = len(self._joints)
        source = np.full(n, model.nq, dtype=np.int64)  # a fixed joint reads the extra 0
        for row, j in enumerate(self._joints):
            if kinds[row]:
                if not model.existJointName(j.joint):
                    raise KinematicsError(f"URDF joint {j.joint!r} is not a Pinocchio joint",
                                          value=j.joint, allowed=tuple(model.names)[1:])
                source[row] = model.joints[model.getJointId(j.joint)].idx_q
        self._source = source
        self._config = np.zeros(model.nq + 1)  # Pinocchio's q, then a 0 for fixed joints
        self._revolute = (kinds == 1).astype(np.float64)
        self._prismatic = (kinds == 2).astype(np.float64)
        origin = self._pinocchio_rows(self._q).copy()
        self._t0 = origin[:, :3].copy()
        self._w0 = origin[:, 3].copy()
        v0 = origin[:, 4:].copy()
        self._v0 = v0
        self._dot = np.einsum("ij,ij->i", v0, axes)  # v0 . axis
        self._cross = self._w0[:, None] * axes + np.cross(v0, axes)  # w0 axis + v0 x axis
        r0 = np.array([pin.Quaternion(w, *v).toRotationMatrix() for w, v in
                       zip(self._w0, v0, strict=True)]).reshape(-1, 3, 3)
        self._slide = np.einsum("ijk,ik->ij", r0, axes)  # R0 axis: a prismatic's direction
        self._half = np.zeros(n)
        self._c = np.zeros(n)
        self._s = np.zeros(n)
        # rows(): per joint (its coordinate's index in [q..., fingers..., 0], revolute,
        # prismatic, t0 (3), w0, v0 (3), v0.axis, w0 axis + v0 x axis (3), R0 axis (3))
        self._py_rows = tuple(
            (int(source[i]), bool(kinds[i] == 1), bool(kinds[i] == 2), *self._t0[i].tolist(),
             float(self._w0[i]), *v0[i].tolist(), float(self._dot[i]),
             *self._cross[i].tolist(), *self._slide[i].tolist()) for i in range(n))
        self._py_config = [0.0] * (model.nq + 1)
        self._py_fingers = tuple(zip(self._finger_idx, self._finger_max.tolist(), strict=True))
        rng = np.random.default_rng(0)
        for _ in range(3):
            q = rng.uniform(-2.5, 2.5, _N)
            gripper = float(rng.uniform())
            fast = self.transforms(q, gripper).copy()
            slow = self._pinocchio_rows(self._q)
            off = np.maximum(np.abs(fast - slow), np.abs(np.array(
                self.rows(q.tolist(), gripper)) - slow))  # either way of computing them
            err = float(off.max())
            if not err <= _SELF_CHECK_TOL:
                worst = self._joints[int(off.max(axis=1).argmax())].joint
                raise KinematicsError(f"URDF joint {worst!r} does not move its child as "
                                      f"origin * motion ({err:.3g} off Pinocchio)",
                                      value=worst)

    def _pinocchio_rows(self, config: np.ndarray) -> np.ndarray:
        """The rows of :meth:`transforms` by Pinocchio's placements at ``config`` (the
        constructor's reference)."""
        pin.forwardKinematics(self._model, self._data, config)
        pin.updateFramePlacements(self._model, self._data)
        placements = self._data.oMf
        out = np.zeros((len(self._pairs), 7))
        for row, (parent, child) in enumerate(self._pairs):
            rel = placements[parent].actInv(placements[child])
            out[row, :3] = rel.translation
            out[row, 3:] = _quat_wxyz(rel.rotation)
        return out

    @classmethod
    def iiwa(cls, *, gripper: bool = True) -> LinkFrames:
        """The packaged arm (:func:`~cdmp.robot.urdf.mjcf_to_urdf`), with its gripper by
        default (the cell's robot)."""
        return cls(mjcf_to_urdf(gripper=gripper))

    @property
    def urdf(self) -> str:
        """The URDF text the frames are of."""
        return self._urdf

    @property
    def root(self) -> str:
        """The root link: the frame :meth:`world` poses are in (``base``)."""
        return self._root

    @property
    def joints(self) -> tuple[JointLink, ...]:
        """The URDF's joints, one per row of :meth:`transforms`."""
        return self._joints

    @property
    def links(self) -> tuple[str, ...]:
        """Every link of the URDF, root first."""
        return (self._root, *(j.child for j in self._joints))

    def _set(self, q: Any, gripper: float) -> None:
        """Check ``q`` and ``gripper`` and put them in Pinocchio's configuration."""
        try:
            array = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError):
            array = np.empty(0)
        if array.shape != (_N,) or not np.isfinite(array).all():
            raise KinematicsError(f"q must be {_N} finite joint angles [rad], got {q!r}",
                                  value=q, allowed=(_N,))
        if not (isinstance(gripper, int | float) and 0.0 <= gripper <= 1.0):
            raise KinematicsError(f"gripper opening must be in [0, 1], got {gripper!r}",
                                  value=gripper, allowed=(0.0, 1.0))
        self._q[:_N] = array
        for i, top in zip(self._finger_idx, self._finger_max, strict=True):
            self._q[i] = gripper * top

    def transforms(self, q: Any, gripper: float = 0.0) -> np.ndarray:
        """Each URDF joint's child link in its parent link's frame.

        Args:
            q: the arm's joint positions [rad], shape (7,).
            gripper: the gripper's opening, 0 closed .. 1 open (ignored without fingers).

        Returns:
            ``(len(joints), 7)`` rows ``x y z [m], qw qx qy qz``, in :attr:`joints` order.
            The array is reused by the next call: copy it to keep it.

        Raises:
            KinematicsError: ``q`` is not 7 finite numbers, or ``gripper`` out of [0, 1].
        """
        self._set(q, gripper)
        config, out = self._config, self._out
        config[:-1] = self._q
        value = config[self._source]  # each joint's coordinate [rad or m]; 0 when fixed
        half, c, s = self._half, self._c, self._s
        np.multiply(value, self._revolute, out=half)
        half *= 0.5
        np.cos(half, out=c)
        np.sin(half, out=s)
        np.multiply(self._w0, c, out=out[:, 3])
        out[:, 3] -= s * self._dot
        np.multiply(self._v0, c[:, None], out=out[:, 4:])
        out[:, 4:] += self._cross * s[:, None]
        value *= self._prismatic
        np.multiply(self._slide, value[:, None], out=out[:, :3])
        out[:, :3] += self._t0
        out[out[:, 3] < 0.0, 3:] *= -1.0  # w >= 0
        return out

    def rows(self, q: Any, gripper: float = 0.0) -> list[tuple[float, ...]]:
        """:meth:`transforms` in plain Python floats (the same closed form, a new list).

        Args:
            q: the arm's joint positions [rad], 7 numbers (a list is fastest).
            gripper: the gripper's opening, 0 closed .. 1 open (ignored without fingers).

        Returns:
            One tuple ``(x, y, z [m], qw, qx, qy, qz)`` per URDF joint, in :attr:`joints`
            order: the child link in its parent's frame, ``qw >= 0``.

        Raises:
            KinematicsError: ``q`` is not 7 finite numbers, or ``gripper`` out of [0, 1].
        """
        if not (isinstance(gripper, int | float) and 0.0 <= gripper <= 1.0):
            raise KinematicsError(f"gripper opening must be in [0, 1], got {gripper!r}",
                                  value=gripper, allowed=(0.0, 1.0))
        config = self._py_config
        try:
            if len(q) != _N:
                raise TypeError
            for i in range(_N):
                v = float(q[i])
                if not math.isfinite(v):
                    raise ValueError
                config[i] = v
        except (TypeError, ValueError):
            raise KinematicsError(f"q must be {_N} finite joint angles [rad], got {q!r}",
                                  value=q, allowed=(_N,)) from None
        for i, top in self._py_fingers:
            config[i] = gripper * top
        cos, sin = math.cos, math.sin
        out = []
        for (src, revolute, prismatic, tx, ty, tz, w, x, y, z, dot, cx, cy, cz, sx, sy,
             sz) in self._py_rows:
            a = config[src]
            if revolute:
                c, s = cos(0.5 * a), sin(0.5 * a)
                w, x, y, z = w * c - s * dot, x * c + cx * s, y * c + cy * s, z * c + cz * s
            elif prismatic:
                tx, ty, tz = tx + sx * a, ty + sy * a, tz + sz * a
            if w < 0.0:
                w, x, y, z = -w, -x, -y, -z
            out.append((tx, ty, tz, w, x, y, z))
        return out

    def root_pose(self, rows: list[tuple[float, ...]], link: str
                  ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """A link's pose in the root frame from :meth:`rows` (the joints from the root to
        it composed, in plain Python floats): ``((x, y, z) [m], (qw, qx, qy, qz))``,
        ``qw >= 0``; :meth:`world` of the same configuration to 1e-12.

        Raises:
            KinematicsError: an unknown link (the error lists the links).
        """
        chain = self._chains.get(link)
        if chain is None:
            raise KinematicsError(f"unknown link {link!r}", value=link, allowed=self.links)
        px = py = pz = 0.0
        w, x, y, z = 1.0, 0.0, 0.0, 0.0
        for row in chain:
            tx, ty, tz, bw, bx, by, bz = rows[row]
            # p += R(q) t: t + 2 u x (u x t + w t), u = (x, y, z)
            ux = y * tz - z * ty + w * tx
            uy = z * tx - x * tz + w * ty
            uz = x * ty - y * tx + w * tz
            px += tx + 2.0 * (y * uz - z * uy)
            py += ty + 2.0 * (z * ux - x * uz)
            pz += tz + 2.0 * (x * uy - y * ux)
            w, x, y, z = (w * bw - x * bx - y * by - z * bz, w * bx + x * bw + y * bz - z * by,
                          w * by - x * bz + y * bw + z * bx, w * bz + x * by - y * bx + z * bw)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0.0:
            n = -n
        return (px, py, pz), (w / n, x / n, y / n, z / n)

    def world(self, q: Any, link: str, gripper: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """A link's pose in the root frame: ``(position [m] (3,), quaternion w x y z (4,))``.

        Raises:
            KinematicsError: bad ``q`` or ``gripper``, or an unknown link (the error lists
                the links).
        """
        fid = self._frames.get(link)
        if fid is None:
            raise KinematicsError(f"unknown link {link!r}", value=link, allowed=self.links)
        self._set(q, gripper)
        pin.forwardKinematics(self._model, self._data, self._q)
        placement = pin.updateFramePlacement(self._model, self._data, fid)
        return placement.translation.copy(), _quat_wxyz(placement.rotation)

"""``cdmp view``'s per-tick 3D channels in protobuf, the schemas Foxglove's apps know by name.

:class:`NativeSpelling` is a :class:`~cdmp.record.scene.Spelling` that writes protobuf
instead of JSON dicts. The state's 3D channels (``/tf``: ``foxglove.FrameTransforms``, the
TCP poses: ``foxglove.PoseInFrame``, the wrench arrow: ``foxglove.SceneUpdate``) are written here
(:class:`ProtoWriter`): each is a fixed layout of constant bytes (field tags, frame names,
lengths) and doubles, so one ``struct.pack`` of the rows' floats writes it, on the schema the
SDK publishes for the type (``foxglove.messages.X.get_schema()``, on a plain protobuf
channel). Building the SDK's message objects instead (twelve ``FrameTransform`` with their
``Vector3`` and ``Quaternion``, then its Rust encoder) cost 190 us per tick in the view's
loop, where each tick finds the caches cold (``scripts/measure/view_cold.py``).
Recordings keep the JSON spelling (:class:`~cdmp.record.scene.JsonSpelling`): the same
numbers, decided by the same :class:`~cdmp.record.scene.Scene`.

Every double is written, zeros too (proto3 writers leave them out, readers take both), and
fields in the order that matches the rows (a quaternion's ``w`` before ``x y z``: a reader
takes any order); times are ``google.protobuf.Timestamp`` (``seconds``, ``nanos``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import foxglove  # optional: the ``view`` extra (``cdmp`` says so when it is missing)
from foxglove import messages as fm

from cdmp.record.scene import SPATIAL_TOPICS, TOPICS, stamp_ns
from cdmp.robot.frames import JointLink

__all__ = ["NATIVE_TOPICS", "NativeSpelling", "ProtoWriter", "native_channel"]

NATIVE_TOPICS = SPATIAL_TOPICS
"""The topics served in the SDK's protobuf schemas (every other one is JSON)."""

_TYPES = {TOPICS.tf: fm.FrameTransforms, TOPICS.tcp_measured: fm.PoseInFrame,
          TOPICS.tcp_commanded: fm.PoseInFrame, TOPICS.wrench: fm.SceneUpdate}
_MATCHING_ID = fm.SceneEntityDeletionType.MatchingId


def native_channel(topic: str, context: foxglove.Context):
    """The protobuf channel of one of :data:`NATIVE_TOPICS` (it logs bytes), with the schema
    the SDK publishes for its type."""
    return foxglove.Channel(topic, schema=_TYPES[topic].get_schema(),
                            message_encoding="protobuf", context=context)


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _len(field: int, body: bytes) -> bytes:
    """A length-delimited field (a string or a message)."""
    return _varint(field << 3 | 2) + _varint(len(body)) + body


# A pose's doubles, each after its tag (8-byte doubles: 9 bytes a field): a Vector3's x y z
# (fields 1 2 3), then the Quaternion's header and w x y z (fields 4 1 2 3), in the order of
# a row (x y z qw qx qy qz). _POSE_FORMAT follows the pose's header and x's tag.
_VEC3_LEN, _QUAT_LEN = 3 * 9, 4 * 9
_POSE_LEN = 2 + _VEC3_LEN + 2 + _QUAT_LEN
_POSE_FORMAT = "d1sd1sd3sd1sd1sd1sd"
_X, _Y, _Z, _W = b"\x09", b"\x11", b"\x19", b"\x21"


def _pose_head(field: int) -> bytes:
    """A pose message's field header and its Vector3's header, up to x's tag."""
    return _varint(field << 3 | 2) + _varint(_POSE_LEN) + _varint(1 << 3 | 2) \
        + _varint(_VEC3_LEN) + _X


_QUAT_HEAD = _varint(2 << 3 | 2) + _varint(_QUAT_LEN) + _W  # field 2 of the pose (see below)


class ProtoWriter:
    """Writes ``foxglove.FrameTransforms`` (one transform per URDF joint),
    ``foxglove.PoseInFrame`` and the wrench arrow's ``foxglove.SceneUpdate`` (one entity, one
    arrow) as protobuf bytes, from rows ``x y z [m], qw qx qy qz``.

    Args:
        joints: the URDF joints, one per row (:attr:`~cdmp.robot.frames.LinkFrames.joints`).

    The layouts are fixed but for the time (a ``nanos`` varint takes 1 to 5 bytes): a writer
    keeps one ``struct.Struct`` per time length, made once.
    """

    def __init__(self, joints: Sequence[JointLink]) -> None:
        self._names = [_len(2, j.parent.encode()) + _len(3, j.child.encode()) for j in joints]
        self._tf: dict[int, tuple[struct.Struct, list[tuple[bytes, bytes]]]] = {}
        self._poses: dict[tuple[int, str], tuple[struct.Struct, bytes]] = {}
        self._arrows: dict[tuple, tuple[struct.Struct, bytes, bytes, bytes]] = {}

    @staticmethod
    def time(stamp: float) -> bytes:
        """The ``timestamp`` field (1) of ``stamp`` [s since epoch, clamped at 0] as a
        ``google.protobuf.Timestamp``: ``seconds`` and ``nanos``."""
        sec, nsec = divmod(stamp_ns(max(stamp, 0.0)), 1_000_000_000)
        return _len(1, b"\x08" + _varint(sec) + b"\x10" + _varint(nsec))

    def frame_transforms(self, t: bytes, rows: Sequence[Sequence[float]]) -> bytes:
        """``FrameTransforms``: each joint's child in its parent (its row), at time ``t``
        (:meth:`time`).

        Raises:
            ValueError: not one row of 7 numbers per joint.
        """
        packer = self._tf.get(len(t))
        if packer is None:
            packer = self._tf[len(t)] = self._transforms_packer(len(t))
        fmt, consts = packer
        if len(rows) != len(consts):
            raise ValueError(f"{len(rows)} rows for {len(consts)} joints")
        args: list = []
        extend = args.extend
        for (head, names), (x, y, z, qw, qx, qy, qz) in zip(consts, rows, strict=True):
            extend((head, t, names, x, _Y, y, _Z, z, _TF_QUAT_HEAD, qw, _X, qx, _Y, qy, _Z, qz))
        return fmt.pack(*args)

    def _transforms_packer(self, t_len: int) -> tuple[struct.Struct, list[tuple[bytes, bytes]]]:
        fmt, consts = ["<"], []
        pose = _varint(4 << 3 | 2) + _varint(_VEC3_LEN) + _X  # translation: field 4
        for names in self._names:
            body = t_len + len(names) + len(pose) + 3 * 9 - 1 + len(_TF_QUAT_HEAD) + 4 * 9 - 1
            head = _varint(1 << 3 | 2) + _varint(body)  # FrameTransforms.transforms: field 1
            consts.append((head, names + pose))
            fmt.append(f"{len(head)}s{t_len}s{len(names) + len(pose)}s{_POSE_FORMAT}")
        return struct.Struct("".join(fmt)), consts

    def pose_in_frame(self, t: bytes, frame: str, pos: Sequence[float],
                      wxyz: Sequence[float]) -> bytes:
        """``PoseInFrame``: a pose (position [m], quaternion ``w x y z``) in ``frame`` at time
        ``t`` (:meth:`time`)."""
        packer = self._poses.get((len(t), frame))
        if packer is None:
            head = _len(2, frame.encode()) + _pose_head(3)  # frame_id: 2, pose: 3
            packer = self._poses[len(t), frame] = (
                struct.Struct(f"<{len(t)}s{len(head)}s{_POSE_FORMAT}"), head)
        fmt, head = packer
        x, y, z = pos
        w, qx, qy, qz = wxyz
        return fmt.pack(t, head, x, _Y, y, _Z, z, _QUAT_HEAD, w, _X, qx, _Y, qy, _Z, qz)

    def arrow(self, t: bytes, frame: str, entity: str, pos: Sequence[float],
              wxyz: Sequence[float], shaft_length: float, shaft_diameter: float,
              head_length: float, head_diameter: float, rgba: Sequence[float]) -> bytes:
        """``SceneUpdate`` of one entity (``frame_locked`` false) with one arrow along its
        pose's x axis (lengths and diameters [m], ``rgba`` 0..1) at time ``t``
        (:meth:`time`)."""
        key = (len(t), frame, entity, tuple(rgba))
        packer = self._arrows.get(key)
        if packer is None:
            color = _len(6, struct.pack("<cdcdcdcd", _X, rgba[0], _Y, rgba[1], _Z, rgba[2], _W,
                                        rgba[3]))
            arrow_len = len(_pose_head(1)) + 3 * 9 - 1 + len(_QUAT_HEAD) + 4 * 9 - 1 \
                + 4 * 9 + len(color)
            tail = _len(2, frame.encode()) + _len(3, entity.encode()) \
                + _varint(7 << 3 | 2) + _varint(arrow_len) + _pose_head(1)  # arrows: 7
            body = len(t) + len(tail) + arrow_len - len(_pose_head(1))
            head = _varint(2 << 3 | 2) + _varint(body)  # SceneUpdate.entities: field 2
            packer = self._arrows[key] = (struct.Struct(
                f"<{len(head)}s{len(t)}s{len(tail)}s{_POSE_FORMAT}1sd1sd1sd1sd{len(color)}s"),
                head, tail, color)
        fmt, head, tail, color = packer
        x, y, z = pos
        w, qx, qy, qz = wxyz
        return fmt.pack(head, t, tail, x, _Y, y, _Z, z, _QUAT_HEAD, w, _X, qx, _Y, qy, _Z, qz,
                        b"\x11", shaft_length, b"\x19", shaft_diameter, b"\x21", head_length,
                        b"\x29", head_diameter, color)


_TF_QUAT_HEAD = _varint(5 << 3 | 2) + _varint(_QUAT_LEN) + _W  # FrameTransform.rotation: 5


class NativeSpelling:
    """:class:`~cdmp.record.scene.Spelling` as protobuf bytes: of a :class:`ProtoWriter`, and
    the arrow's deletion (rare) the SDK's encoding of its message. Its time is
    ``(Timestamp field bytes, sec, nsec)``."""

    def __init__(self) -> None:
        self._writer: ProtoWriter | None = None
        self._joints: Sequence[JointLink] = ()

    def _writer_of(self, joints: Sequence[JointLink]) -> ProtoWriter:
        if self._writer is None or joints is not self._joints:
            self._writer, self._joints = ProtoWriter(joints), joints
        return self._writer

    def time(self, stamp: float) -> tuple[bytes, int, int]:
        sec, nsec = divmod(stamp_ns(max(stamp, 0.0)), 1_000_000_000)
        return ProtoWriter.time(stamp), sec, nsec

    def frame_transforms(self, t, joints, rows) -> bytes:
        return self._writer_of(joints).frame_transforms(t[0], rows)

    def pose_in_frame(self, t, frame, pos, wxyz) -> bytes:
        return self._writer_of(self._joints).pose_in_frame(t[0], frame, pos, wxyz)

    def arrow(self, t, frame, entity, pos, wxyz, shaft_length, shaft_diameter, head_length,
              head_diameter, rgba) -> bytes:
        return self._writer_of(self._joints).arrow(
            t[0], frame, entity, pos, wxyz, shaft_length, shaft_diameter, head_length,
            head_diameter, rgba)

    def deletion(self, t, entity) -> bytes:
        return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(
            timestamp=fm.Timestamp(t[1], t[2]), type=_MATCHING_ID, id=entity)]).encode()

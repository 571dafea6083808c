"""``cdmp view``'s per-tick 3D channels in the SDK's own message classes (protobuf).

:class:`NativeSpelling` is a :class:`~cdmp.record.scene.Spelling` that builds
``foxglove.messages`` objects (``FrameTransforms``, ``PoseInFrame``, ``SceneUpdate``) instead
of JSON dicts; the typed channels of :func:`native_channel` encode them in the SDK's Rust code
(protobuf, with the schema Foxglove's apps know by name) when they are logged. For the twelve
link transforms of a state that is about 16 us of Python against 90 us for the JSON dict and
its ``json.dumps`` (``scripts/measure/view_tick_cost.py``), and 0.75 kB on the wire instead
of 2.5 kB. Recordings keep the JSON spelling (:class:`~cdmp.record.scene.JsonSpelling`):
the same numbers, decided by the same :class:`~cdmp.record.scene.Scene`.
"""

from __future__ import annotations

import foxglove  # optional: the ``view`` extra (``cdmp`` says so when it is missing)
from foxglove import channels as fc
from foxglove import messages as fm

from cdmp.record.scene import SPATIAL_TOPICS, TOPICS, stamp_ns

__all__ = ["NATIVE_TOPICS", "NativeSpelling", "native_channel"]

NATIVE_TOPICS = SPATIAL_TOPICS
"""The topics served in the SDK's protobuf schemas (every other one is JSON)."""

_CHANNELS = {TOPICS.tf: fc.FrameTransformsChannel, TOPICS.tcp_measured: fc.PoseInFrameChannel,
             TOPICS.tcp_commanded: fc.PoseInFrameChannel, TOPICS.wrench: fc.SceneUpdateChannel}
_MATCHING_ID = fm.SceneEntityDeletionType.MatchingId


def native_channel(topic: str, context: foxglove.Context):
    """The SDK's typed channel of one of :data:`NATIVE_TOPICS` (schema and protobuf encoding
    advertised by the SDK)."""
    return _CHANNELS[topic](topic, context=context)


def _pose(pos, wxyz) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                   orientation=fm.Quaternion(x=wxyz[1], y=wxyz[2], z=wxyz[3], w=wxyz[0]))


class NativeSpelling:
    """:class:`~cdmp.record.scene.Spelling` as ``foxglove.messages`` objects."""

    def time(self, stamp: float) -> fm.Timestamp:
        sec, nsec = divmod(stamp_ns(max(stamp, 0.0)), 1_000_000_000)
        return fm.Timestamp(sec, nsec)

    def frame_transforms(self, t, joints, rows) -> fm.FrameTransforms:
        transform, vec, quat = fm.FrameTransform, fm.Vector3, fm.Quaternion
        return fm.FrameTransforms(transforms=[
            transform(timestamp=t, parent_frame_id=j.parent, child_frame_id=j.child,
                      translation=vec(x=x, y=y, z=z), rotation=quat(x=qx, y=qy, z=qz, w=qw))
            for j, (x, y, z, qw, qx, qy, qz) in zip(joints, rows, strict=True)])

    def pose_in_frame(self, t, frame, pos, wxyz) -> fm.PoseInFrame:
        return fm.PoseInFrame(timestamp=t, frame_id=frame, pose=_pose(pos, wxyz))

    def arrow(self, t, frame, entity, pos, wxyz, shaft_length, shaft_diameter, head_length,
              head_diameter, rgba) -> fm.SceneUpdate:
        r, g, b, a = rgba
        arrow = fm.ArrowPrimitive(pose=_pose(pos, wxyz), shaft_length=shaft_length,
                                  shaft_diameter=shaft_diameter, head_length=head_length,
                                  head_diameter=head_diameter,
                                  color=fm.Color(r=r, g=g, b=b, a=a))
        return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=t, frame_id=frame, id=entity,
                                                       frame_locked=False, arrows=[arrow])])

    def deletion(self, t, entity) -> fm.SceneUpdate:
        return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=t, type=_MATCHING_ID,
                                                                id=entity)])

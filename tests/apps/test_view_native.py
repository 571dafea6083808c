"""cdmp.apps.view_native: the view's 3D channels in protobuf say what the recordings' JSON
says. Each message (written by ProtoWriter; the arrow's deletion encoded by the SDK) is decoded
again with the schema its channel advertises (tests/_lib/protobuf_wire.py, a decoder of its
own), at random configurations, gripper openings and wrenches; the arrow's deletion too; and
ProtoWriter's bytes (transforms, poses, the arrow) decode to what the SDK's own encoder of the
same message decodes to."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove import Context
from foxglove import messages as fm
from protobuf_wire import ProtoSchema

from cdmp import protocol as P
from cdmp.apps.view_native import NATIVE_TOPICS, NativeSpelling, ProtoWriter, native_channel
from cdmp.record.scene import SCHEMAS, TOPICS, Scene, stamp_ns


def state(rng, *, force: float) -> P.DriverState:
    z = np.zeros(7)
    direction = rng.normal(size=3)
    return P.DriverState(
        seq=int(rng.integers(1, 10**6)), stamp=1_797_000_000 + float(rng.uniform(0, 1e5)),
        robot_time=float(rng.uniform(0, 100)), q=rng.uniform(-2.5, 2.5, 7), qd=z,
        tau_measured=z, tau_ext=z,
        wrench_tcp=np.concatenate([force * direction / np.linalg.norm(direction),
                                   rng.normal(size=3)]),
        tcp_pose=np.concatenate([rng.uniform(-1, 1, 3), [1.0, 0.0, 0.0, 0.0]]),
        q_cmd=rng.uniform(-2.5, 2.5, 7), last_command_seq=1, status=P.DriverStatus.COMMANDING,
        clock=P.ClockMode.REALTIME, driver="sim", gripper=float(rng.uniform()))


def wire(message) -> bytes:
    """What the channel sends: ProtoWriter's bytes as they are, an SDK object encoded."""
    return message if isinstance(message, bytes) else message.encode()


def as_json(value):
    """A decoded protobuf message in the JSON spelling's terms: times as {sec, nsec}, no
    unset messages."""
    if isinstance(value, dict):
        if set(value) == {"seconds", "nanos"}:
            return {"sec": value["seconds"], "nsec": value["nanos"]}
        return {k: as_json(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [as_json(v) for v in value]
    return value


def close(native, json_body, path="") -> None:
    """Every field of the JSON body is in the native one, numbers to 1e-15."""
    if isinstance(json_body, dict):
        for k, v in json_body.items():
            assert k in native, f"{path}.{k} missing"
            close(native[k], v, f"{path}.{k}")
    elif isinstance(json_body, list):
        assert len(native) == len(json_body), path
        for i, (a, b) in enumerate(zip(native, json_body, strict=True)):
            close(a, b, f"{path}[{i}]")
    elif isinstance(json_body, float):
        assert native == pytest.approx(json_body, abs=1e-15), path
    else:
        assert native == json_body, path


@pytest.fixture(scope="module")
def schemas():
    context = Context()
    out = {}
    for topic in NATIVE_TOPICS:
        channel = native_channel(topic, context)
        schema = channel.schema()
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            SCHEMAS[topic][0], "protobuf", "protobuf")
        out[topic] = (schema.name, ProtoSchema(schema.data))
    return out


def test_the_native_3d_channels_decode_to_the_numbers_of_the_json_ones(schemas):
    rng = np.random.default_rng(2024)
    json_scene, native_scene = Scene(), Scene(spelling=NativeSpelling())
    topics_seen = set()
    for i in range(40):
        s = state(rng, force=0.0 if i % 5 == 4 else float(rng.uniform(0.1, 80)))
        expected = dict(json_scene.state(s))
        got = native_scene.state(s)
        assert [t for t, _ in got] == list(expected)  # the same channels, same order
        for topic, message in got:
            if topic not in NATIVE_TOPICS:
                assert message == expected[topic]  # the plots: the same JSON dicts
                continue
            name, schema = schemas[topic]
            decoded = as_json(schema.decode(wire(message), name))
            close(decoded, expected[topic], topic)
            topics_seen.add(topic)
        name, schema = schemas[TOPICS.tf]
        stamps = {t["timestamp"]["seconds"] * 10**9 + t["timestamp"]["nanos"] for t in
                  schema.decode(wire(dict(got)[TOPICS.tf]), name)["transforms"]}
        assert stamps == {stamp_ns(s.stamp)}
    assert topics_seen == set(NATIVE_TOPICS)  # the arrow's deletion was among them


def test_a_held_arm_makes_the_wrench_arrow_and_the_plots_only():
    scene = Scene(spelling=NativeSpelling())
    s = state(np.random.default_rng(3), force=5.0)
    assert [t for t, _ in scene.state(s, arm=False)] == [TOPICS.wrench, TOPICS.joints,
                                                          TOPICS.contact]


@pytest.mark.parametrize("stamp", [0.0, -3.0, 1.0, 1_797_000_000.0, 1_797_000_000.000_000_1,
                                   1_797_000_000.999_999_9, 4_102_444_800.25])
def test_the_writer_decodes_as_the_sdk_encoding_of_the_same_message(schemas, stamp):
    """Every length of ``nanos`` varint (1..5 bytes), a zero and a clamped negative time;
    rows with exact zeros (written by the writer, left out by the SDK)."""
    rng = np.random.default_rng(int(stamp * 7) % 1000)
    scene = Scene()
    joints = scene.frames.joints
    rows = scene.frames.rows(rng.uniform(-2.5, 2.5, 7).tolist(), float(rng.uniform()))
    writer = ProtoWriter(joints)
    sec, nsec = divmod(stamp_ns(max(stamp, 0.0)), 10**9)
    t = fm.Timestamp(sec, nsec)
    sdk = fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=t, parent_frame_id=j.parent, child_frame_id=j.child,
        translation=fm.Vector3(x=x, y=y, z=z), rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))
        for j, (x, y, z, qw, qx, qy, qz) in zip(joints, rows, strict=True)])
    name, schema = schemas[TOPICS.tf]
    ours = schema.decode(writer.frame_transforms(ProtoWriter.time(stamp), rows), name)
    assert ours == schema.decode(sdk.encode(), name)
    assert len(ours["transforms"]) == len(joints)
    pos, wxyz = (0.25, 0.0, -1.5), (0.0, 0.6, 0.0, 0.8)
    name, schema = schemas[TOPICS.tcp_commanded]
    pose = fm.Pose(position=fm.Vector3(x=0.25, y=0.0, z=-1.5),
                   orientation=fm.Quaternion(x=0.6, y=0.0, z=0.8, w=0.0))
    sdk_pose = fm.PoseInFrame(timestamp=t, frame_id="base", pose=pose)
    ours = schema.decode(writer.pose_in_frame(ProtoWriter.time(stamp), "base", pos, wxyz), name)
    assert ours == schema.decode(sdk_pose.encode(), name)
    name, schema = schemas[TOPICS.wrench]
    sdk_arrow = fm.SceneUpdate(entities=[fm.SceneEntity(
        timestamp=t, frame_id="base", id="wrench", frame_locked=False, arrows=[
            fm.ArrowPrimitive(pose=pose, shaft_length=0.27, shaft_diameter=0.008,
                              head_length=0.03, head_diameter=0.0,
                              color=fm.Color(r=1.0, g=0.35, b=0.0, a=0.9))])])
    ours = schema.decode(writer.arrow(ProtoWriter.time(stamp), "base", "wrench", pos, wxyz,
                                      0.27, 0.008, 0.03, 0.0, (1.0, 0.35, 0.0, 0.9)), name)
    assert ours == schema.decode(sdk_arrow.encode(), name)
    assert ours["entities"][0]["arrows"][0]["shaft_length"] == 0.27
    with pytest.raises(ValueError, match="rows for"):
        writer.frame_transforms(ProtoWriter.time(stamp), rows[:-1])

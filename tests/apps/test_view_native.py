"""cdmp.apps.view_native: the view's 3D channels in the SDK's protobuf messages say what the
recordings' JSON says. Each message is encoded by the SDK and decoded again with the schema
the SDK's typed channel carries (tests/_lib/protobuf_wire.py, a decoder of its own), at
random configurations, gripper openings and wrenches; the arrow's deletion too."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove import Context
from protobuf_wire import ProtoSchema

from cdmp import protocol as P
from cdmp.apps.view_native import NATIVE_TOPICS, NativeSpelling, native_channel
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
            decoded = as_json(schema.decode(message.encode(), name))
            close(decoded, expected[topic], topic)
            topics_seen.add(topic)
        name, schema = schemas[TOPICS.tf]
        stamps = {t["timestamp"]["seconds"] * 10**9 + t["timestamp"]["nanos"] for t in
                  schema.decode(dict(got)[TOPICS.tf].encode(), name)["transforms"]}
        assert stamps == {stamp_ns(s.stamp)}
    assert topics_seen == set(NATIVE_TOPICS)  # the arrow's deletion was among them


def test_a_held_arm_makes_the_wrench_arrow_and_the_plots_only():
    scene = Scene(spelling=NativeSpelling())
    s = state(np.random.default_rng(3), force=5.0)
    assert [t for t, _ in scene.state(s, arm=False)] == [TOPICS.wrench, TOPICS.joints,
                                                          TOPICS.contact]

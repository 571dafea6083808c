"""Protocol: round trips for every message type and one rejection per kind of bad input."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmp import protocol as P
from cdmp.errors import ProtocolError

Z7 = np.zeros(7)


def _state(**over):
    base = dict(
        seq=3,
        stamp=time.time(),
        robot_time=1.5,
        q=np.linspace(-1, 1, 7),
        qd=Z7,
        tau_measured=Z7,
        tau_ext=Z7,
        wrench_tcp=np.zeros(6),
        tcp_pose=np.array([0.5, 0, 0.6, 1, 0, 0, 0.0]),
        q_cmd=Z7,
        last_command_seq=2,
        status=P.DriverStatus.COMMANDING,
        clock=P.ClockMode.LOCKSTEP,
        driver="sim",
        counters={"rejected": 4},
    )
    base.update(over)
    return P.DriverState(**base)


def _command(**over):
    base = dict(
        seq=7,
        stamp=time.time(),
        q_des=np.full(7, 0.1),
        stiffness=np.full(7, 300.0),
        damping_ratio=np.full(7, 0.9),
    )
    base.update(over)
    return P.JointCommand(**base)


SAMPLES = [
    _state(),
    _command(),
    _command(tau_ff=np.ones(7)),
    P.GeneratorControl(
        op=P.GeneratorOp.LOAD,
        name="reach",
        primitive={
            "schema": 1,
            "weights": np.arange(6.0).reshape(2, 3),
            "names": ["a", "b"],
            "nested": {"k": [1, 2.5, None, True]},
        },
    ),
    P.GeneratorControl(
        op=P.GeneratorOp.RUN,
        goal=np.ones(3),
        start=np.zeros(3),
        tau=2.0,
        stiffness=np.full(7, 150.0),
        space="task",
    ),
    P.GeneratorStatus(
        seq=1,
        stamp=1.0,
        state=P.GeneratorState.RUNNING,
        phase=0.5,
        alpha=-0.2,
        counters={"bad_state": 1},
    ),
    P.GeneratorTelemetry(
        seq=1,
        stamp=1.0,
        robot_time=2.0,
        state=P.GeneratorState.PAUSED,
        phase=0.3,
        alpha=0.0,
        q_des=Z7,
        q=Z7,
        y=np.ones(14),
        force=3.0,
    ),
    P.SupervisorRequest(op="mode", args={"mode": "HAND_GUIDANCE"}),
    P.SupervisorStatus(seq=2, stamp=1.0, mode=P.Mode.AUTONOMOUS, task="burndy", step=1, n_steps=3),
    P.LibraryRequest(op="put", kind="primitive", name="reach", body={"x": 1}),
    P.SimRequest(op="wrench", args={"body": "link7", "wrench": [0, 0, 5, 0, 0, 0]}),
    P.Reply(ok=False, error="nope"),
    P.Reply(ok=True, data={"names": ["a"]}),
    P.Event(
        seq=1,
        stamp=1.0,
        source="driver",
        kind="hold",
        severity=P.Severity.WARNING,
        message="watchdog",
        data={"age_ms": 21.0},
    ),
    P.ProcessStats(seq=1, stamp=1.0, process="generator", counters={"bad": 2}, rss_mb=80.0),
]


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_every_message_type_has_a_sample():
    assert {type(m) for m in SAMPLES} == set(P.MESSAGE_TYPES.values())


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    out = P.decode(P.encode(msg), type(msg))
    for f in dataclasses.fields(msg):
        assert _equal(getattr(msg, f.name), getattr(out, f.name)), f.name
    assert P.decode_any(P.encode(msg)).TAG == msg.TAG


def test_arrays_are_little_endian_float64_bytes_plus_shape():
    raw = msgpack.unpackb(P.encode(_command()), raw=False)
    shape, data = raw["q_des"]
    assert shape == [7]
    assert data == np.full(7, 0.1).astype("<f8").tobytes()
    assert raw["_v"] == P.SCHEMA_VERSION and raw["_t"] == "JointCommand"


def test_decoded_arrays_are_read_only():
    out = P.decode(P.encode(_state()), P.DriverState)
    with pytest.raises(ValueError):
        out.q[0] = 1.0


def _tamper(msg, **fields):
    obj = msgpack.unpackb(P.encode(msg), raw=False)
    for k, v in fields.items():
        if v is KeyError:
            del obj[k]
        else:
            obj[k] = v
    return msgpack.packb(obj, use_bin_type=True)


def _arr(values, shape=None):
    a = np.asarray(values, dtype="<f8")
    return [list(shape if shape is not None else a.shape), a.tobytes()]


BAD = [
    ("wrong type int", _tamper(_command(), seq="7"), "JointCommand.seq: expected an int"),
    ("bool as int", _tamper(_command(), seq=True), "JointCommand.seq: expected an int"),
    ("wrong type float", _tamper(_command(), stamp="now"), "JointCommand.stamp: expected a num"),
    ("wrong shape", _tamper(_command(), q_des=_arr(np.zeros(6))), "q_des: shape (6,) != expec"),
    ("wrong ndim", _tamper(_command(), q_des=_arr(np.zeros((7, 1)))), "q_des: shape (7, 1)"),
    ("bytes do not match shape", _tamper(_command(), q_des=[[7], b"\0" * 55]), "do not hold"),
    (
        "wrong dtype float32",
        _tamper(_command(), q_des=[[7], np.zeros(7, "<f4").tobytes()]),
        "do not hold float64",
    ),
    ("array not bytes", _tamper(_command(), q_des=[[7], [0.0] * 7]), "must be bytes"),
    ("NaN", _tamper(_command(), q_des=_arr([0, 0, math.nan, 0, 0, 0, 0])), "NaN or inf"),
    ("inf", _tamper(_command(), stiffness=_arr([math.inf] * 7)), "NaN or inf"),
    ("NaN scalar", _tamper(_command(), stamp=math.nan), "non-finite"),
    ("out of range array", _tamper(_command(), damping_ratio=_arr([1.5] * 7)), "out of range"),
    ("negative stiffness", _tamper(_command(), stiffness=_arr([-1.0] * 7)), "out of range"),
    ("out of range scalar", _tamper(_command(), seq=-5), "JointCommand.seq: -5 out of range"),
    ("unknown enum", _tamper(_state(), status="DANCING"), "DriverState.status: 'DANCING' is "),
    ("unknown field", _tamper(_command(), torque=1.0), "unknown field(s) ['torque']"),
    ("missing field", _tamper(_command(), q_des=KeyError), "missing field 'q_des'"),
    ("nil required", _tamper(_command(), q_des=None), "JointCommand.q_des: missing value"),
    ("newer version", _tamper(_command(), _v=P.SCHEMA_VERSION + 1), "newer than supported"),
    ("unknown old version", _tamper(_command(), _v=0), "schema version 0 is unknown"),
    ("version not int", _tamper(_command(), _v="1"), "schema version missing"),
    ("no version", _tamper(_command(), _v=KeyError), "schema version missing"),
    ("unknown type", _tamper(_command(), _t="Teleport"), "unknown message type 'Teleport'"),
    ("truncated", P.encode(_command())[:-9], "undecodable payload"),
    ("garbage", b"\xc1\xff\x00garbage", "undecodable payload"),
    ("empty", b"", "undecodable payload"),
    ("not a map", msgpack.packb([1, 2, 3]), "not a message map"),
    ("too long text", _tamper(_state(), driver="x" * 100), "exceeds 32"),
    ("counters wrong", _tamper(_state(), counters={"a": "b"}), "must map a string to an int"),
    ("huge array", _tamper(_command(), q_des=[[10**8], b""]), "too large"),
    ("NaN in free-form", _tamper(P.Reply(ok=True), data={"x": math.nan}), "non-finite"),
    ("map not map", _tamper(P.Reply(ok=True), data=[1]), "expected a map"),
    ("ext type", msgpack.packb(msgpack.ExtType(5, b"x")), "not a message map"),
]


@pytest.mark.parametrize("payload,needle", [(p, n) for _, p, n in BAD], ids=[b[0] for b in BAD])
def test_rejects_bad_input_with_a_clear_message(payload, needle):
    expected = (
        P.DriverState
        if b"DriverState" in payload
        else (P.Reply if b"Reply" in payload else P.JointCommand)
    )
    with pytest.raises(ProtocolError) as err:
        P.decode(payload, expected)
    assert needle in str(err.value)


def test_rejects_message_of_another_type():
    with pytest.raises(ProtocolError, match="expected a JointCommand message, got DriverState"):
        P.decode(P.encode(_state()), P.JointCommand)


def test_rejects_oversized_payload():
    with pytest.raises(ProtocolError, match="exceeds"):
        P.decode(b"\x00" * (P.MAX_PAYLOAD_BYTES + 1), P.JointCommand)


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda: _command(q_des=np.full(7, np.nan)), "NaN or inf"),
        (lambda: _command(q_des=np.zeros(3)), "shape (3,)"),
        (lambda: _command(seq=1.5), "expected int"),
        (lambda: _command(damping_ratio=np.full(7, 2.0)), "out of range"),
        (lambda: _state(status="NOPE"), "is not one of"),
        (lambda: P.Reply(ok=True, data={"x": object()}), "cannot go on the bus"),
        (lambda: P.Reply(ok=True, data={1: 2}), "is not a string"),
        (lambda: P.Reply(ok=True, data={"n": 2**70}), "does not fit 64 bits"),
    ],
)
def test_encode_validates_too(make, needle):
    with pytest.raises(ProtocolError) as err:
        P.encode(make())
    assert needle in str(err.value)


def test_encode_refuses_non_messages():
    with pytest.raises(ProtocolError, match="not a protocol message"):
        P.encode({"seq": 1})


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_crash_decode(data):
    with contextlib.suppress(ProtocolError):
        P.decode(data, P.JointCommand)


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.text(max_size=8),
        st.none()
        | st.integers(-(2**63), 2**63 - 1)
        | st.floats()
        | st.text(max_size=5)
        | st.binary(max_size=16),
        max_size=8,
    )
)
def test_random_maps_with_a_valid_header_are_rejected_cleanly(fields):
    obj = {"_t": "JointCommand", "_v": 1, **fields}
    try:
        P.decode(msgpack.packb(obj, use_bin_type=True), P.JointCommand)
    except ProtocolError:
        pass
    else:  # only possible if hypothesis produced a complete valid command
        raise AssertionError(f"accepted {fields!r}")


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=7, max_size=7))
def test_joint_command_accepts_exactly_the_finite_in_range_vectors(values):
    payload = _tamper(_command(), q_des=_arr(values))
    ok = all(math.isfinite(v) and abs(v) <= 2 * math.pi for v in values)
    if ok:
        assert np.array_equal(P.decode(payload, P.JointCommand).q_des, values)
    else:
        with pytest.raises(ProtocolError):
            P.decode(payload, P.JointCommand)


class TestKeys:
    def test_namespace_prefixes_every_key(self):
        k = P.Keys("robot_2")
        keys = [
            k.driver_state,
            k.driver_command,
            k.generator_status,
            k.generator_control,
            k.supervisor_status,
            k.supervisor_events,
            k.supervisor("mode"),
            k.library("get"),
            k.sim("wrench"),
            k.telemetry("generator"),
            k.alive("driver"),
        ]
        assert all(key.startswith("robot_2/") for key in keys)
        assert len(set(keys)) == len(keys)

    def test_two_robots_never_share_a_key(self):
        a, b = P.Keys("iiwa_a"), P.Keys("iiwa_b")
        assert a.driver_command != b.driver_command
        assert not b.driver_command.startswith(a.ns + "/")

    @pytest.mark.parametrize("ns", ["", "a/*", "a/**", "a b", "a//b", "/a", "a$", None])
    def test_rejects_bad_namespaces(self, ns):
        with pytest.raises(ProtocolError, match="invalid robot namespace"):
            P.Keys(ns)

    @pytest.mark.parametrize("seg", ["*", "a/b", "", "x y"])
    def test_rejects_bad_segments(self, seg):
        with pytest.raises(ProtocolError, match="invalid key segment"):
            P.Keys().supervisor(seg)

    def test_alive_key_round_trip(self):
        k = P.Keys()
        assert k.process_of_alive_key(k.alive("generator")) == "generator"
        with pytest.raises(ProtocolError):
            k.process_of_alive_key("other/alive/x")

"""The typed (msgspec) decoders of the fixed-layout messages against the generic path.

``decode`` reads DriverState, JointCommand and GeneratorTelemetry with a typed msgspec
decoder and falls back to ``decode_full`` (msgpack unpack, the header, every field) for what
that decoder will not take. These tests mutate valid payloads in seeded random ways (values of
every msgpack type in every field, missing and unknown keys, wrong headers, flipped and cut
bytes) and assert that both paths give the same message or the same error, word for word.
"""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmp import protocol as P
from cdmp.errors import ProtocolError
from cdmp.protocol.codec import decode_full

HOT = [P.DriverState, P.JointCommand, P.GeneratorTelemetry]

# a value of each msgpack type, and the edge values of the numeric ones
_VALUES = [None, True, False, 0, 1, -1, 2**63 - 1, -(2**63), 2**64 - 1, 0.5, -0.0, 1e308,
           math.nan, math.inf, -math.inf, "", "x", "COMMANDING", "LOCKSTEP", "RUNNING", "y" * 300,
           b"", b"\x00" * 8, b"\x00" * 400, [], [7], [[7], b"\x00" * 56], [[7], b"\x00" * 55],
           [[3], b"\x00" * 24], [[7], [0.0] * 7], {}, {"a": 1}, {"a": True}, {"a": -1.5},
           {"a": "b"}, {1: 2}, msgpack.ExtType(1, b"x")]


def _sample(cls, rng: np.random.Generator):
    """A valid message of ``cls`` with random in-range values."""
    kw = {}
    for name, spec in cls._SPECS:
        if spec.kind == "array":
            n = spec.shape[0] or int(rng.integers(1, 9))
            lo = -1.0 if spec.lo is None else max(spec.lo, -1.0)
            hi = 1.0 if spec.hi is None else min(spec.hi, 1.0)
            kw[name] = None if spec.optional and rng.random() < 0.5 else rng.uniform(lo, hi, n)
        elif spec.kind == "float":
            lo = 0.0 if spec.lo is None else spec.lo
            hi = 1e3 if spec.hi is None else spec.hi
            kw[name] = float(rng.uniform(lo, min(hi, lo + 1e3)))
        elif spec.kind == "int":
            kw[name] = int(rng.integers(0, 2**40))
        elif spec.kind == "enum":
            kw[name] = list(spec.enum_type)[int(rng.integers(len(spec.enum_type)))]
        elif spec.kind == "str":
            kw[name] = "abc"[: int(rng.integers(0, 4))]
        elif spec.kind == "bool":
            kw[name] = bool(rng.integers(2))
        elif spec.kind == "counters":
            kw[name] = {f"c{i}": int(rng.integers(0, 99)) for i in range(int(rng.integers(0, 4)))}
    return cls(**kw)


def _outcome(fn, payload, cls):
    """``("ok", fields)`` or ``("error", message)``; anything but a ProtocolError fails."""
    try:
        msg = fn(payload, cls)
    except ProtocolError as e:
        return "error", str(e)
    out = []
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        out.append((f.name, type(v).__name__,
                    v.tobytes() if isinstance(v, np.ndarray) else repr(v)))
    return "ok", out


def _same(payload, cls):
    fast, full = _outcome(P.decode, payload, cls), _outcome(decode_full, payload, cls)
    assert fast == full, (payload, fast, full)
    return fast[0]


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.TAG)
def test_every_value_in_every_field_decodes_as_the_generic_path_does(cls):
    rng = np.random.default_rng(20261217)
    seen = {"ok": 0, "error": 0}
    for _ in range(4):
        good = msgpack.unpackb(P.encode(_sample(cls, rng)))
        for key in list(good):
            for value in _VALUES:
                seen[_same(msgpack.packb({**good, key: value}), cls)] += 1
            seen[_same(msgpack.packb({k: v for k, v in good.items() if k != key}), cls)] += 1
        for extra in ("q_", "_x", "seq2"):
            seen[_same(msgpack.packb({**good, extra: 1}), cls)] += 1
        seen[_same(msgpack.packb(good) + b"\x00", cls)] += 1  # trailing bytes
        seen[_same(msgpack.packb(list(good.values())), cls)] += 1  # not a map
    assert seen["ok"] > 20 and seen["error"] > 200, seen  # both outcomes really exercised


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.TAG)
def test_flipped_and_cut_bytes_decode_as_the_generic_path_does(cls):
    rng = np.random.default_rng(77)
    for _ in range(300):
        raw = bytearray(P.encode(_sample(cls, rng)))
        for _ in range(int(rng.integers(1, 4))):
            raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
        _same(bytes(raw), cls)
        _same(bytes(raw[: int(rng.integers(len(raw)))]), cls)


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.TAG)
def test_messages_of_another_type_and_version_decode_as_the_generic_path_does(cls):
    rng = np.random.default_rng(5)
    good = msgpack.unpackb(P.encode(_sample(cls, rng)))
    for other in HOT:
        assert _same(P.encode(_sample(other, rng)), cls) == ("ok" if other is cls else "error")
    for version in (0, 1, P.SCHEMA_VERSION + 1, "2", 2.0, None):
        assert _same(msgpack.packb({**good, "_v": version}), cls) == "error"


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.TAG)
@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(range(12)), value=st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
    | st.text(max_size=8) | st.binary(max_size=64),
    lambda inner: (st.lists(inner, max_size=3)
                   | st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=6))
def test_random_values_decode_as_the_generic_path_does(cls, key, value):
    good = msgpack.unpackb(P.encode(_sample(cls, np.random.default_rng(key))))
    name = sorted(good)[key % len(good)]
    _same(msgpack.packb({**good, name: value}), cls)


def test_the_typed_decoders_are_the_ones_in_use():
    """Each hot type is read by its typed decoder (a regression to the generic path alone
    would pass the tests above)."""
    from cdmp.protocol.codec import _WIRE
    assert set(_WIRE) == set(HOT)
    for cls in HOT:
        assert _WIRE[cls](P.encode(_sample(cls, np.random.default_rng(1)))).seq >= 0


def test_the_encoder_writes_what_msgpack_writes():
    """The hot messages are packed by msgspec: the bytes are msgpack-python's, map order too."""
    rng = np.random.default_rng(3)
    for cls in HOT:
        for _ in range(20):
            raw = P.encode(_sample(cls, rng))
            assert msgpack.packb(msgpack.unpackb(raw), use_bin_type=True) == raw


_MARK = "\x00nested-here\x00"


def _nested(depth: int) -> bytes:
    """The msgpack bytes of ``[[[...[]...]]]``, ``depth`` deep (msgpack-python will not pack
    past 512)."""
    return b"\x91" * depth + b"\x90"


def _packed(good: dict, name: str, value) -> bytes:
    """``good`` with ``name`` set to ``value``; ``bytes`` values are spliced in as packed."""
    if not isinstance(value, tuple):
        return msgpack.packb({**good, name: value})
    head, raw = value  # (prefix bytes of an array, packed element bytes)
    out = msgpack.packb({**good, name: _MARK})
    return out.replace(msgpack.packb(_MARK), head + raw)


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.TAG)
def test_hostile_shapes_decode_as_the_generic_path_does(cls):
    """Deep nesting (a msgspec ``Any`` would recurse), ext types and non-str keys inside an
    array field, counters past the schema's and msgpack's limits, an oversized payload."""
    good = msgpack.unpackb(P.encode(_sample(cls, np.random.default_rng(9))))
    arrays = [n for n, s in cls._SPECS if s.kind == "array" and n in good]
    for name in [*arrays, "counters", "reason"]:
        if name not in good:
            continue
        for value in ((b"", _nested(3000)), (b"\x92", _nested(3000) + b"\xc4\x00"),
                      [[7], msgpack.ExtType(3, b"x")], [{1: 2}, b""], [[7, 1], b"\x00" * 56],
                      [[2**64 - 1], b""]):
            assert _same(_packed(good, name, value), cls) == "error"
    if "counters" in good:
        for n in (257, 100_001):
            assert _same(msgpack.packb({**good, "counters": {f"c{i}": i for i in range(n)}}),
                         cls) == "error"
    huge = msgpack.packb({**good, "reason": "x" * (P.MAX_PAYLOAD_BYTES + 1)})
    assert _same(huge, cls) == "error"
    for payload in (300, 2**80, "DriverState", None):
        with pytest.raises(ProtocolError, match="payload must be bytes"):
            P.decode(payload, cls)


def test_a_driver_only_rejects_a_hostile_command():
    """The driver's guard catches ProtocolError only: a command nested 3000 deep is rejected
    and counted, never an exception out of the driver's cycle."""
    from cdmp.robot import iiwa14
    from drivers.contract import DriverCore, Measured
    z = np.zeros(7)
    m = Measured(robot_time=0.0, q=np.array(iiwa14.Q_HOME, dtype=float), qd=z.copy(),
                 tau_measured=z.copy(), tau_ext=z.copy(), wrench_tcp=np.zeros(6),
                 tcp_pose=np.array([0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]))
    core = DriverCore(dt=0.001, command_timeout=0.02)
    core.start(m)
    good = msgpack.unpackb(P.encode(_sample(P.JointCommand, np.random.default_rng(2))))
    for value in ((b"", _nested(3000)), (b"\x92", _nested(3000) + b"\xc4\x00")):
        assert not core.offer(_packed(good, "tau_ff", value), 0.001, m)
    assert core.counters.values.get("rejected_bad_payload", 0) + core.counters.values.get(
        "rejected", 0) >= 2

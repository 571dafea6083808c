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

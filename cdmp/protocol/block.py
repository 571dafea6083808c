"""The float64 block of the fixed-layout hot messages (schema version 2).

DriverState, JointCommand and GeneratorTelemetry travel every robot cycle. Their fixed-size
float fields go on the wire as ONE msgpack bin under the key ``"_f64"``: little-endian float64,
first the float scalars, then the fixed-size arrays, each group in field order. ``seq``,
``stamp`` and every other field stay plain msgpack map entries (``seq`` and ``stamp`` so that
raw tools read them without the block), optional and variable-size arrays as
``[shape, bytes]``. The layouts (offsets and sizes in float64 elements)::

    DriverState  (50 float64, 400 bytes)
        0 robot_time [1]   1 gripper [1]   2 q [7]   9 qd [7]   16 tau_measured [7]
        23 tau_ext [7]   30 wrench_tcp [6]   36 tcp_pose [7]   43 q_cmd [7]
    JointCommand  (21 float64, 168 bytes)
        0 q_des [7]   7 stiffness [7]   14 damping_ratio [7]
    GeneratorTelemetry  (20 float64, 160 bytes)
        0 robot_time [1]   1 phase [1]   2 alpha [1]   3 force [1]   4 error [1]
        5 manipulability [1]   6 q_des [7]   13 q [7]

A raw subscriber needs only msgpack and numpy::

    obj = msgpack.unpackb(payload)
    block = np.frombuffer(obj["_f64"], "<f8")
    q = block[2:9]                      # DriverState.q
    # or: {name: block[o:o + n] for name, o, n in block_layout(DriverState)}

Validation is one vector pass over the block against prebuilt bound vectors (an unbounded side
is bounded by the largest float64, so inf fails too; see :meth:`Block.check`); only a block that
fails it is looked at field by field, to name the field.
"""

from __future__ import annotations

import struct
import sys
from typing import Any

import numpy as np

from cdmp.errors import ProtocolError
from cdmp.protocol.checks import check_array, check_scalar, check_shape
from cdmp.protocol.fields import _Spec
from cdmp.protocol.values import ABSENT as _ABSENT

__all__ = ["BLOCK_KEY", "Block", "block_fields", "block_layout"]

BLOCK_KEY = "_f64"
"""Map key of the float64 block on the wire."""
_LE_F64 = np.dtype("<f8")
_BIG = sys.float_info.max


def block_fields(specs: tuple[tuple[str, _Spec], ...]) -> list[tuple[str, _Spec]]:
    """The fields of a message that go in its block, in block order: float scalars but
    ``stamp``, then required arrays of a fixed 1-D shape."""
    scalars = [(n, s) for n, s in specs if s.kind == "float" and n != "stamp"]
    arrays = [(n, s) for n, s in specs if s.kind == "array" and not s.optional
              and s.shape is not None and len(s.shape) == 1 and s.shape[0] is not None]
    return scalars + arrays


def block_layout(message_type: type) -> tuple[tuple[str, int, int], ...]:
    """``(field, offset, size)`` in float64 elements of each field in the block of a
    fixed-layout message type; ``()`` for the free-form types (they have no block)."""
    block = getattr(message_type, "_BLOCK", None)
    return block.layout if block is not None else ()


class Block:
    """The layout, bound vectors, check and refusals of one message type's block."""

    def __init__(self, tag: str, specs: tuple[tuple[str, _Spec], ...]) -> None:
        fields = block_fields(specs)
        self.tag = tag
        self.specs = dict(fields)
        self.scalars = tuple(n for n, s in fields if s.kind == "float")
        arrays, layout, lo, hi, off = [], [], [], [], 0
        for name, spec in fields:
            size = 1 if spec.kind == "float" else spec.shape[0]
            if spec.kind == "array":
                arrays.append((name, off, off + size, spec.shape))
            layout.append((name, off, size))
            lo += [-_BIG if spec.lo is None else spec.lo] * size
            hi += [_BIG if spec.hi is None else spec.hi] * size
            off += size
        self.arrays = tuple(arrays)
        self.layout = tuple(layout)
        self.names = frozenset(self.specs)
        self.size = off
        self.nbytes = 8 * off
        self.lo = np.array(lo, dtype=_LE_F64)
        self.hi = np.array(hi, dtype=_LE_F64)
        self.scalar_struct = struct.Struct(f"<{len(self.scalars)}d")
        self.doc = ", ".join(f"{n}[{s}]" for n, _, s in layout)

    def scalar(self, name: str, v: Any) -> float:
        """A block scalar as a float (the slow path of the encoder: not a plain number)."""
        if v is None:
            raise ProtocolError(f"{self.tag}.{name}: missing value (None)", value=None)
        if isinstance(v, bool | str | bytes) or not isinstance(v, int | float | np.number):
            raise ProtocolError(f"{self.tag}.{name}: expected a number, got {v!r}", value=v)
        return float(v)

    def array(self, name: str, value: Any) -> np.ndarray:
        """``value`` as a little-endian float64 array of the declared shape (the slow path of
        the encoder: lists, other dtypes, wrong shapes)."""
        spec = self.specs[name]
        if value is None:
            raise ProtocolError(f"{self.tag}.{name}: missing value (None)", value=None)
        try:
            a = np.asarray(value, dtype=_LE_F64)
        except (TypeError, ValueError) as e:
            raise ProtocolError(f"{self.tag}.{name}: not an array of numbers ({e})",
                                value=value) from None
        check_shape(self.tag, name, spec, a)
        return a

    def check(self, a: np.ndarray) -> None:
        """Every value finite and in range, in one vector pass; a refusal names the field.

        The pass clamps the block to ``[lo, hi]`` with ``fmax`` / ``fmin`` (which turn a NaN
        into a bound) and compares the bytes: equal bytes prove every value finite and in
        range. Anything else (a NaN, an inf, a value out of range, or a harmless -0.0 against a
        bound of 0.0) goes to :meth:`check_fields`, which decides.
        """
        if np.fmin(np.fmax(a, self.lo), self.hi).tobytes() != a.tobytes():
            self.check_fields(a)

    # ----------------------------------------------------------------------------------------
    def refuse_raw(self, raw: Any) -> None:
        """Raise the error of a block that is absent, not bytes or of the wrong size."""
        where = f"{self.tag}.{BLOCK_KEY}"
        if raw is _ABSENT:
            raise ProtocolError(f"{self.tag}: missing field {BLOCK_KEY!r} (the float64 block: "
                                f"{self.doc})", value=BLOCK_KEY)
        if raw is None:
            raise ProtocolError(f"{where}: missing value (nil); the block holds {self.doc}")
        if not isinstance(raw, bytes):
            raise ProtocolError(
                f"{where}: the float64 block must be bytes, got {type(raw).__name__}",
                value=type(raw).__name__,
            )
        raise ProtocolError(
            f"{where}: {len(raw)} bytes, expected {self.nbytes} ({self.size} little-endian "
            f"float64: {self.doc})",
            value=len(raw),
            allowed=self.nbytes,
        )

    def check_fields(self, a: np.ndarray) -> None:
        """The full check of each field of the block, in layout order: raise the error of the
        first one that is wrong (NaN or inf, out of range)."""
        for name, off, size in self.layout:
            spec = self.specs[name]
            if spec.kind == "float":
                check_scalar(self.tag, name, spec, float(a[off]))
            else:
                check_array(self.tag, name, spec, a[off:off + size])


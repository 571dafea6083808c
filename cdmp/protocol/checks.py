"""Field checks shared by the encoder and the decoder: each refusal names the message and the
field, and carries the offending value and what was allowed."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from cdmp.errors import CdmpError, ProtocolError
from cdmp.protocol.fields import _MAX_MAP_ITEMS, _Spec

_BIG = sys.float_info.max


def check_scalar(cls_name: str, name: str, spec: _Spec, v: float) -> None:
    """Finite and within ``[spec.lo, spec.hi]``."""
    if isinstance(v, float) and not math.isfinite(v):
        raise ProtocolError(f"{cls_name}.{name}: non-finite value {v!r}", value=v)
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: {v!r} out of range [{spec.lo}, {spec.hi}]",
            value=v,
            allowed=(spec.lo, spec.hi),
        )


def check_text(cls_name: str, name: str, spec: _Spec, v: Any) -> None:
    """A str of at most ``spec.max_len`` characters."""
    if not isinstance(v, str):
        raise ProtocolError(f"{cls_name}.{name}: expected str, got {type(v).__name__}", value=v)
    if len(v) > spec.max_len:
        raise ProtocolError(
            f"{cls_name}.{name}: text of {len(v)} chars exceeds {spec.max_len}", value=len(v)
        )


def check_counters(cls_name: str, name: str, v: Any) -> None:
    """A small map of string -> int."""
    if not isinstance(v, Mapping) or len(v) > _MAX_MAP_ITEMS:
        raise ProtocolError(f"{cls_name}.{name}: expected a small map of counters", value=v)
    for k, c in v.items():
        if not isinstance(k, str) or isinstance(c, bool) or not isinstance(c, int | np.integer):
            raise ProtocolError(
                f"{cls_name}.{name}: counter {k!r} must map a string to an int", value=(k, c)
            )


def check_shape(cls_name: str, name: str, spec: _Spec, a: np.ndarray) -> None:
    """``a.shape`` matches ``spec.shape`` (``None`` entries: any size along that axis)."""
    if spec.shape is not None and a.shape != spec.shape and (a.ndim != len(spec.shape) or any(
        s is not None and s != n for s, n in zip(spec.shape, a.shape, strict=True)
    )):
        want = tuple("N" if s is None else s for s in spec.shape)
        raise ProtocolError(
            f"{cls_name}.{name}: shape {a.shape} != expected {want}",
            value=a.shape,
            allowed=want,
        )


def check_array(cls_name: str, name: str, spec: _Spec, a: np.ndarray) -> None:
    """Shape as declared, every value finite and within ``[spec.lo, spec.hi]``."""
    check_shape(cls_name, name, spec, a)
    lo = -_BIG if spec.lo is None else spec.lo
    hi = _BIG if spec.hi is None else spec.hi
    if np.count_nonzero((a >= lo) & (a <= hi)) == a.size:  # one pass; NaN and inf fail it
        return
    if not np.isfinite(a).all():
        raise ProtocolError(f"{cls_name}.{name}: contains NaN or inf", value=a)
    lo_v, hi_v = float(a.min()), float(a.max())
    if (spec.lo is not None and lo_v < spec.lo) or (spec.hi is not None and hi_v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: values [{lo_v:.6g}, {hi_v:.6g}] out of range "
            f"[{spec.lo}, {spec.hi}]",
            value=a,
            allowed=(spec.lo, spec.hi),
        )


START_AHEAD_MAX = 60.0
"""A RUN's ``start_at`` may lie at most this far [s] after the robot time it is asked at: a
start that far off is a mistake (a wall time for a robot time), not a wait."""


def start_at(value: Any, error: type[CdmpError], now: float | None = None) -> float | None:
    """A RUN's ``start_at``, the robot time [s] its motion starts at: ``None`` (at once) or a
    finite number >= 0, and with ``now`` (the robot time [s]) at most
    :data:`START_AHEAD_MAX` after it, returned as a float; anything else raises ``error``
    (the refusing process's own: the supervisor's run request and the generator's RUN both
    check it)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value >= 0.0):
        raise error(f"start_at must be a robot time >= 0 s, got {value!r}", value=value,
                    allowed=">= 0")
    if now is not None and value > now + START_AHEAD_MAX:
        raise error(f"start_at {value:.3f} s is more than {START_AHEAD_MAX} s after the robot "
                    f"time {now:.3f} s", value=value, allowed=(0.0, now + START_AHEAD_MAX))
    return float(value)

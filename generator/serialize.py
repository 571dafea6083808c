"""Primitive <-> plain data (msgpack-ready), with a schema version and strict validation.

The dict holds only ``str``, ``int``, ``float``, ``bytes``, lists and dicts. Arrays are
``{"dtype": "<f8", "shape": [...], "data": <little-endian float64 bytes>}`` (no pickle, ever).
:func:`primitive_fields` rejects anything malformed, incompatible or non-finite with a
:class:`~cdmp.errors.DmpError` whose message starts with the offending field.

The codec knows the fields, not the class: :meth:`Primitive.to_dict
<generator.primitive.Primitive.to_dict>` and ``from_dict`` call it (this module imports
nothing that builds a primitive).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from cdmp.errors import DmpError

from .forcing import Basis
from .layout import ORIENTATION_FORMS, Group, Layout
from .regression import REGRESSORS
from .transformation import FORMS

__all__ = ["SCHEMA", "VERSION", "primitive_to_dict", "primitive_fields"]

SCHEMA = "cdmp.generator.primitive"
VERSION = 1

_SCALARS = ("stiffness", "damping", "alpha", "phase_end", "duration", "dt", "alpha_goal")
_ARRAYS = ("centres", "widths", "weights", "offset", "scale", "start", "goal", "rmse")
_STRINGS = ("form", "orientation", "regressor")
_KEYS = frozenset(("schema", "version", "groups", "n_demos", *_SCALARS, *_ARRAYS, *_STRINGS))


def primitive_to_dict(p) -> dict:
    """Plain data for the :class:`~generator.primitive.Primitive` ``p`` (see the module
    docstring)."""
    return {
        "schema": SCHEMA,
        "version": VERSION,
        "groups": p.layout.to_list(),
        "orientation": p.orientation,
        "form": p.form,
        "regressor": p.regressor,
        "n_demos": int(p.n_demos),
        "stiffness": float(p.stiffness),
        "damping": float(p.damping),
        "alpha": float(p.alpha),
        "phase_end": float(p.phase_end),
        "duration": float(p.duration),
        "dt": float(p.dt),
        "alpha_goal": float(p.alpha_goal),
        "centres": _pack(p.basis.centres),
        "widths": _pack(p.basis.widths),
        "weights": _pack(p.weights),
        "offset": _pack(p.offset),
        "scale": _pack(p.scale),
        "start": _pack(p.start),
        "goal": _pack(p.goal),
        "rmse": _pack(p.rmse),
    }


def primitive_fields(d) -> dict:
    """The keyword arguments of :class:`~generator.primitive.Primitive` that rebuild the
    primitive ``d`` describes; raises :class:`DmpError` naming the first bad field (the
    constructor checks the rest: shapes, norms, ranges)."""
    if not isinstance(d, Mapping):
        raise DmpError(f"primitive dict must be a mapping, got {type(d).__name__}",
                       value=type(d).__name__)
    if d.get("schema") != SCHEMA:
        raise DmpError(f"schema: expected {SCHEMA!r}, got {d.get('schema')!r}",
                       value=d.get("schema"), allowed=SCHEMA)
    version = d.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise DmpError(f"version: must be an int, got {version!r}", value=version)
    if version != VERSION:
        raise DmpError(f"version: {version} is not supported; this build reads {VERSION}",
                       value=version, allowed=VERSION)
    missing = sorted(_KEYS - set(d))
    if missing:
        raise DmpError(f"{missing[0]}: missing field", value=missing, allowed=sorted(_KEYS))
    unknown = sorted(str(k) for k in set(d) - _KEYS)
    if unknown:
        raise DmpError(f"{unknown[0]}: unknown field", value=unknown, allowed=sorted(_KEYS))
    for name, allowed in (("form", FORMS), ("orientation", ORIENTATION_FORMS),
                          ("regressor", REGRESSORS)):
        if not isinstance(d[name], str) or d[name] not in allowed:
            raise DmpError(f"{name}: must be one of {allowed!r}, got {d[name]!r}",
                           value=d[name], allowed=allowed)
    scalars = {name: _number(name, d[name]) for name in _SCALARS}
    n_demos = d["n_demos"]
    if isinstance(n_demos, bool) or not isinstance(n_demos, int) or n_demos < 1:
        raise DmpError(f"n_demos: must be an int >= 1, got {n_demos!r}", value=n_demos)
    arrays = {name: _unpack(name, d[name]) for name in _ARRAYS}
    layout = _layout(d["groups"], d["orientation"])
    try:
        basis = Basis(arrays["centres"], arrays["widths"])
    except DmpError as exc:
        raise DmpError(f"centres/widths: {exc.message}", value=exc.value) from None
    return dict(layout=layout, form=d["form"], basis=basis, regressor=d["regressor"],
                n_demos=n_demos, weights=arrays["weights"], offset=arrays["offset"],
                scale=arrays["scale"], start=arrays["start"], goal=arrays["goal"],
                rmse=arrays["rmse"], **scalars)


def _pack(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "<f8", "shape": [int(n) for n in a.shape], "data": a.tobytes()}


def _unpack(name: str, v) -> np.ndarray:
    if not isinstance(v, Mapping) or set(v) != {"dtype", "shape", "data"}:
        raise DmpError(f"{name}: must be a dict with dtype, shape, data", value=type(v).__name__)
    if v["dtype"] != "<f8":
        raise DmpError(f"{name}: dtype must be '<f8', got {v['dtype']!r}", value=v["dtype"],
                       allowed="<f8")
    shape = v["shape"]
    if not isinstance(shape, (list, tuple)) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise DmpError(f"{name}: shape must be a list of non-negative ints, got {shape!r}",
                       value=shape)
    data = v["data"]
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DmpError(f"{name}: data must be bytes, got {type(data).__name__}",
                       value=type(data).__name__)
    size = math.prod(shape)
    if len(data) != 8 * size:
        raise DmpError(f"{name}: {len(data)} bytes do not hold shape {list(shape)}",
                       value=len(data), allowed=8 * size)
    a = np.frombuffer(bytes(data), dtype="<f8").reshape(shape).astype(float)
    if not np.all(np.isfinite(a)):
        raise DmpError(f"{name}: contains NaN or inf", value=name)
    return a


def _number(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DmpError(f"{name}: must be a finite number, got {v!r}", value=v)
    return float(v)


def _layout(groups, orientation) -> Layout:
    if not isinstance(groups, (list, tuple)) or not groups:
        raise DmpError("groups: must be a non-empty list", value=groups)
    spec = {}
    for i, g in enumerate(groups):
        if not isinstance(g, Mapping) or set(g) != {"name", "size", "kind"}:
            raise DmpError(f"groups[{i}]: must be a dict with name, size, kind", value=g)
        if g["name"] in spec:
            raise DmpError(f"groups[{i}]: repeated name {g['name']!r}", value=g["name"])
        spec[g["name"]] = Group(g["size"], g["kind"])
    try:
        return Layout(spec, orientation=orientation)
    except DmpError as exc:
        raise DmpError(f"groups: {exc.message}", value=exc.value, allowed=exc.allowed) from None

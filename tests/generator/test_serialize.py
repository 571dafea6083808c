"""to_dict / from_dict: plain msgpack-ready data, exact round trip, strict rejection."""

from __future__ import annotations

import copy
import math

import msgpack
import numpy as np
import pytest

from cdmp.errors import DmpError
from generator import Primitive
from generator.serialize import SCHEMA, VERSION

PLAIN = (str, int, float, bytes, type(None))


def _assert_plain(v, path="d"):
    if isinstance(v, dict):
        for k, x in v.items():
            assert isinstance(k, str), path
            _assert_plain(x, f"{path}.{k}")
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _assert_plain(x, f"{path}[{i}]")
    else:
        assert isinstance(v, PLAIN) and not isinstance(v, bool), (path, type(v))


def test_round_trip_through_msgpack(thesis_primitive):
    p = thesis_primitive
    d = p.to_dict()
    _assert_plain(d)
    assert d["schema"] == SCHEMA and d["version"] == VERSION
    q = Primitive.from_dict(msgpack.unpackb(msgpack.packb(d)))
    for name in ("weights", "offset", "scale", "start", "goal", "rmse"):
        np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    assert q.layout == p.layout and q.form == p.form and q.duration == p.duration
    np.testing.assert_array_equal(q.rollout(0.01).y, p.rollout(0.01).y)
    np.testing.assert_array_equal(q.select("joints").weights, p.select("joints").weights)


def test_round_trip_of_other_forms(small_demo):
    from generator import fit

    t, y = small_demo
    p = fit(t, y, form="classic", regressor="lwr", n_kernels=12)
    q = Primitive.from_dict(p.to_dict())
    assert (q.form, q.regressor, q.basis.size) == ("classic", "lwr", 12)
    np.testing.assert_array_equal(q.rollout().y, p.rollout().y)


def _nan_weights(d):
    w = np.frombuffer(d["weights"]["data"], "<f8").copy()
    w[3] = math.nan
    d["weights"]["data"] = w.tobytes()


def _unit_break(d):
    g = np.frombuffer(d["goal"]["data"], "<f8").copy()
    g[10:] *= 2.0
    d["goal"]["data"] = g.tobytes()


CORRUPTIONS = [
    (lambda d: d.pop("weights"), "weights"),
    (lambda d: d.update(extra=1), "extra"),
    (lambda d: d.update(schema="other"), "schema"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(version="1"), "version"),
    (lambda d: d.update(version=True), "version"),
    (lambda d: d.update(stiffness=-1.0), "stiffness"),
    (lambda d: d.update(stiffness="400"), "stiffness"),
    (lambda d: d.update(damping=math.inf), "damping"),
    (lambda d: d.update(duration=0.0), "duration"),
    (lambda d: d.update(form="hoffmann"), "form"),
    (lambda d: d.update(orientation="euler"), "orientation"),
    (lambda d: d.update(regressor=3), "regressor"),
    (lambda d: d.update(n_demos=0), "n_demos"),
    (_nan_weights, "weights"),
    (lambda d: d["weights"].update(data=d["weights"]["data"][:-8]), "weights"),
    (lambda d: d["weights"].update(shape=[50, 12]), "weights"),
    (lambda d: d["weights"].update(dtype=">f8"), "weights"),
    (lambda d: d["offset"].update(data="abc"), "offset"),
    (lambda d: d.update(start=[0.0] * 14), "start"),
    (_unit_break, "goal"),
    (lambda d: d.update(groups=[]), "groups"),
    (lambda d: d["groups"][2].update(kind="euler"), "groups"),
    (lambda d: d["groups"][0].update(size=6), "weights"),
    (lambda d: d["groups"].append(dict(d["groups"][0])), "groups"),
    (lambda d: d["widths"].update(data=(-np.ones(50)).tobytes()), "widths"),
]


@pytest.mark.parametrize("corrupt, field", CORRUPTIONS)
def test_corrupt_dicts_are_rejected_naming_the_field(thesis_primitive, corrupt, field):
    d = copy.deepcopy(thesis_primitive.to_dict())
    corrupt(d)
    with pytest.raises(DmpError) as e:
        Primitive.from_dict(d)
    assert field in str(e.value)


@pytest.mark.parametrize("bad", [None, [], "primitive", 3])
def test_non_dicts_are_rejected(bad):
    with pytest.raises(DmpError):
        Primitive.from_dict(bad)

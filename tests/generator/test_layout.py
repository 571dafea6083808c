"""DOF layout: named groups, DOF names, index maps."""

from __future__ import annotations

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.layout import Group, Layout

THESIS = {"joints": 7, "position": 3, "quaternion": "quaternion"}


def test_thesis_layout():
    lay = Layout(THESIS, n_dofs=14)
    assert lay.names == ("joints", "position", "quaternion")
    assert lay.n_dofs == 14
    assert lay.n_linear == 13  # the quaternion is 3 log coordinates
    assert lay.dof_names[0] == "joints.0" and lay.dof_names[10:] == (
        "quaternion.w", "quaternion.x", "quaternion.y", "quaternion.z")
    q = lay.group("quaternion")
    assert (q.dof, q.lin) == (slice(10, 14), slice(10, 13))
    assert Layout(THESIS, orientation="components").n_linear == 14


def test_group_specs_are_equivalent():
    a = Layout({"p": 3, "q": "quaternion"})
    b = Layout({"p": Group(3), "q": Group(4, "quaternion")})
    c = Layout({"p": (3, "scalar"), "q": (4, "quaternion")})
    assert a == b == c
    assert Layout({"p": np.int64(3)}).n_dofs == 3


def test_default_is_one_scalar_group():
    lay = Layout(None, n_dofs=2)
    assert lay.names == ("dof",) and lay.dof_names == ("dof.0", "dof.1")


def test_dof_index_and_subset():
    lay = Layout(THESIS)
    assert lay.dof_index(["position", "joints.1"]) == [7, 8, 9, 1]
    sub = lay.subset(("position", "quaternion"))
    assert sub.n_dofs == 7 and sub.names == ("position", "quaternion")


@pytest.mark.parametrize("groups, match", [
    ({}, "non-empty"),
    ({"a": 0}, "positive"),
    ({"a": 2.5}, "positive"),
    ({"a": True}, "positive"),
    ({"a": (3, "vector")}, "unknown kind"),
    ({"a": (3, "quaternion")}, "4 columns"),
    ({"a.b": 3}, "without '.'"),
])
def test_bad_groups(groups, match):
    with pytest.raises(DmpError, match=match):
        Layout(groups)


def test_size_mismatch_and_unknown_names_say_what_exists():
    with pytest.raises(DmpError, match="cover 14 columns but the data has 13"):
        Layout(THESIS, n_dofs=13)
    with pytest.raises(DmpError) as e:
        Layout(THESIS).group("gripper")
    assert e.value.allowed == ("joints", "position", "quaternion")
    with pytest.raises(DmpError, match="unknown DOF or group"):
        Layout(THESIS).dof_index(["elbow"])
    with pytest.raises(DmpError, match="orientation"):
        Layout(THESIS, orientation="euler")

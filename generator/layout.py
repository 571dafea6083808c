"""DOF layout of a primitive: named groups of scalar DOFs or unit quaternions.

A demonstration matrix ``Y`` of shape ``(N, D)`` is split column-wise into groups, in order,
for example ``{"joints": 7, "position": 3, "quaternion": "quaternion"}`` for the 14 columns
``q1..q7, x, y, z, qw, qx, qy, qz``. A scalar group of size n is n independent DMPs; a
quaternion group (4 columns, ``w x y z``) is one orientation DMP.

Internally every DMP runs on *linear* coordinates: a scalar DOF is its own coordinate; a
quaternion group is 3 coordinates (``2 log(q * conj(goal))``, see :mod:`generator.orientation`)
in the default ``"log"`` orientation form, or its 4 raw components in the thesis's
``"components"`` form. :class:`Layout` maps between the two.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import NamedTuple

from cdmp.errors import DmpError

__all__ = ["Group", "Layout", "SCALAR", "QUATERNION", "ORIENTATION_FORMS"]

SCALAR = "scalar"
QUATERNION = "quaternion"
KINDS = (SCALAR, QUATERNION)
ORIENTATION_FORMS = ("log", "components")
_QUAT_COMPONENTS = ("w", "x", "y", "z")


class Group(NamedTuple):
    """One named block of columns.

    Attributes:
        size: number of columns (4 for a quaternion group).
        kind: ``"scalar"`` or ``"quaternion"``.
    """

    size: int
    kind: str = SCALAR


class GroupSlices(NamedTuple):
    """Where one group lives: columns ``dof`` of y, coordinates ``lin`` of the linear state."""

    name: str
    kind: str
    dof: slice
    lin: slice


class Layout:
    """Ordered DOF groups of a primitive and their index maps.

    Args:
        groups: mapping name -> size (int, scalar group), ``"quaternion"`` (a 4-column
            quaternion group) or a :class:`Group`. ``None`` with ``n_dofs`` gives one scalar
            group ``"dof"`` of that size.
        n_dofs: total column count to check against (optional).
        orientation: ``"log"`` (unit-quaternion DMP, default) or ``"components"`` (thesis).

    Raises:
        DmpError: empty or malformed groups, sizes not matching ``n_dofs``.
    """

    def __init__(
        self,
        groups: Mapping[str, int | str | Group] | None = None,
        *,
        n_dofs: int | None = None,
        orientation: str = "log",
    ) -> None:
        if orientation not in ORIENTATION_FORMS:
            raise DmpError(f"unknown orientation form {orientation!r}", value=orientation,
                           allowed=ORIENTATION_FORMS)
        if groups is None:
            if n_dofs is None or n_dofs < 1:
                raise DmpError("need groups or a positive DOF count", value=n_dofs)
            groups = {"dof": n_dofs}
        if not isinstance(groups, Mapping) or len(groups) == 0:
            raise DmpError("groups must be a non-empty mapping name -> size", value=groups)
        parsed: list[tuple[str, Group]] = []
        for name, spec in groups.items():
            parsed.append((_check_name(name), _parse_group(name, spec)))
        self.orientation = orientation
        self.groups: tuple[tuple[str, Group], ...] = tuple(parsed)
        slices = []
        dof = lin = 0
        for name, g in parsed:
            n_lin = 3 if (g.kind == QUATERNION and orientation == "log") else g.size
            slices.append(GroupSlices(name, g.kind, slice(dof, dof + g.size),
                                      slice(lin, lin + n_lin)))
            dof += g.size
            lin += n_lin
        self.slices: tuple[GroupSlices, ...] = tuple(slices)
        self.n_dofs = dof
        self.n_linear = lin
        if n_dofs is not None and n_dofs != dof:
            raise DmpError(f"groups cover {dof} columns but the data has {n_dofs}",
                           value=dof, allowed=n_dofs)

    @property
    def names(self) -> tuple[str, ...]:
        """Group names in column order."""
        return tuple(name for name, _ in self.groups)

    @property
    def dof_names(self) -> tuple[str, ...]:
        """One name per column: ``joints.0``..., ``quaternion.w``..."""
        out: list[str] = []
        for name, g in self.groups:
            if g.kind == QUATERNION:
                out.extend(f"{name}.{c}" for c in _QUAT_COMPONENTS)
            else:
                out.extend(f"{name}.{i}" for i in range(g.size))
        return tuple(out)

    @property
    def quaternion_groups(self) -> tuple[GroupSlices, ...]:
        return tuple(s for s in self.slices if s.kind == QUATERNION)

    def group(self, name: str) -> GroupSlices:
        """Slices of one group.

        Raises:
            DmpError: unknown group name (the message lists the known ones).
        """
        for s in self.slices:
            if s.name == name:
                return s
        raise DmpError(f"unknown DOF group {name!r}; groups are {self.names!r}", value=name,
                       allowed=self.names)

    def dof_index(self, names: tuple[str, ...] | list[str]) -> list[int]:
        """Column indices for a list of group names and/or DOF names (order kept, no dups)."""
        dof_names = self.dof_names
        out: list[int] = []
        for n in names:
            if n in self.names:
                idx = list(range(self.group(n).dof.start, self.group(n).dof.stop))
            elif n in dof_names:
                idx = [dof_names.index(n)]
            else:
                raise DmpError(f"unknown DOF or group {n!r}", value=n,
                               allowed=self.names + dof_names)
            out.extend(i for i in idx if i not in out)
        return out

    def subset(self, names: tuple[str, ...]) -> Layout:
        """A layout with only the named groups, in the given order."""
        return Layout({n: self.groups[self.names.index(self.group(n).name)][1] for n in names},
                      orientation=self.orientation)

    def to_list(self) -> list[dict]:
        return [{"name": n, "size": g.size, "kind": g.kind} for n, g in self.groups]

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Layout) and self.groups == other.groups
                and self.orientation == other.orientation)

    def __hash__(self) -> int:
        return hash((self.groups, self.orientation))

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={g.size}" + ("q" if g.kind == QUATERNION else "")
                          for n, g in self.groups)
        return f"Layout({inner}, orientation={self.orientation!r})"


def _check_name(name) -> str:
    if not isinstance(name, str) or not name or "." in name:
        raise DmpError(f"group name must be a non-empty string without '.', got {name!r}",
                       value=name)
    return name


def _parse_group(name: str, spec) -> Group:
    if isinstance(spec, Group):
        kind, size = spec.kind, spec.size
    elif isinstance(spec, str):
        kind, size = spec, 4
    elif isinstance(spec, tuple) and len(spec) == 2:
        size, kind = spec
    else:
        kind, size = SCALAR, spec
    if kind not in KINDS:
        raise DmpError(f"group {name!r}: unknown kind {kind!r}", value=kind, allowed=KINDS)
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 1:
        raise DmpError(f"group {name!r}: size must be a positive int, got {size!r}", value=size)
    if kind == QUATERNION and size != 4:
        raise DmpError(f"group {name!r}: a quaternion group has 4 columns, got {size}",
                       value=size, allowed=4)
    return Group(int(size), kind)

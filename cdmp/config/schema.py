"""The machinery of the cell file: documented, checked keys in frozen dataclass sections.

A key is a dataclass field made with :func:`key` (its documentation, unit and allowed values in
``metadata["key"]``); a section is a frozen dataclass deriving from :class:`Section`, which
checks (and converts) every key on construction, so a section built in code is checked the same
way as one read from a file. Every error is a :class:`~cdmp.errors.ConfigError` whose message
starts with the dotted key.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import inspect
import json
import math
import textwrap
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, NamedTuple

from cdmp.errors import ConfigError

__all__ = ["Spec", "key", "section", "Section", "KeyDoc", "keys_of", "build", "override",
           "dump", "show", "join"]

@dataclass(frozen=True)
class Spec:
    """How one key is checked: the documentation, unit and allowed values of a field."""

    doc: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # the lower bound itself is not allowed
    zero: bool = False  # 0 is allowed besides [lo, hi] (meaning "the process's default")
    choices: tuple | None = None
    lengths: tuple[int, ...] | None = None  # allowed lengths of a list

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(toml_value(c) for c in self.choices)
        if self.lo is None and self.hi is None:
            return ""
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        span = f"{'(' if self.lo_open else '['}{lo}, {hi}]"
        return f"0 or {span}" if self.zero else span


def key(default: Any, doc: str, unit: str = "", **check: Any) -> Any:
    """A documented, checked key (see :class:`Spec`)."""
    return field(default=default, metadata={"key": Spec(doc, unit, **check)})


def section(cls: type) -> Any:
    return field(default_factory=cls)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def show(value: Any) -> str:
    """A value as the message quotes it (TOML spelling; floats short)."""
    if isinstance(value, float) and not isinstance(value, bool):
        return f"{value:g}"
    if isinstance(value, tuple | list):
        return "[" + ", ".join(show(v) for v in value) + "]"
    return toml_value(value) if isinstance(value, bool | str | enum.Enum) else repr(value)


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a float", str: "a string",
            list: "an array", tuple: "an array", dict: "a table"}.get(type(value),
                                                                       type(value).__name__)


def _number(key: str, value: Any, spec: Spec, want: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float) or (
            want is int and not isinstance(value, int)):
        expected = "an integer" if want is int else "a number"
        raise ConfigError(f"{key} = {show(value)} is {_type_name(value)}, expected {expected}"
                          + (f" in {spec.allowed()}" if spec.allowed() else ""),
                          value=value, allowed=spec.allowed())
    value = want(value)
    if not math.isfinite(value):
        raise ConfigError(f"{key} = {value} is not finite", value=value, allowed=spec.allowed())
    if spec.choices is not None:
        if value not in spec.choices:
            raise ConfigError(f"{key} = {show(value)} {spec.unit} not {spec.allowed()}".replace(
                "  ", " "), value=value, allowed=spec.choices)
        return value
    if spec.zero and value == 0:
        return value
    zero = " (or 0)" if spec.zero else ""
    if spec.zero:
        spec = dataclasses.replace(spec, zero=False)
    below = spec.lo is not None and (value <= spec.lo if spec.lo_open else value < spec.lo)
    above = spec.hi is not None and value > spec.hi
    if below or above:
        unit = f" {spec.unit}" if spec.unit else ""
        raise ConfigError(f"{key} = {show(value)}{unit} outside {spec.allowed()}{zero}",
                          value=value,
                          allowed=spec.allowed())
    return value


def _check_value(key: str, value: Any, kind: Any, spec: Spec) -> Any:
    """``value`` as the type ``kind`` of the field, checked against ``spec``."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {show(value)} is {_type_name(value)}, expected "
                              "true or false", value=value, allowed=(True, False))
        return value
    if kind in (int, float):
        return _number(key, value, spec, kind)
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        choices = tuple(m.value for m in kind)
        if not isinstance(value, str) or value not in choices:
            raise ConfigError(f"{key} = {show(value)} is not one of "
                              + ", ".join(map(json.dumps, choices)), value=value,
                              allowed=choices)
        return kind(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {show(value)} is {_type_name(value)}, expected a string",
                              value=value)
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"{key} = {show(value)} is not {spec.allowed()}", value=value,
                              allowed=spec.choices)
        return value
    # tuple[float, ...]
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key} = {show(value)} is {_type_name(value)}, expected an array "
                          "of numbers", value=value)
    if spec.lengths is not None and len(value) not in spec.lengths:
        n = " or ".join(map(str, spec.lengths))
        raise ConfigError(f"{key} has {len(value)} values, expected {n}", value=value,
                          allowed=spec.lengths)
    return tuple(float(_number(f"{key}[{i}]", v, spec, float)) for i, v in enumerate(value))


class Section:
    """Base of every section: checks each key on construction (the file's and the code's)."""

    PATH: ClassVar[str] = ""

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            spec = f.metadata.get("key")
            key = join(self.PATH, f.name)
            value = getattr(self, f.name)
            if spec is None:  # a sub-section
                if not isinstance(value, hints[f.name]):
                    raise ConfigError(f"{key} is {_type_name(value)}, expected a table",
                                      value=value)
                continue
            kind = hints[f.name]
            object.__setattr__(self, f.name, _check_value(key, value, kind, spec))
        self._check()

    def _check(self) -> None:
        """Checks between the keys of the section (none by default)."""


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def dump(section: Any, prefix: str, lines: list[str], comments: bool,
         notes: Mapping[str, str] | None = None) -> None:
    """Append ``section``'s TOML to ``lines``; ``comments``: each key's documentation above
    it, followed by ``notes[dotted key]`` where there is one."""
    subs = []
    for f in fields(section):
        spec = f.metadata.get("key")
        if spec is None:
            subs.append(f)
            continue
        if comments:
            note = (notes or {}).get(join(prefix, f.name))
            lines += _comment(_describe(spec, f.default) + (f" {note}" if note else ""))
        lines.append(f"{f.name} = {toml_value(getattr(section, f.name))}")
    for f in subs:
        key = join(prefix, f.name)
        sub = getattr(section, f.name)
        lines.append("")
        if comments:
            lines += _comment(inspect.getdoc(type(sub)) or "")
        lines.append(f"[{key}]")
        dump(sub, key, lines, comments, notes)


def _describe(spec: Spec, default: Any) -> str:
    unit = f" [{spec.unit}]" if spec.unit and spec.unit != "-" else ""
    allowed = f" Allowed: {spec.allowed()}." if spec.allowed() else ""
    return f"{spec.doc}{unit}.{allowed} Default: {show(default)}."


def _comment(text: str) -> list[str]:
    return [f"# {line}" for line in textwrap.wrap(text, 98)]


class KeyDoc(NamedTuple):
    """One key of the cell file: dotted name, default, unit, documentation, allowed values."""

    key: str
    default: Any
    unit: str
    doc: str
    allowed: str
    type: Any


def keys_of(cls: type, prefix: str = "") -> tuple[KeyDoc, ...]:
    """Every key of the section class ``cls`` and its sub-sections, in file order."""
    out: list[KeyDoc] = []
    hints = _hints(cls)
    default = cls()
    for f in fields(cls):
        name = join(prefix, f.name)
        spec = f.metadata.get("key")
        if spec is None:
            out += keys_of(hints[f.name], name)
        else:
            out.append(KeyDoc(name, getattr(default, f.name), spec.unit, spec.doc,
                              spec.allowed(), hints[f.name]))
    return tuple(out)


def build(cls: type, table: Any, prefix: str = "") -> Any:
    """The section ``cls`` from a parsed TOML table (keys checked by the section).

    Raises:
        ConfigError: an unknown key, a sub-table that is not a table, or a bad value.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix} is {_type_name(table)}, expected a table", value=table)
    hints = _hints(cls)
    known = {f.name: f for f in fields(cls)}
    kwargs = {}
    for name, value in table.items():
        key = join(prefix, name)
        if name not in known:
            raise ConfigError(f"{key}: unknown key; [{prefix or 'top level'}] has "
                              + ", ".join(known), value=name, allowed=tuple(known))
        if "key" in known[name].metadata:
            kwargs[name] = value
        else:
            kwargs[name] = build(hints[name], value, key)
    return cls(**kwargs)


def override(cell: Any, changes: dict[str, Any]) -> Any:
    """A copy of ``cell`` with some keys changed, by dotted name (a launcher's flags over its
    cell file): ``override(cell, {"bus.port": 27800, "driver.sim.lockstep": True})``.

    Raises:
        ConfigError: an unknown key or a value the key does not allow.
    """
    nested: dict[str, dict[str, Any]] = {}
    flat = {}
    names = {f.name for f in fields(cell)}
    for key, value in changes.items():
        if key.partition(".")[0] not in names:
            raise ConfigError(f"{join(cell.PATH, key)}: unknown key", value=key,
                              allowed=tuple(sorted(names)))
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[key] = value
    for head, sub in nested.items():
        flat[head] = override(getattr(cell, head), sub)
    return dataclasses.replace(cell, **flat)

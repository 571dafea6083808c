"""How :meth:`cdmp.apps.cell.Cell.launch` turns its arguments into a cell and its processes'
command lines: the cell keys its short options name (:func:`launch_config`), finite vectors
(:func:`floats`), a process's output sent to a log file (:func:`logged_argv`)."""

from __future__ import annotations

import shlex
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.config import CellConfig, override
from cdmp.errors import ConfigError

__all__ = ["launch_config", "floats", "logged_argv"]


def floats(values: Any, what: str) -> list[float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be finite numbers, got {values!r}", value=values)
    return arr.tolist()


def launch_config(config: CellConfig | None = None, **overrides: Any) -> CellConfig:
    """The cell :meth:`Cell.launch` starts for these arguments (before its port and library)."""
    sim = overrides.get("driver") in (None, "sim")
    given = next((overrides[k] for k in ("lockstep", "driver.sim.lockstep")
                  if overrides.get(k) is not None), None)
    lockstep = sim if given is None else bool(given)
    # the default cell: a lockstep sim runs the generator in the driver's process (cdmp pair)
    changes = {} if config is not None else {
        "driver.sim.lockstep": sim, "driver.sim.pair": sim and lockstep}
    cell = override(config or CellConfig(), {**changes, **_launch_changes(overrides)})
    sim_only = [n for n in ("burndy", "scene") if overrides.get(n) not in (None, False, "")]
    if cell.driver.kind == "fri" and sim_only:
        raise ConfigError(f"{', '.join(sim_only)}: sim options, but driver.kind = \"fri\"",
                          value=sim_only, allowed="driver.kind = \"sim\"")
    return cell


_LAUNCH_KEYS = {"driver": "driver.kind", "lockstep": "driver.sim.lockstep",
                "pair": "driver.sim.pair",
                "scene": "driver.sim.scene", "command_timeout": "driver.command_timeout",
                "rate": "generator.rate", "library": "library.root", "ns": "namespace",
                "port": "bus.port", "zenoh_config": "bus.zenoh_config",
                "ideal_sensing": "sensing.ideal", "sensing_seed": "sensing.seed"}
""":meth:`Cell.launch`'s short names of cell keys."""


def _launch_changes(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """:meth:`Cell.launch`'s keyword overrides as dotted cell keys (``None``: no change)."""
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if value is None:
            continue
        if name == "burndy":
            if value is not False:
                changes["driver.sim.burndy"] = True
                if value is not True:
                    changes["driver.sim.burndy_pose"] = tuple(floats(value, "burndy"))
            continue
        if name not in _LAUNCH_KEYS and "." not in name and name not in {
                f.name for f in fields(CellConfig)}:
            raise ConfigError(f"Cell.launch: unknown option {name!r}", value=name,
                              allowed=("burndy", *_LAUNCH_KEYS, "a dotted cell key"))
        if isinstance(value, Path):
            value = str(value)
        changes[_LAUNCH_KEYS.get(name, name)] = value
    return changes


def logged_argv(argv: tuple[str, ...], logdir: str | Path | None, name: str) -> tuple[str, ...]:
    """``argv`` with its output sent to ``logdir/<name>.log`` (the shell ``exec``s it: the
    process keeps its pid and its exit code)."""
    if logdir is None:
        return argv
    log = Path(logdir) / f"{name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    return ("/bin/sh", "-c", f'exec "$0" "$@" > {shlex.quote(str(log))} 2>&1', *argv)

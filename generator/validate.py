"""Checks on the generator's control requests: each refusal a GeneratorError that names the
offending value and what would have been accepted."""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from cdmp.errors import GeneratorError
from cdmp.protocol import RetreatPolicy, Space, checks

from .contact import ContactParams
from .primitive import Primitive

__all__ = ["select_space", "check_vector", "check_start", "run_options", "RunOptions",
           "MAX_START_OFFSET"]

MAX_START_OFFSET = 0.05
"""How far a RUN's start override may lie from the current setpoint [rad or m]."""


def select_space(primitives: Mapping[str, Primitive], name: str,
                 space: str) -> tuple[Primitive, Space]:
    """The loaded primitive ``name`` restricted to the groups ``space`` runs on."""
    prim = primitives.get(name)
    if prim is None:
        raise GeneratorError(f"unknown primitive {name!r}", value=name,
                             allowed=sorted(primitives))
    names = prim.layout.names
    if space == Space.JOINT:
        if "joints" not in names:
            raise GeneratorError(f"primitive {name!r} has no 'joints' group", value=name,
                                 allowed=list(names))
        return (prim.select("joints") if len(names) > 1 else prim), Space.JOINT
    if space == Space.TASK:
        missing = {"position", "quaternion"} - set(names)
        if missing:
            raise GeneratorError(f"primitive {name!r} lacks {sorted(missing)} for task space",
                                 value=sorted(missing), allowed=list(names))
        return prim.select("position", "quaternion"), Space.TASK
    raise GeneratorError(f"unknown space {space!r}", value=space,
                         allowed=[s.value for s in Space])


def check_vector(v, what: str, n: int) -> np.ndarray:
    """``v`` as a flat float vector of the running space's ``n`` values."""
    v = np.asarray(v, dtype=float).ravel()
    if v.shape[0] != n:
        raise GeneratorError(f"{what} has {v.shape[0]} values, the running space has {n}",
                             value=v.shape[0], allowed=n)
    return v


def check_start(start, start_now: np.ndarray) -> np.ndarray:
    """The RUN's start: ``start_now`` (the current setpoint in the space), or an override
    of the same size within :data:`MAX_START_OFFSET` of it (anything else would jump)."""
    if start is None:
        return start_now
    start = np.asarray(start, float)
    if start.shape != start_now.shape:
        raise GeneratorError(f"start has {start.shape[0]} values, space has "
                             f"{start_now.shape[0]}", value=start.shape[0],
                             allowed=start_now.shape[0])
    jump = float(np.max(np.abs(start - start_now)))
    if jump > MAX_START_OFFSET:
        raise GeneratorError(
            f"start override is more than {MAX_START_OFFSET} away from the current "
            "setpoint: the robot would jump", value=jump, allowed=MAX_START_OFFSET)
    return start


_RUN_OPTIONS = ("retreat", "feedforward", "contact", "start_at")


class RunOptions(NamedTuple):
    """A RUN's options."""

    retreat: RetreatPolicy  # how a collision backs out
    feedforward: bool  # send the commanded motion's model torque (generator.feedforward)
    contact: ContactParams | None  # the direct trigger, release and guard (None: thesis only)
    start_at: float | None = None  # [s, robot time] the motion starts then (None: at once)


def run_options(options: Mapping | None) -> RunOptions:
    """The RUN's ``options``: ``retreat``, one of :class:`RetreatPolicy` (default ``phase``),
    ``feedforward``, a bool (default False), ``contact``, the reaction beside the thesis's
    coupling (:meth:`generator.contact.ContactParams.from_options`: default on, ``False`` =
    the thesis's mechanism alone), and ``start_at``, the robot time [s] the motion starts at
    (the setpoint held until then; default at once: a lockstep run that starts at a set
    robot time after a reset is the same run every time, whatever the wall clock did
    meanwhile).

    Raises:
        GeneratorError: an unknown option, retreat policy, a non-bool ``feedforward``, or a
            ``start_at`` that is no finite number >= 0.
    """
    options = dict(options or {})
    unknown = set(options) - set(_RUN_OPTIONS)
    if unknown:
        raise GeneratorError(f"unknown RUN options {sorted(unknown)}", value=sorted(unknown),
                             allowed=list(_RUN_OPTIONS))
    start_at = checks.start_at(options.get("start_at"), GeneratorError)
    policy = options.get("retreat", RetreatPolicy.PHASE)
    if policy not in tuple(RetreatPolicy):
        raise GeneratorError(f"unknown retreat policy {policy!r}", value=policy,
                             allowed=[p.value for p in RetreatPolicy])
    ff = options.get("feedforward", False)
    if not isinstance(ff, bool):
        raise GeneratorError(f"feedforward must be true or false, got {ff!r}", value=ff,
                             allowed=[True, False])
    return RunOptions(RetreatPolicy(policy), ff, ContactParams.from_options(
        options.get("contact")), start_at)

"""The supervisor's settings: impedances, canonical couplings, thresholds and time-outs.

Everything the supervisor decides with a number is here, in one frozen dataclass
(:class:`SupervisorPolicy`), each field with its unit and default. The module-level names
(``AUTONOMOUS_STIFFNESS``, ``DAMPING``, :func:`autonomous_coupling`) are the defaults'
spellings other modules use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.config import load_cell
from cdmp.errors import ConfigError
from cdmp.protocol import CanonicalMode, Law, Space
from cdmp.robot import iiwa14
from generator.handguide import D_FREE, K_FREE

__all__ = [
    "AUTONOMOUS_STIFFNESS",
    "DAMPING",
    "GUIDANCE_STIFFNESS",
    "SupervisorPolicy",
    "autonomous_coupling",
    "guidance_coupling",
    "primitive_dict",
]

AUTONOMOUS_STIFFNESS = list(iiwa14.AUTONOMOUS_STIFFNESS)
"""Table 5.6 joint stiffness [N m / rad], damping ratio 0.9."""
GUIDANCE_STIFFNESS = list(iiwa14.GUIDANCE_STIFFNESS)
"""Robot guidance joint stiffness [N m / rad]: half the autonomous one."""
DAMPING = list(iiwa14.DAMPING_RATIO)
"""Damping ratio of every joint [-] (Lehr's)."""


def _seven(name: str, value: Any, lo: float, hi: float) -> tuple[float, ...]:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):  # not numbers at all
        v = np.full(1, np.nan)
    if v.shape != (7,) or not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
        raise ConfigError(f"policy {name} must be 7 finite values in [{lo:g}, {hi:g}], "
                              f"got {value!r}", value=value, allowed=f"7 values in [{lo}, {hi}]")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class SupervisorPolicy:
    """The supervisor's numbers (defaults: the thesis's and this system's measured ones).

    Impedance:
        autonomous_stiffness: joint stiffness of autonomous runs and holds [N m / rad].
        guidance_stiffness: joint stiffness of robot guidance [N m / rad].
        hand_stiffness: joint stiffness of hand guidance (nearly free) [N m / rad].
        damping_ratio: damping ratio of autonomous runs, holds, robot guidance [-].
        hand_damping_ratio: damping ratio of hand guidance [-].
    Coupling (3.17 with force gating):
        force_threshold: TCP force that gates the autonomous coupling [N].
        guidance_force_threshold: force that advances robot guidance [N] (request may override).
        crossing_task: position error where the log rate crosses zero, task space [m].
        crossing_joint: joint error where it crosses zero, joint space [rad].
        rate_floor: the log law's ``c`` [-].
        retreat_time: how long a retreat runs [s].
    Tasks:
        gripper_settle: robot time a gripper step waits after the action [s].
        reached_phase: a primitive has reached its goal once its phase is under this [-]
            (and the goal distance under the step's threshold).
        hold_margin: a driver HOLD this long after a step started is the step's [s].
    Health:
        stale_after: the driver state is stale after this silence, real time [s].
        stale_after_lockstep: the same in lockstep [s]: a silent lockstep driver has stopped
            its robot clock, so nothing moves; only a hung driver is a fault (a dead one is
            caught by its liveliness at once). Long, so a loaded machine's stall (2 s was
            reached by a first snapshot under load) is no fault.
    Requests (on the supervisor's clock):
        generator_timeout, library_timeout, gripper_timeout: time-outs [s].
        generator_attempts: tries of a generator request refused for no fresh driver state.
        retry_delay: the wait between those tries [s].
    Learning:
        n_kernels: kernels per DOF when a learn request names none.

    Raises:
        ConfigError: a field out of range (names the field, its value and what is allowed).
    """

    autonomous_stiffness: tuple[float, ...] = tuple(AUTONOMOUS_STIFFNESS)
    guidance_stiffness: tuple[float, ...] = tuple(GUIDANCE_STIFFNESS)
    hand_stiffness: tuple[float, ...] = tuple(float(x) for x in K_FREE)
    damping_ratio: tuple[float, ...] = tuple(DAMPING)
    hand_damping_ratio: tuple[float, ...] = tuple(float(x) for x in D_FREE)
    force_threshold: float = 5.0
    guidance_force_threshold: float = 2.0
    crossing_task: float = 0.02
    crossing_joint: float = 0.05
    rate_floor: float = 0.1
    retreat_time: float = 2.0
    gripper_settle: float = 0.5
    reached_phase: float = 0.1
    hold_margin: float = 0.05
    stale_after: float = 0.3
    stale_after_lockstep: float = 10.0
    generator_timeout: float = 5.0
    library_timeout: float = 10.0
    gripper_timeout: float = 5.0
    generator_attempts: int = 4
    retry_delay: float = 0.2
    n_kernels: int = 50

    def __post_init__(self) -> None:
        for name in ("autonomous_stiffness", "guidance_stiffness", "hand_stiffness"):
            object.__setattr__(self, name, _seven(name, getattr(self, name), 0.0, 5000.0))
        for name in ("damping_ratio", "hand_damping_ratio"):
            object.__setattr__(self, name, _seven(name, getattr(self, name), 0.0, 1.0))
        for name in ("force_threshold", "guidance_force_threshold", "crossing_task",
                     "crossing_joint", "rate_floor", "retreat_time", "gripper_settle",
                     "reached_phase", "hold_margin", "stale_after", "stale_after_lockstep",
                     "generator_timeout", "library_timeout", "gripper_timeout", "retry_delay"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0.0 or (
                v == float("inf")
            ):
                raise ConfigError(f"policy {name} must be a finite number >= 0, got {v!r}",
                                      value=v, allowed=">= 0")
        for name in ("generator_attempts", "n_kernels"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"policy {name} must be an integer >= 1, got {v!r}",
                                      value=v, allowed=">= 1")

    @classmethod
    def from_cell(cls, path: str | Path | None) -> SupervisorPolicy:
        """The policy of a cell file (its gains, thresholds and retreat time; the rest
        default); ``None``: the defaults.

        Raises:
            ConfigError: the file cannot be read or a key is out of range (names the key).
        """
        return cls(**load_cell(path).supervisor_policy())

    # ------------------------------------------------------------------ arrays for requests
    def stiffness(self, which: str = "autonomous") -> np.ndarray:
        """``autonomous``, ``guidance`` or ``hand`` joint stiffness [N m / rad]."""
        return np.array(getattr(self, f"{which}_stiffness"))

    def damping(self, which: str = "autonomous") -> np.ndarray:
        """``hand`` or any other (the common damping ratio) [-]."""
        return np.array(self.hand_damping_ratio if which == "hand" else self.damping_ratio)

    # ------------------------------------------------------------------ couplings
    def autonomous_coupling(self, space: str, *, force_threshold: float | None = None,
                            crossing: float | None = None) -> dict:
        """Canonical coupling for autonomous runs (3.17 with force gating, rules 3.18).

        The log rate crosses zero (collision) at an error of ``crossing``: ``crossing_task``
        [m] of TCP position in task space, ``crossing_joint`` [rad] in joint space, unless
        given; a rate held under 0.1 (an error above 88 % of it) under contact for 0.25 s is
        a collision too (``Coupling.stall_rate``).
        """
        task = space == Space.TASK
        e = crossing if crossing is not None else (
            self.crossing_task if task else self.crossing_joint)
        c = self.rate_floor
        return {
            "law": Law.LOG, "mode": CanonicalMode.AUTONOMOUS, "a": 1.0, "c": c,
            "b": (1.0 - c) / (e * e),
            "dofs": ["position"] if task else ["joints"],
            "force_threshold": self.force_threshold if force_threshold is None
            else force_threshold,
            "retreat_time": self.retreat_time,
        }

    def guidance_coupling(self, space: str, *, force_threshold: float | None = None) -> dict:
        """Robot-guidance coupling (4.2.2): saturate at zero, advance only under force."""
        d = self.autonomous_coupling(space, force_threshold=(
            self.guidance_force_threshold if force_threshold is None else force_threshold))
        d["mode"] = CanonicalMode.GUIDANCE
        return d


def autonomous_coupling(space: str, *, force_threshold: float = 5.0,
                        crossing: float | None = None, retreat_time: float = 2.0) -> dict:
    """:meth:`SupervisorPolicy.autonomous_coupling` with the default policy."""
    return SupervisorPolicy(retreat_time=retreat_time).autonomous_coupling(
        space, force_threshold=force_threshold, crossing=crossing)


def guidance_coupling(space: str, *, force_threshold: float = 2.0) -> dict:
    """:meth:`SupervisorPolicy.guidance_coupling` with the default policy."""
    return SupervisorPolicy().guidance_coupling(space, force_threshold=force_threshold)


def primitive_dict(body: dict) -> dict:
    """The primitive of a library body (the body adds ``meta``: name, source demonstration,
    label, fit report, mean TCP force of the demonstration)."""
    return {k: v for k, v in body.items() if k != "meta"}

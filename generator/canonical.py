"""Canonical system: the phase ``s`` that drives every DOF, and its coupling to the robot.

Plain system (thesis eq. 3.5)::

    tau * ds/dt = -alpha * rho * s,      s(0) = s0 = 1,  rho = 1

``alpha`` [1/s] is chosen per primitive so that ``s`` falls from ``s0`` to ``phase_end`` over the
demonstration (:func:`decay_rate`). The coupling multiplies ``alpha`` by a rate factor ``rho``
computed from the squared Euclidean error ``e2`` between the measured robot state and the
generated one over a chosen set of DOFs:

- ``"error"`` (eq. 3.14, Umlauf 2014): ``rho = 1 / (1 + gamma * e2)``; slows, never stops,
  except that an infinite error freezes the phase (eq. 3.15).
- ``"log"`` (eq. 3.17 with the rules 3.18): ``rho = -a * log10(b * e2 + c)``. With
  ``a = 1, c = 0.1`` the error-free rate is exactly the demonstration's (``rho(0) = 1``, the
  thesis's "maximum decay rate 1.0"); ``rho`` crosses zero at ``e2 = (1 - c) / b`` (9 for the
  thesis's ``b = 0.1``) and is floored at ``rate_min``. The logarithm is base 10: that is what
  makes the thesis's numbers (max 1.0, zero at 9) come out.

How the factor is used depends on ``mode`` (thesis 4.2.2 and 4.2.3):

- ``"autonomous"``: the factor applies only while the contact force exceeds
  ``force_threshold`` (otherwise ``rho = 1``: the impedance controller's normal tracking
  error must not slow the motion). A zero crossing is a *collision*: the rate is latched
  negative, the phase runs backwards (retreat) and the runner stops after ``retreat_time``
  or when the phase is back at ``s0``. So is a factor held below ``stall_rate`` under contact
  for ``stall_time``: blocked by an obstacle met slowly, the phase would otherwise creep
  towards the crossing for good.
- ``"guidance"`` (robot-guidance): the phase only advances while a force above the threshold
  is felt, and the factor is saturated at 0: a large deviation pauses, it never reverses.
  Departure from the thesis, which puts 3.14/3.17 on the phase only: here the factor scales
  the time of the *whole* DMP, ``tau_eff = tau / rho`` in the canonical system (3.5) and the
  transformation system (3.9) alike, the one ``tau`` that gives a DMP its temporal scaling
  (Ijspeert et al. 2013), driven online by the coupling. With the phase alone frozen the
  transformation system goes on converging to the frozen phase's attractor and the command
  coasts (37.5 mm after letting go at 0.375 m/s with K 400, D 40; 430 mm in 2 s with Table
  5.4's K 50, D 80); now it stops where it is. So that the command's velocity and
  acceleration stay continuous, the force gate opens and closes over ``gate_time`` (a
  smoothstep) and the saturation at 0 is rounded (C1) below :data:`SOFT_ZERO`
  (:class:`GuidanceRate`); the error ahead along the path is not a deviation
  (:mod:`generator.tracking`).

The state machine that applies these rules is :class:`generator.runner.Runner`; this module
holds the configuration and the pure rate laws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cdmp.errors import DmpError
from cdmp.protocol import CanonicalMode, Law

__all__ = ["Coupling", "GuidanceRate", "decay_rate", "phase", "soft_zero", "LAWS", "MODES",
           "SOFT_ZERO"]

SOFT_ZERO = 0.05
"""Below this guidance rate factor the saturation at 0 is rounded (see :func:`soft_zero`)."""

LAWS = tuple(Law)
"""The coupling laws, :class:`~cdmp.protocol.Law` (equal to ``"plain"``, ``"error"``,
``"log"``)."""
MODES = tuple(CanonicalMode)
"""The canonical modes, :class:`~cdmp.protocol.CanonicalMode` (``"autonomous"``,
``"guidance"``)."""


def decay_rate(duration: float, phase_end: float, phase_start: float = 1.0) -> float:
    """Decay rate alpha [1/s] so that the plain phase goes ``phase_start -> phase_end``
    in ``duration`` seconds at ``tau = 1``."""
    if not (duration > 0.0 and math.isfinite(duration)):
        raise DmpError(f"duration must be > 0 s, got {duration!r}", value=duration)
    if not (0.0 < phase_end < phase_start):
        raise DmpError(f"phase_end must be in (0, {phase_start}), got {phase_end!r}",
                       value=phase_end, allowed=(0.0, phase_start))
    return math.log(phase_start / phase_end) / duration


def phase(t, alpha: float, *, tau: float = 1.0, phase_start: float = 1.0):
    """Closed-form plain phase ``s0 * exp(-alpha * t / tau)`` at time(s) ``t`` [s]."""
    return phase_start * np.exp(-alpha * np.asarray(t, dtype=float) / tau)


def soft_zero(rho: float, eps: float = SOFT_ZERO) -> float:
    """``max(rho, 0)`` rounded to C1 on ``[0, eps]``: ``rho`` above ``eps``, 0 below 0, and the
    cubic ``rho^2 (2 eps - rho) / eps^2`` between (value and slope match at both ends).

    The guidance factor scales the command's velocity (``dy/dt = rho z / tau``); a kink where
    it saturates would step the command's acceleration by ``drho/dt z / tau``."""
    if rho >= eps:
        return rho
    if rho <= 0.0:
        return 0.0
    return rho * rho * (2.0 * eps - rho) / (eps * eps)


@dataclass(frozen=True)
class Coupling:
    """Configuration of the canonical coupling (see the module docstring).

    Attributes:
        law: ``"plain"`` (3.5, no coupling), ``"error"`` (3.14) or ``"log"`` (3.17).
        dofs: group names and/or DOF names (``"position"``, ``"joints.3"``) whose error enters
            ``e2``; empty means every DOF. A quaternion group contributes
            ``2 - 2 |<q_measured, q>|`` (sign-invariant, ~ angle^2 / 4 for small angles).
        gamma: error gain of 3.14 [1/unit^2].
        a, b, c: parameters of 3.17, rules 3.18: ``0 < a <= 1``, ``b > 0`` [1/unit^2],
            ``0 < c < 1`` (about 0.1).
        force_threshold: contact force [N] above which the factor applies (autonomous) or
            the phase may advance (guidance); ``None`` = no force gating.
        mode: ``"autonomous"`` (latch and retreat on a zero crossing) or ``"guidance"``
            (saturate at zero: pause, never reverse).
        retreat_time: time [s] spent retreating before the runner stops; ``None`` = retreat
            until the phase is back at its start.
        retreat_min: smallest |rate factor| while retreating, so a retreat never stalls at
            the crossing (the thesis's latched value starts there at 0).
        rate_min: floor of the factor (the thesis's -1.0: retreat at most at the
            demonstration's speed).
        stall_rate, stall_time: autonomous log law only: a factor that stays below
            ``stall_rate`` under contact for ``stall_time`` [s] is a collision too. Met
            slowly, a rigid obstacle makes the phase creep towards the zero crossing without
            ever reaching it (the error grows only as fast as the slowed phase advances), and
            the arm would press on it for good; ``None`` = only the zero crossing counts.
        gate_time: guidance mode: the force gate opens and closes over this time [s] (a
            smoothstep of the DMP's time rate), so letting go brakes the command within
            about ``speed * gate_time / 2`` and pushing again starts it without a velocity
            or acceleration step; 0 = a step (the velocity then steps too).
    """

    law: Law = Law.PLAIN
    dofs: tuple[str, ...] = field(default=())
    gamma: float = 1.0
    a: float = 1.0
    b: float = 0.1
    c: float = 0.1
    force_threshold: float | None = None
    mode: CanonicalMode = CanonicalMode.AUTONOMOUS
    retreat_time: float | None = 1.0
    retreat_min: float = 0.2
    rate_min: float = -1.0
    stall_rate: float = 0.1  # with a = 1, c = 0.1: an error above 88 % of the crossing
    stall_time: float | None = 0.25
    gate_time: float = 0.1

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise DmpError(f"unknown coupling law {self.law!r}", value=self.law,
                           allowed=tuple(v.value for v in LAWS))
        if self.mode not in MODES:
            raise DmpError(f"unknown coupling mode {self.mode!r}", value=self.mode,
                           allowed=tuple(v.value for v in MODES))
        object.__setattr__(self, "law", Law(self.law))  # the enum, whatever was given
        object.__setattr__(self, "mode", CanonicalMode(self.mode))
        dofs = (self.dofs,) if isinstance(self.dofs, str) else tuple(self.dofs)
        if not all(isinstance(d, str) for d in dofs):
            raise DmpError(f"coupling dofs must be names, got {self.dofs!r}", value=self.dofs)
        object.__setattr__(self, "dofs", dofs)
        _positive("gamma", self.gamma, allow_zero=True)
        if not (0.0 < self.a <= 1.0):
            raise DmpError(f"coupling a must be in (0, 1] (rule 3.18), got {self.a!r}",
                           value=self.a, allowed=(0.0, 1.0))
        _positive("b", self.b)
        if not (0.0 < self.c < 1.0):
            raise DmpError(f"coupling c must be in (0, 1) (rule 3.18: about 0.1), got "
                           f"{self.c!r}", value=self.c, allowed=(0.0, 1.0))
        if self.force_threshold is not None:
            _positive("force_threshold", self.force_threshold, allow_zero=True)
        if self.retreat_time is not None:
            _positive("retreat_time", self.retreat_time)
        if not (0.0 <= self.retreat_min <= 1.0):
            raise DmpError(f"retreat_min must be in [0, 1], got {self.retreat_min!r}",
                           value=self.retreat_min, allowed=(0.0, 1.0))
        if not (0.0 <= self.stall_rate < 1.0):
            raise DmpError(f"stall_rate must be in [0, 1), got {self.stall_rate!r}",
                           value=self.stall_rate, allowed=(0.0, 1.0))
        if self.stall_time is not None:
            _positive("stall_time", self.stall_time)
        _positive("gate_time", self.gate_time, allow_zero=True)
        if not (-1e6 < self.rate_min < 0.0):
            raise DmpError(f"rate_min must be negative, got {self.rate_min!r}",
                           value=self.rate_min)

    @classmethod
    def plain(cls) -> Coupling:
        """No coupling: the phase follows eq. 3.5 whatever the robot does."""
        return cls()

    @classmethod
    def autonomous(cls, *, dofs=(), force_threshold: float | None = 5.0, **kw) -> Coupling:
        """Thesis autonomous mode: log law, force gated, collision -> retreat -> stop."""
        return cls(law=Law.LOG, dofs=dofs, force_threshold=force_threshold,
                   mode=CanonicalMode.AUTONOMOUS, **kw)

    @classmethod
    def guidance(cls, *, dofs=(), force_threshold: float | None = 2.0, **kw) -> Coupling:
        """Thesis robot-guidance mode: log law saturated at 0, moves only while pushed."""
        return cls(law=Law.LOG, dofs=dofs, force_threshold=force_threshold,
                   mode=CanonicalMode.GUIDANCE, **kw)

    @property
    def nominal_rate(self) -> float:
        """The rate factor at zero error (1.0 for the plain and error laws)."""
        return -self.a * math.log10(self.c) if self.law is Law.LOG else 1.0

    @property
    def crossing_error(self) -> float:
        """Error norm at which the log law crosses zero (``inf`` for the other laws)."""
        if self.law is not Law.LOG:
            return math.inf
        return math.sqrt((1.0 - self.c) / self.b)

    def rate(self, e2: float) -> float:
        """Rate factor ``rho`` for a squared error ``e2`` (before gating and latching).

        A NaN error (a broken measurement) counts as an infinite error: it freezes (error
        law) or collides (log law); it never speeds the motion up.
        """
        law = self.law
        if law is Law.PLAIN:
            return 1.0
        if e2 != e2:  # NaN
            e2 = math.inf
        if law is Law.ERROR:
            return 1.0 / (1.0 + self.gamma * e2) if e2 < math.inf else 0.0
        if e2 == math.inf:
            return self.rate_min
        return max(-self.a * math.log10(self.b * e2 + self.c), self.rate_min)


class GuidanceRate:
    """The guidance mode's rate factor as a time rate of the whole DMP, stepped once a tick.

    ``rate = smoothstep(u) * soft_zero(rho)``: ``u`` ramps linearly to 1 while pushed and to 0
    when let go, over ``gate_time`` [s]; ``rho`` is the coupling law's factor (3.17). Both
    parts are C1 in time, so ``dy/dt = rate z / tau`` is continuous and so is
    ``d2y/dt2 = rate^2 (tau dz/dt) / tau^2 + rate_dot z / tau``. ``rate`` reaches exactly 0
    ``gate_time`` after letting go (or when the error reaches the log law's crossing): from
    then on nothing moves. Without a push the rate never rises.

    Args:
        gate_time: the gate's ramp [s] (0 = a step).
        pushed: whether the gate starts open (no force threshold: always open).
        rho: the factor before the first step (for ``rate_dot``).
    """

    __slots__ = ("_time", "_u", "_rho", "rate", "rate_dot")

    def __init__(self, gate_time: float, *, pushed: bool = False, rho: float = 1.0) -> None:
        self._time = gate_time
        self._u = 1.0 if pushed else 0.0
        self._rho = soft_zero(rho)
        self.rate = self._u * self._rho
        self.rate_dot = 0.0

    @classmethod
    def of(cls, coupling: Coupling) -> GuidanceRate | None:
        """The time rate of a guidance ``coupling`` (None for other modes and the plain law)."""
        if coupling.mode is not CanonicalMode.GUIDANCE or coupling.law is Law.PLAIN:
            return None
        return cls(coupling.gate_time, pushed=coupling.force_threshold is None,
                   rho=coupling.nominal_rate)

    def step(self, dt: float, pushed: bool, rho: float) -> float:
        """Advance by ``dt`` [s] with the gate ``pushed`` and the law's factor ``rho``;
        returns ``rate`` (``rate_dot`` [1/s] is its time derivative)."""
        u, t = self._u, self._time
        if t == 0.0:
            u = 1.0 if pushed else 0.0
        elif pushed:
            u = 1.0 if u + dt / t > 1.0 - 1e-9 else u + dt / t
        else:
            u = 0.0 if u - dt / t < 1e-9 else u - dt / t
        self._u = u
        gate = u * u * (3.0 - 2.0 * u)
        gate_dot = 0.0 if (u <= 0.0 or u >= 1.0 or t == 0.0) else \
            6.0 * u * (1.0 - u) * (1.0 if pushed else -1.0) / t
        r = soft_zero(rho)
        rate = gate * r
        if not pushed and rate > self.rate:
            # let go: the DMP only slows down, even if the error vanishes at the same time
            # (the gate is set back to the rate held, so a new push ramps up from there)
            rate = self.rate
            self._u = 0.5 - math.sin(math.asin(1.0 - 2.0 * rate / r) / 3.0)
            self.rate_dot = 0.0
        else:
            self.rate_dot = gate_dot * r + gate * (r - self._rho) / dt
        self._rho = r
        self.rate = rate
        return rate


def _positive(name: str, value, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (
        value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        raise DmpError(f"coupling {name} must be {'>=' if allow_zero else '>'} 0, "
                       f"got {value!r}", value=value)

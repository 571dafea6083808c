"""A learned primitive: its parameters, open-loop rollout and the factory for online runners.

A :class:`Primitive` is immutable. It holds the DOF layout (named groups), the transformation
parameters (form, K, D), the canonical decay rate, the kernel basis, the weights (in the
normalised units of eq. 4.1, with the per-coordinate offset and scale), the demonstrated start
and goal, and the per-DOF reproduction RMSE measured when it was fitted.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np

from cdmp.errors import DmpError

from .canonical import Coupling
from .forcing import Basis
from .layout import QUATERNION, Group, Layout
from .orientation import quat_conjugate, quat_exp, quat_log, quat_multiply
from .runner import Runner
from .serialize import primitive_fields, primitive_to_dict
from .transformation import SAFE_FRACTION, check_form, euler_step_limit, lti_euler

_RMSE_LOCK = threading.Lock()  # a deferred reproduction error is computed once

__all__ = ["Primitive", "Rollout"]


class Rollout(NamedTuple):
    """An open-loop rollout sampled every ``dt``.

    Attributes:
        t: times [s], ``(N,)``, starting at 0.
        y: positions in the primitive's layout, ``(N, D)``.
        yd: time derivatives of ``y`` [unit/s] (quaternion groups: ``dq/dt``).
        ydd: second derivatives [unit/s^2] (quaternion groups: finite differences of ``yd``).
        phase: the canonical phase ``s``, ``(N,)``.
    """

    t: np.ndarray
    y: np.ndarray
    yd: np.ndarray
    ydd: np.ndarray
    phase: np.ndarray


class Primitive:
    """A learned DMP over named DOF groups. Build it with :func:`generator.fit`.

    All array arguments are copied and made read-only. Units: times [s], rates [1/s]; the DOF
    values keep the demonstration's units (rad, m, unit quaternions).
    """

    def __init__(
        self,
        *,
        layout: Layout,
        form: str,
        stiffness: float,
        damping: float,
        alpha: float,
        phase_end: float,
        duration: float,
        dt: float,
        alpha_goal: float,
        basis: Basis,
        weights,
        offset,
        scale,
        start,
        goal,
        rmse,
        regressor: str = "ridge",
        n_demos: int = 1,
    ) -> None:
        self._layout = layout
        self._form = check_form(form)
        self._k = _pos("stiffness", stiffness)
        self._d = _pos("damping", damping, zero=True)
        self._alpha = _pos("alpha", alpha)
        self._phase_end = float(phase_end)
        self._duration = _pos("duration", duration)
        self._dt = _pos("dt", dt)
        self._alpha_goal = _pos("alpha_goal", alpha_goal)
        self._basis = basis
        f = layout.n_linear
        d = layout.n_dofs
        self._weights = _frozen("weights", weights, (basis.size, f))
        self._offset = _frozen("offset", offset, (f,))
        self._scale = _frozen("scale", scale, (f,))
        self._start = _frozen("start", start, (d,))
        self._goal = _frozen("goal", goal, (d,))
        self._rmse = _frozen("rmse", np.zeros(d) if rmse is None else rmse, (d,))
        self._regressor = str(regressor)
        self._n_demos = int(n_demos)
        if np.any(self._scale <= 0.0):
            raise DmpError("scale must be > 0", value=float(np.min(self._scale)))
        for s in layout.quaternion_groups:
            for name, q in (("start", self._start), ("goal", self._goal)):
                n = float(np.linalg.norm(q[s.dof]))
                if abs(n - 1.0) > 1e-6:
                    raise DmpError(f"{name} of quaternion group {s.name!r} has norm {n:.6g}, "
                                   "not 1", value=n, allowed=1.0)

    @classmethod
    def _trusted(cls, *, layout: Layout, form: str, stiffness: float, damping: float,
                 alpha: float, phase_end: float, duration: float, dt: float,
                 alpha_goal: float, basis: Basis, weights: np.ndarray, offset: np.ndarray,
                 scale: np.ndarray, start: np.ndarray, goal: np.ndarray, regressor: str,
                 n_demos: int) -> Primitive:
        """A primitive from values :mod:`generator.learning` has already validated (internal).

        The arrays must be fresh float arrays of the right shapes owned by nobody else; they are
        made read-only, not copied. The RMSE follows with :meth:`_store_rmse`.
        """
        self = cls.__new__(cls)
        self._layout = layout
        self._form = form
        self._k = stiffness
        self._d = damping
        self._alpha = alpha
        self._phase_end = phase_end
        self._duration = duration
        self._dt = dt
        self._alpha_goal = _pos("alpha_goal", alpha_goal)
        self._basis = basis
        if not math.isfinite(float(np.add.reduce(weights, axis=None))):
            raise DmpError("weights contain NaN or inf", value="weights")
        for name, a in (("_weights", weights), ("_offset", offset), ("_scale", scale),
                        ("_start", start), ("_goal", goal)):
            a.setflags(write=False)
            setattr(self, name, a)
        self._rmse = None
        self._rmse_of = None
        self._regressor = regressor
        self._n_demos = n_demos
        return self

    def _store_rmse(self, rmse: np.ndarray) -> None:
        """Attach the fit's reproduction error (by :mod:`generator.learning`): a fresh
        ``(n_dofs,)`` float array owned by nobody else, made read-only, not copied."""
        if rmse.shape != (self.n_dofs,) or not math.isfinite(float(np.add.reduce(rmse))):
            rmse = _frozen("rmse", rmse, (self.n_dofs,))  # says what is wrong
        rmse.setflags(write=False)
        self._rmse = rmse

    def _defer_rmse(self, compute) -> None:
        """Attach the fit's reproduction error as ``compute(self)``, called when :attr:`rmse` is
        first read (used once, by :mod:`generator.learning`: the rollout against the
        demonstrations is a third of a fit, and a caller that never reads it, e.g. a
        re-fit with other parameters, does not pay for it)."""
        self._rmse_of = compute

    # ------------------------------------------------------------------ read-only data
    @property
    def layout(self) -> Layout:
        return self._layout

    @property
    def groups(self) -> dict[str, Group]:
        """Group name -> :class:`Group`, in column order."""
        return dict(self._layout.groups)

    @property
    def dof_names(self) -> tuple[str, ...]:
        return self._layout.dof_names

    @property
    def n_dofs(self) -> int:
        return self._layout.n_dofs

    @property
    def form(self) -> str:
        """``"modified"`` (3.9, default) or ``"classic"`` (3.1)."""
        return self._form

    @property
    def orientation(self) -> str:
        """How quaternion groups are encoded: ``"log"`` or ``"components"``."""
        return self._layout.orientation

    @property
    def stiffness(self) -> float:
        """K of the transformation system."""
        return self._k

    @property
    def damping(self) -> float:
        """D of the transformation system."""
        return self._d

    @property
    def alpha(self) -> float:
        """Nominal canonical decay rate [1/s] (phase 1 -> ``phase_end`` over ``duration``)."""
        return self._alpha

    @property
    def phase_end(self) -> float:
        return self._phase_end

    @property
    def duration(self) -> float:
        """Duration of the (mean) demonstration [s], the motion's length at ``tau = 1``."""
        return self._duration

    @property
    def dt(self) -> float:
        """Sample period of the demonstration [s]; the default rollout step."""
        return self._dt

    @property
    def alpha_goal(self) -> float:
        """Rate of the goal dynamics (3.19) [1/s] used by runners for online goal changes."""
        return self._alpha_goal

    @property
    def basis(self) -> Basis:
        return self._basis

    @property
    def weights(self) -> np.ndarray:
        """Forcing weights ``(M, F)`` in normalised units (multiply by ``scale``)."""
        return self._weights

    @property
    def offset(self) -> np.ndarray:
        """Mean of each linear coordinate in the demonstration (eq. 4.1)."""
        return self._offset

    @property
    def scale(self) -> np.ndarray:
        """Range (max - min) of each linear coordinate (eq. 4.1)."""
        return self._scale

    @property
    def start(self) -> np.ndarray:
        return self._start

    @property
    def goal(self) -> np.ndarray:
        return self._goal

    @property
    def rmse(self) -> np.ndarray:
        """Per-DOF RMSE of the Euler rollout against the demonstration(s), ``(D,)`` (of a
        fresh fit: computed when first read, then kept)."""
        if self._rmse is None:
            with _RMSE_LOCK:  # two readers at once: one computes, the other waits for it
                if self._rmse is None:
                    self._store_rmse(self._rmse_of(self))
                    self._rmse_of = None  # what it kept (the demonstrations) is let go
        return self._rmse

    @property
    def regressor(self) -> str:
        return self._regressor

    @property
    def n_demos(self) -> int:
        return self._n_demos

    def __repr__(self) -> str:
        return (f"Primitive({self._layout!r}, form={self._form!r}, K={self._k:g}, "
                f"D={self._d:g}, kernels={self._basis.size}, duration={self._duration:g} s)")

    # ------------------------------------------------------------------ derived primitives
    def select(self, *group_names: str) -> Primitive:
        """A primitive over only the named groups (same phase, same kernels).

        Raises:
            DmpError: no names, an unknown name (the message lists the groups) or a repeat.
        """
        if not group_names:
            raise DmpError("select needs at least one group name", allowed=self._layout.names)
        if len(set(group_names)) != len(group_names):
            raise DmpError(f"repeated group in {group_names!r}", value=group_names)
        sl = [self._layout.group(n) for n in group_names]
        lin = np.concatenate([np.arange(s.lin.start, s.lin.stop) for s in sl])
        dof = np.concatenate([np.arange(s.dof.start, s.dof.stop) for s in sl])
        return Primitive(
            layout=self._layout.subset(tuple(group_names)), form=self._form,
            stiffness=self._k, damping=self._d, alpha=self._alpha,
            phase_end=self._phase_end, duration=self._duration, dt=self._dt,
            alpha_goal=self._alpha_goal, basis=self._basis,
            weights=self._weights[:, lin], offset=self._offset[lin], scale=self._scale[lin],
            start=self._start[dof], goal=self._goal[dof], rmse=self.rmse[dof],
            regressor=self._regressor, n_demos=self._n_demos)

    # ------------------------------------------------------------------ execution
    def rollout(self, dt: float | None = None, *, start=None, goal=None, tau: float = 1.0,
                duration: float | None = None) -> Rollout:
        """Open-loop rollout (no coupling), forward Euler (4.8) at step ``dt``.

        Args:
            dt: step [s]; default the demonstration's sample period.
            start: start in the layout (default the demonstrated start).
            goal: goal in the layout (default the demonstrated goal).
            tau: temporal scale (2 = twice as slow).
            duration: length [s]; default ``duration * tau``.

        Identical (to rounding) to stepping a :meth:`runner` with the same arguments and no
        coupling, but computed without a Python loop; like the runner, a ``dt`` beyond a
        quarter of Euler's stability limit is integrated in equal sub-steps.
        """
        dt = self._dt if dt is None else _pos("dt", dt)
        tau = _pos("tau", tau)
        duration = self._duration * tau if duration is None else _pos("duration", duration)
        n = int(round(duration / dt)) + 1
        x0, g, _, q_goal = self._linear_targets(start, goal)
        t = dt * np.arange(n)
        # like the runner, split a step beyond forward Euler's safe range
        sub = max(1, math.ceil(dt / tau / (SAFE_FRACTION * euler_step_limit(self._k, self._d))
                               - 1e-9))
        s = np.exp(-self._alpha * (dt / sub) * np.arange((n - 1) * sub + 1) / tau)
        x, v, acc = self._simulate(s, x0, g, dt / sub / tau, design=None)
        if sub > 1:
            x, v, acc, s = x[::sub], v[::sub], acc[::sub], s[::sub]
        y, yd, ydd = self._to_layout(x, v / tau, acc / (tau * tau), q_goal, dt)
        return Rollout(t, y, yd, ydd, s)

    def runner(self, *, start=None, goal=None, tau: float = 1.0,
               coupling: Coupling | None = None, **options) -> Runner:
        """An online :class:`~generator.runner.Runner` (see there for ``options``)."""
        return Runner(self, start=start, goal=goal, tau=tau, coupling=coupling, **options)

    def to_dict(self) -> dict:
        """Plain msgpack-ready data (see :mod:`generator.serialize`)."""
        return primitive_to_dict(self)

    @classmethod
    def from_dict(cls, d) -> Primitive:
        """Inverse of :meth:`to_dict`; raises :class:`DmpError` naming the bad field."""
        fields = primitive_fields(d)
        try:
            return cls(**fields)
        except DmpError as exc:  # the field's own message, without the constructor's frame
            raise DmpError(exc.message, value=exc.value, allowed=exc.allowed) from None

    # ------------------------------------------------------------------ internals (shared)
    def _check_layout_vector(self, name: str, value) -> np.ndarray:
        """Validate a vector in the primitive's layout (finite, right size, unit quaternions)."""
        v = np.array(value, dtype=float).reshape(-1)
        if v.shape != (self.n_dofs,):
            raise DmpError(f"{name} must have {self.n_dofs} values {self.dof_names!r}, got "
                           f"{v.size}", value=v.size, allowed=self.n_dofs)
        if not np.all(np.isfinite(v)):
            raise DmpError(f"{name} contains NaN or inf", value=name)
        for s in self._layout.quaternion_groups:
            n = float(np.linalg.norm(v[s.dof]))
            if n < 1e-9:
                raise DmpError(f"{name}: quaternion group {s.name!r} has zero norm", value=n)
            v[s.dof] /= n
        return v

    def _linear_targets(self, start=None, goal=None):
        """Start and goal in linear coordinates, plus both in the layout.

        Returns:
            ``(x0, g, start_layout, goal_layout)``; ``x0`` and ``g`` have ``F`` entries. A
            quaternion start or goal is sign-aligned with the demonstrated one (``q`` and ``-q``
            are the same pose).
        """
        st = self._start.copy() if start is None else self._check_layout_vector("start", start)
        gl = self._goal.copy() if goal is None else self._check_layout_vector("goal", goal)
        x0 = np.empty(self._layout.n_linear)
        g = np.empty(self._layout.n_linear)
        for s in self._layout.slices:
            if s.kind == QUATERNION:
                for vec, ref in ((st, self._start), (gl, self._goal)):
                    if float(np.dot(vec[s.dof], ref[s.dof])) < 0.0:
                        vec[s.dof] *= -1.0
                if self.orientation == "log":
                    x0[s.lin] = 2.0 * quat_log(quat_multiply(st[s.dof], quat_conjugate(gl[s.dof])))
                    g[s.lin] = 0.0
                    continue
            x0[s.lin] = st[s.dof]
            g[s.lin] = gl[s.dof]
        return x0, g, st, gl

    def _forcing_input(self, s, design, x0, g) -> np.ndarray:
        """The state-independent part of ``tau dv/dt`` at phases ``s``: ``(F, N)``."""
        phi = self._basis.design(s) if design is None else design
        f_t = self._forcing_weights().T @ phi.T  # (F, N)
        if self._form == "modified":
            f_t -= (self._k * (g - x0))[:, None] * s
        else:
            f_t *= (g - x0)[:, None]
        return f_t

    def _forcing_weights(self) -> np.ndarray:
        """Weights ``(M, F)`` in the units of ``tau dv/dt``: ``K * scale * w`` for the modified
        form (its ``f`` is in normalised position units), ``w`` for the classic form (its
        ``f`` is dimensionless and multiplied by ``g - x0``)."""
        if self._form == "modified":
            return self._weights * (self._k * self._scale)
        return self._weights.copy()

    def _simulate(self, s, x0, g, c, design, velocity=True):
        u_t = self._forcing_input(s, design, x0, g)
        xi, v = lti_euler(x0 - g, u_t, c, self._k, self._d, velocity=velocity)
        x = xi.T + g
        if not velocity:
            return x, None, None
        v = v.T
        acc = u_t.T - self._k * xi.T - self._d * v
        return x, v, acc

    def _to_layout(self, x, xd, xdd, goal_layout, dt):
        """Map linear-coordinate trajectories ``(N, F)`` to the layout ``(N, D)``.

        ``xd``/``xdd`` may be ``None`` (positions only).
        """
        n = x.shape[0]
        d = self.n_dofs
        y = np.empty((n, d))
        yd = None if xd is None else np.empty((n, d))
        ydd = None if xdd is None else np.empty((n, d))
        for s in self._layout.slices:
            if s.kind == QUATERNION and self.orientation == "log":
                g = goal_layout[s.dof]
                u = 0.5 * x[:, s.lin]
                q_rel = quat_exp(u)
                y[:, s.dof] = quat_multiply(q_rel, g)
                if yd is not None:
                    qd_rel = _exp_derivative(u, 0.5 * xd[:, s.lin], q_rel)
                    yd[:, s.dof] = quat_multiply(qd_rel, g)
                    if ydd is not None:
                        ydd[:, s.dof] = np.gradient(yd[:, s.dof], dt, axis=0) if n > 1 else 0.0
                continue
            if s.kind == QUATERNION:  # components form: renormalise the output
                comp = x[:, s.lin]
                norm = np.linalg.norm(comp, axis=1, keepdims=True)
                y[:, s.dof] = comp / norm
                if yd is not None:
                    yd[:, s.dof] = xd[:, s.lin]
                if ydd is not None:
                    ydd[:, s.dof] = xdd[:, s.lin]
                continue
            y[:, s.dof] = x[:, s.lin]
            if yd is not None:
                yd[:, s.dof] = xd[:, s.lin]
            if ydd is not None:
                ydd[:, s.dof] = xdd[:, s.lin]
        return y, yd, ydd


def _exp_derivative(u, ud, q):
    """Time derivative of ``exp(u)`` for pure quaternions ``u`` (``(N, 3)``), given ``q=exp(u)``."""
    theta = np.linalg.norm(u, axis=1)
    safe = theta > 1e-9
    th = np.where(safe, theta, 1.0)
    uhat = np.where(safe[:, None], u / th[:, None], 0.0)
    thd = np.einsum("ij,ij->i", uhat, ud)
    sinc = np.where(safe, np.sin(th) / th, 1.0)
    cos = q[:, 0]
    vec = (cos * thd)[:, None] * uhat + sinc[:, None] * (ud - uhat * thd[:, None])
    vec = np.where(safe[:, None], vec, ud)
    wdot = -np.sin(theta) * thd
    return np.concatenate([wdot[:, None], vec], axis=1)


def _pos(name: str, value, *, zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DmpError(f"{name} must be a number, got {value!r}", value=value) from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero):
        raise DmpError(f"{name} must be finite and {'>=' if zero else '>'} 0, got {value!r}",
                       value=value)
    return v


def _frozen(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != shape:
        raise DmpError(f"{name} must have shape {shape}, got {a.shape}", value=a.shape,
                       allowed=shape)
    if not np.all(np.isfinite(a)):
        raise DmpError(f"{name} contains NaN or inf", value=name)
    a.setflags(write=False)
    return a

"""Online execution of a primitive: one forward-Euler tick per call, coupled to the robot.

A :class:`Runner` is the pure logic core the generator process steps at its own rate::

    runner = primitive.runner(coupling=Coupling.autonomous(dofs=("position",)))
    while not runner.done and not stop.is_set():
        y, yd, ydd = runner.step(dt, measured=y_measured, force=tcp_force)
        publish(y, yd)

Each :meth:`Runner.step` (thesis 4.2.1 and Fig. 4.14):

1. computes the canonical rate factor from the coupling (error between ``measured`` and the
   last command, force gating, collision latch; see :mod:`generator.canonical`);
2. advances the phase exactly over the step (``s *= exp(-alpha rho kappa h / tau)``, clamped
   to ``[0, s0]``) and the transformation system by forward Euler, eq. 4.8, optionally in
   sub-steps of at most ``max_dt``;
3. moves the goal along the goal dynamics 3.19 after :meth:`Runner.set_goal`;
4. updates the state: RUNNING, PAUSED, COLLIDED (the tick a collision is detected),
   RETREATING, STOPPED, DONE.

``kappa`` in [0, 1] is a speed factor that :meth:`pause`, :meth:`resume` and :meth:`stop` ramp
with a smoothstep over ``ramp_time``: the whole system (phase, transformation, goal dynamics)
runs at ``kappa`` times real time, so pausing never jumps in position and the velocity goes to
zero (and back) continuously. In guidance the coupling's factor scales time alike (``tau_eff =
tau / rho`` in 3.5 and 3.9, :class:`~generator.canonical.GuidanceRate`): at 0 all stands still.

Goal dynamics: the thesis prints eq. 3.19 as ``tau dg/dt = alpha_g g (g0 - g)``; the extra
factor ``g`` makes the filter unstable for negative goals (and goals across zero must work),
so the runner uses the first-order filter ``tau dg/dt = alpha_g (g0 - g)`` (Ijspeert 2013),
integrated exactly: ``g`` is continuous, the acceleration never steps; quaternions: geodesic.

The arrays returned by :meth:`Runner.step` and the ``y``/``yd``/``ydd`` properties are
read-only views of the runner's buffers, overwritten by the next step: copy them to keep them.
Nothing is allocated per step on the common path.
"""

from __future__ import annotations

import enum
import math
import struct

import numpy as np

from cdmp.errors import DmpError
from cdmp.protocol import CanonicalMode, Law

from .canonical import Coupling, GuidanceRate
from .forcing import EXP_FLOOR
from .layout import QUATERNION
from .scalar_quat import conj as _conj
from .scalar_quat import exp as _exp
from .scalar_quat import exp_times as _exp_times
from .scalar_quat import log as _log
from .scalar_quat import mul as _mul
from .tracking import TrackingError
from .transformation import SAFE_FRACTION, euler_step_limit

__all__ = ["Runner", "RunnerState"]

_PACK4 = struct.Struct("=4d").pack_into  # four native doubles into a buffer at a byte offset
_sum = np.add.reduce


class RunnerState(enum.Enum):
    """Where a runner is in its life."""

    RUNNING = "running"
    PAUSED = "paused"
    COLLIDED = "collided"
    RETREATING = "retreating"
    STOPPED = "stopped"
    DONE = "done"


_RUNNING = RunnerState.RUNNING
_PAUSED = RunnerState.PAUSED
_COLLIDED = RunnerState.COLLIDED
_RETREATING = RunnerState.RETREATING
_STOPPED = RunnerState.STOPPED
_DONE = RunnerState.DONE


class Runner:
    """Online DMP integrator with canonical coupling. Create it with ``Primitive.runner``.

    Args:
        primitive: the :class:`~generator.primitive.Primitive` to run.
        start: start in the primitive's layout (default its demonstrated start).
        goal: goal in the layout (default its demonstrated goal).
        tau: temporal scale (2 = twice as slow).
        coupling: :class:`~generator.canonical.Coupling`; ``None`` = plain phase (3.5).
        alpha_goal: goal-dynamics rate [1/s] (default the primitive's); ``math.inf`` makes
            :meth:`set_goal` a step.
        ramp_time: duration [s] of the pause/resume/stop speed ramps (0 = immediate).
        max_dt: longest Euler sub-step [s]; a longer ``dt`` is split evenly (``None`` = one
            step per call, 4.8). A ``dt`` beyond a quarter of Euler's stability limit for this
            K, D, tau (25 ms for K 400, D 40) is always split: the setpoints never diverge.
        goal_tol: the runner is DONE once the nominal duration has elapsed (phase at
            ``phase_end``) and every linear coordinate is within ``goal_tol`` of the goal
            (eqs. 4.9/4.10; DOF units, rad for the rotation vector of quaternion groups).

    Raises:
        DmpError: invalid start/goal/tau/options, or coupling DOFs that do not exist.
    """

    def __init__(self, primitive, *, start=None, goal=None, tau: float = 1.0,
                 coupling: Coupling | None = None, alpha_goal: float | None = None,
                 ramp_time: float = 0.2, max_dt: float | None = None,
                 goal_tol: float = 1e-3) -> None:
        self._prim = primitive
        self._tau = _positive("tau", tau)
        self._coupling = Coupling() if coupling is None else coupling
        if not isinstance(self._coupling, Coupling):
            raise DmpError(f"coupling must be a Coupling, got {type(coupling).__name__}",
                           value=coupling)
        self._alpha_goal = primitive.alpha_goal if alpha_goal is None else _positive(
            "alpha_goal", alpha_goal, inf=True)
        self._ramp = _positive("ramp_time", ramp_time, zero=True)
        self._max_dt = None if max_dt is None else _positive("max_dt", max_dt)
        self._safe_dt = self._tau * SAFE_FRACTION * euler_step_limit(primitive.stiffness,
                                                                     primitive.damping)
        self._goal_tol = _positive("goal_tol", goal_tol)
        layout = primitive.layout
        self._layout = layout
        self._log = layout.orientation == "log"
        nf = layout.n_linear
        nd = layout.n_dofs
        basis = primitive.basis
        m = basis.size
        self._m = m
        self._k = primitive.stiffness
        self._d = primitive.damping
        self._alpha0 = primitive.alpha
        self._modified = primitive.form == "modified"
        self._s0 = 1.0
        self._s_done = primitive.phase_end * (1.0 + 1e-9)
        self._c_last = float(basis.centres.min())

        x0, g, start_layout, goal_layout = primitive._linear_targets(start, goal)

        # one buffer: rows = weights, G, X0, X, V, ACC; the acceleration is one product of
        # its first m + 4 rows, the Euler step (X, V) += c (V, ACC) two calls, and the
        # outputs (y, yd, ydd) = (X, V, ACC) * (1, kappa/tau, (kappa/tau)^2) one per run
        self._buf = np.zeros((m + 5, nf))
        self._mx = self._buf[:m + 4]
        self._wx = self._mx[:m]
        self._g = self._mx[m]
        self._x0 = self._mx[m + 1]
        self._x = self._mx[m + 2]
        self._v = self._mx[m + 3]
        self._acc = self._buf[m + 4]
        self._xv = self._buf[m + 2:m + 4]
        self._va = self._buf[m + 3:m + 5]
        self._tmp2 = np.zeros((2, nf))
        self._g[:] = g
        self._x0[:] = x0
        self._x[:] = x0
        self._wx[:] = primitive._forcing_weights()
        self._w_classic = primitive._forcing_weights()
        if not self._modified:
            self._wx *= (g - x0)
        self._cf = np.zeros(m + 4)
        self._psi = self._cf[:m]
        self._cf[m + 2] = -self._k
        self._cf[m + 3] = -self._d
        self._q = basis.quadratic()
        self._p3 = np.ones(3)
        self._ones = np.ones(m)
        self._tmp = np.zeros(nf)
        self._g_target = g.copy()

        self._out = np.zeros((3, nd))  # rows y, yd, ydd
        self._y, self._yd, self._ydd = self._out
        self._y[:] = start_layout
        self._scale3 = np.ones((3, 1))  # (1, kappa / tau, (kappa / tau)^2) of the outputs
        self._y_out = self._y.view()
        self._yd_out = self._yd.view()
        self._ydd_out = self._ydd.view()
        for a in (self._y_out, self._yd_out, self._ydd_out):
            a.setflags(write=False)

        # output maps: contiguous scalar runs (numpy views) and quaternion groups (pure Python)
        runs = []
        self._quats: list[_QuatGroup] = []
        for s in layout.slices:
            if s.kind == QUATERNION:
                self._quats.append(_QuatGroup(s.dof.start, s.lin.start, goal_layout[s.dof],
                                              start_layout[s.dof]))
            else:
                runs.append((s.dof, s.lin))
        self._runs = _merge_runs(runs)
        self._run_views = [(self._out[:, d], self._buf[m + 2:m + 5, lin], self._ydd[d],
                            self._v[lin]) for d, lin in self._runs]
        # the quaternion groups' outputs are written as packed doubles into _out's bytes (12
        # Python floats into numpy through one nested-tuple assignment cost twice as much)
        self._out_bytes = memoryview(self._out).cast("B")
        for q in self._quats:
            q.offsets = tuple(8 * (row * nd + q.dof) for row in range(3))

        self._goal_layout = goal_layout.copy()
        self._error2 = TrackingError(layout, self._coupling.dofs, self._y)

        self._s = self._s0
        self._rho = 1.0
        self._state = _RUNNING
        self._resume_state = _RUNNING
        self._u = 1.0  # ramp progress; kappa = smoothstep(u)
        self._dir = 1.0
        self._retreat_clock = 0.0
        self._stall_clock = 0.0  # time under contact with the factor below stall_rate
        self._t = 0.0
        self._goal_moving = False
        self._collisions = 0
        self._acc_valid = False
        self._gate = GuidanceRate.of(self._coupling)  # guidance: rho is the DMP's time rate
        self._ahead = np.zeros(nd)  # guidance: the path's tangent in the layout (z, else dz/dt)
        self._tangent = [(self._ahead[d], self._v[lin], self._acc[lin]) for d, lin in self._runs]
        self._evaluate()
        self._write_outputs(1.0, 0.0, None)

    # ------------------------------------------------------------------ properties
    @property
    def primitive(self):
        return self._prim

    @property
    def phase(self) -> float:
        """Canonical phase ``s`` in ``[0, s0]``."""
        return self._s

    @property
    def alpha(self) -> float:
        """Effective decay rate ``alpha_s = alpha * rho`` [1/s] of the last step (< 0: retreat)."""
        return self._alpha0 * self._rho

    @property
    def rate(self) -> float:
        """Rate factor ``rho`` of the last step (1 = demo speed; guidance: the DMP's time rate)."""
        return self._rho

    @property
    def settling(self) -> bool:
        """The nominal duration has elapsed (phase at ``phase_end``): the system is only
        converging onto its goal."""
        return self._s <= self._s_done

    @property
    def speed(self) -> float:
        """The pause/resume speed factor ``kappa`` in [0, 1]."""
        u = self._u
        return u * u * (3.0 - 2.0 * u)

    @property
    def state(self) -> RunnerState:
        return self._state

    @property
    def done(self) -> bool:
        """True once the motion has reached its goal (eqs. 4.9/4.10, see ``goal_tol``)."""
        return self._state is _DONE

    @property
    def collisions(self) -> int:
        """How many collisions were detected (zero crossings of the log rate, and stalls under
        contact: see ``Coupling.stall_rate``)."""
        return self._collisions

    @property
    def t(self) -> float:
        """Time [s] stepped so far (sum of ``dt``)."""
        return self._t

    @property
    def tau(self) -> float:
        return self._tau

    @property
    def y(self) -> np.ndarray:
        """Current command in the layout (read-only view, overwritten by :meth:`step`)."""
        return self._y_out

    @property
    def yd(self) -> np.ndarray:
        return self._yd_out

    @property
    def ydd(self) -> np.ndarray:
        return self._ydd_out

    @property
    def goal(self) -> np.ndarray:
        """The goal the system is currently attracted to (moves after :meth:`set_goal`)."""
        out = self._goal_layout.copy()
        for s in self._layout.slices:
            if s.kind != QUATERNION or not self._log:
                out[s.dof] = self._g[s.lin]
        if self._log:
            for q in self._quats:
                out[q.dof:q.dof + 4] = q.goal
        return out

    # ------------------------------------------------------------------ commands
    def set_goal(self, goal) -> None:
        """Move the goal online; with goal dynamics the acceleration stays continuous.

        Raises:
            DmpError: wrong size, NaN, zero quaternion.
        """
        g = self._prim._check_layout_vector("goal", goal)
        for q in self._quats:
            seg = g[q.dof:q.dof + 4]
            if float(np.dot(seg, q.goal)) < 0.0:
                seg *= -1.0
            q.target = [float(v) for v in seg]
        for s in self._layout.slices:
            if s.kind != QUATERNION or not self._log:
                self._g_target[s.lin] = g[s.dof]
        self._goal_layout = g.copy()
        if self._alpha_goal == math.inf:
            self._move_goal(1.0)
            self._goal_moving = False
        else:
            self._goal_moving = True
        self._acc_valid = False

    def pause(self) -> None:
        """Ramp the speed to zero and hold (no jump, velocity goes smoothly to 0)."""
        if self._state in (_STOPPED, _PAUSED):
            return
        self._resume_state = _RETREATING if self._state is _COLLIDED else self._state
        self._state = _PAUSED
        self._dir = -1.0

    def resume(self) -> None:
        """Ramp the speed back up and continue where :meth:`pause` left.

        Raises:
            DmpError: the runner is stopped (a stopped runner never moves again).
        """
        if self._state is _STOPPED:
            raise DmpError("a stopped runner cannot resume; start a new runner",
                           value=self._state.value, allowed=("paused",))
        if self._state is _PAUSED:
            self._state = self._resume_state
            self._dir = 1.0

    def retreat(self) -> None:
        """Latch a negative rate now: run back along the phase, then stop (as on collision).

        Raises:
            DmpError: the runner is stopped.
        """
        if self._state is _STOPPED:
            raise DmpError("a stopped runner cannot retreat", value=self._state.value)
        self._state = _RETREATING
        self._retreat_clock = 0.0
        self._dir = 1.0

    def collide(self) -> None:
        """Latch a collision now, as a zero crossing of the log law does (a direct trigger
        beside it, :mod:`generator.contact`): COLLIDED for this tick, then the retreat.

        Raises:
            DmpError: the runner is stopped.
        """
        if self._state is _STOPPED:
            raise DmpError("a stopped runner cannot collide", value=self._state.value)
        self._collisions += 1
        self._state = _COLLIDED
        self._retreat_clock = 0.0
        self._stall_clock = 0.0
        self._dir = 1.0

    def stop(self) -> None:
        """Ramp the speed to zero and stay stopped for good."""
        self._state = _STOPPED
        self._dir = -1.0

    # ------------------------------------------------------------------ the tick
    def step(self, dt: float, *, measured=None, force: float | None = None):
        """Advance by ``dt`` [s] and return ``(y, yd, ydd)`` (read-only views).

        Args:
            dt: time since the last step [s], > 0.
            measured: the robot's measured values in the layout (for the error coupling);
                ``None`` = no error information.
            force: contact force magnitude [N] for the force gating; ``None`` = no force.
        """
        if not (0.0 < dt < math.inf):
            raise DmpError(f"dt must be finite and > 0, got {dt!r}", value=dt)
        self._t += dt
        rho = self._rate(dt, measured, force)
        self._rho = rho
        # speed ramp (pause/resume/stop)
        u = self._u
        if self._ramp == 0.0:
            u = 1.0 if self._dir > 0.0 else 0.0
        elif self._dir > 0.0:
            if u < 1.0:
                u = u + dt / self._ramp
                u = 1.0 if u > 1.0 - 1e-9 else u
        elif u > 0.0:
            u = u - dt / self._ramp
            u = 0.0 if u < 1e-9 else u
        self._u = u
        kappa = u * u * (3.0 - 2.0 * u)
        kdot = 0.0 if (u <= 0.0 or u >= 1.0 or self._ramp == 0.0) else \
            6.0 * u * (1.0 - u) * self._dir / self._ramp
        if self._gate is not None and rho >= 0.0:  # guidance: rho scales all of the DMP's time
            kdot, kappa, rho = kdot * rho + kappa * self._rate_dot, kappa * rho, 1.0
        if kappa == 0.0:
            self._out[1:].fill(0.0)
            for q in self._quats:
                q.qd = (0.0, 0.0, 0.0, 0.0)
            return self._y_out, self._yd_out, self._ydd_out
        if not self._acc_valid:
            self._evaluate()
        limit = self._safe_dt if self._max_dt is None else min(self._max_dt, self._safe_dt)
        n = 1 if dt <= limit else math.ceil(dt / limit - 1e-9)
        h = kappa * dt / n
        c = h / self._tau
        decay = math.exp(-self._alpha0 * rho * c)
        xv, va, tmp2 = self._xv, self._va, self._tmp2
        for _ in range(n):
            np.multiply(va, c, out=tmp2)  # x += c v and v += c acc, from the old v
            np.add(xv, tmp2, out=xv)
            s = self._s * decay
            self._s = self._s0 if s > self._s0 else s
            if self._goal_moving:
                self._move_goal(1.0 - math.exp(-self._alpha_goal * c))
            self._evaluate()
        self._write_outputs(kappa, kdot, dt)
        self._advance_state(dt)
        return self._y_out, self._yd_out, self._ydd_out

    # ------------------------------------------------------------------ internals
    def _evaluate(self) -> None:
        """``acc = tau dv/dt`` at the current state (one matrix-vector product)."""
        s = self._s
        p3 = self._p3
        p3[1] = s
        p3[2] = s * s
        psi = self._psi
        np.dot(p3, self._q, out=psi)
        if s < self._c_last:  # past the last centre: normalise in the log domain
            psi -= psi.max()
        np.maximum(psi, EXP_FLOOR, out=psi)  # no subnormals (see forcing._flushed_exp)
        np.exp(psi, out=psi)
        sig = float(_sum(psi))  # np.add.reduce: psi.sum() without its Python wrapper
        if not sig > 1e-90:  # far outside every kernel (custom narrow bandwidth)
            np.dot(p3, self._q, out=psi)
            psi -= psi.max()
            np.maximum(psi, EXP_FLOOR, out=psi)
            np.exp(psi, out=psi)
            sig = float(psi.sum())
        psi *= s / sig
        cf = self._cf
        m = self._m
        if self._modified:
            cf[m] = self._k * (1.0 - s)
            cf[m + 1] = self._k * s
        else:
            cf[m] = self._k
            cf[m + 1] = 0.0
        np.dot(cf, self._mx, out=self._acc)
        self._acc_valid = True

    def _write_outputs(self, kappa: float, kdot: float, dt: float | None) -> None:
        ktau = kappa / self._tau
        scale = self._scale3
        scale[1, 0] = ktau
        scale[2, 0] = ktau * ktau
        for out, xva, ydd, v in self._run_views:
            np.multiply(xva, scale, out=out)  # y = x (times 1.0: exact), yd, ydd
            if kdot != 0.0:
                ydd += v * (kdot / self._tau)
        if not self._quats:
            return
        xs = self._x.tolist()
        vs = self._v.tolist()
        out_bytes = self._out_bytes
        for q in self._quats:
            i = q.lin
            if self._log:
                qw, qx, qy, qz, dw, dx, dy, dz = _exp_times(
                    0.5 * xs[i], 0.5 * xs[i + 1], 0.5 * xs[i + 2],
                    0.5 * ktau * vs[i], 0.5 * ktau * vs[i + 1], 0.5 * ktau * vs[i + 2], q.goal)
            else:  # components form: renormalised output
                qw, qx, qy, qz = xs[i], xs[i + 1], xs[i + 2], xs[i + 3]
                nrm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) or 1.0
                qw, qx, qy, qz = qw / nrm, qx / nrm, qy / nrm, qz / nrm
                dw, dx, dy, dz = (ktau * vs[i], ktau * vs[i + 1], ktau * vs[i + 2],
                                  ktau * vs[i + 3])
            o_y, o_yd, o_ydd = q.offsets
            _PACK4(out_bytes, o_y, qw, qx, qy, qz)
            _PACK4(out_bytes, o_yd, dw, dx, dy, dz)
            if dt is None:
                _PACK4(out_bytes, o_ydd, 0.0, 0.0, 0.0, 0.0)
            else:  # finite difference of the analytic dq/dt
                pw, px, py, pz = q.qd
                _PACK4(out_bytes, o_ydd, (dw - pw) / dt, (dx - px) / dt, (dy - py) / dt,
                       (dz - pz) / dt)
            q.qd = (dw, dx, dy, dz)

    def _move_goal(self, fac: float) -> None:
        """Move the goal a fraction ``fac`` of the way to its target (3.19, exact step)."""
        g, gt = self._g, self._g_target
        np.subtract(gt, g, out=self._tmp)
        err = float(np.abs(self._tmp).max()) if self._tmp.size else 0.0
        self._tmp *= fac
        g += self._tmp
        moving = err > 1e-12
        if self._log:
            x, x0 = self._x, self._x0
            for q in self._quats:
                i = q.lin
                u = _log(_mul(q.target, _conj(q.goal)))
                if math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) > 1e-12:
                    moving = True
                new = _mul(_exp(u[0] * fac, u[1] * fac, u[2] * fac), q.goal)
                n = math.sqrt(sum(a * a for a in new))
                new = [a / n for a in new]
                # re-express the state relative to the new goal, keeping the pose
                cur = _mul(_exp(0.5 * x[i], 0.5 * x[i + 1], 0.5 * x[i + 2]), q.goal)
                rel = _log(_mul(cur, _conj(new)))
                x[i:i + 3] = (2.0 * rel[0], 2.0 * rel[1], 2.0 * rel[2])
                rel0 = _log(_mul(q.start, _conj(new)))
                x0[i:i + 3] = (2.0 * rel0[0], 2.0 * rel0[1], 2.0 * rel0[2])
                q.goal = new
        if not self._modified:
            np.multiply(self._w_classic, self._g - self._x0, out=self._wx)
        if not moving:
            self._g[:] = self._g_target
            for q in self._quats:
                q.goal = list(q.target)
            self._goal_moving = False

    def _rate(self, dt: float, measured, force) -> float:
        cp = self._coupling
        self._rate_dot = 0.0
        state = self._state
        if state is _COLLIDED:
            state = self._state = _RETREATING
        if state is _STOPPED:
            return self._rho
        if state is _PAUSED:
            if self._resume_state is not _RETREATING:
                return self._rho
            state = _RETREATING
        if state is _RETREATING:
            if cp.law is Law.PLAIN or measured is None:
                r = cp.nominal_rate
            else:
                r = cp.rate(self._error2(measured))
            return -min(max(abs(r), cp.retreat_min), -cp.rate_min)
        if cp.law is Law.PLAIN:
            return 1.0
        thr = cp.force_threshold
        if cp.mode is CanonicalMode.AUTONOMOUS:
            # a NaN force counts as contact: the safe side is to let the coupling act
            gated = thr is None or (force is not None and not force <= thr)
            if not gated:
                self._stall_clock = 0.0
                return 1.0
            rho = cp.rate(0.0 if measured is None else self._error2(measured))
            if cp.law is not Law.LOG:
                return rho
            self._stall_clock = self._stall_clock + dt if rho < cp.stall_rate else 0.0
            if rho <= 0.0 or (cp.stall_time is not None
                              and self._stall_clock >= cp.stall_time):
                self._stall_clock = 0.0
                self._collisions += 1
                self._state = _COLLIDED
                self._retreat_clock = 0.0
                return -min(max(abs(rho), cp.retreat_min), -cp.rate_min)
            return rho
        # guidance: only while pushed, never back; C1 gate and 0; error ahead left out (tracking)
        k = 1 if self._v.any() else 2
        for t in self._tangent:
            np.copyto(t[0], t[k])
        e2 = 0.0 if measured is None else self._error2(measured, self._ahead)
        rho = self._gate.step(dt, thr is None or (force is not None and force > thr), cp.rate(e2))
        self._rate_dot = self._gate.rate_dot
        return rho

    def _advance_state(self, dt: float) -> None:
        state = self._state
        if state is _RETREATING or state is _COLLIDED:
            self._retreat_clock += dt
            rt = self._coupling.retreat_time
            if self._s >= self._s0 or (rt is not None and self._retreat_clock >= rt):
                self._state = _STOPPED
                self._dir = -1.0
        elif state is _RUNNING and self._s <= self._s_done and not self._goal_moving:
            np.subtract(self._x, self._g, out=self._tmp)
            if float(np.abs(self._tmp).max()) <= self._goal_tol:
                self._state = _DONE


# ---------------------------------------------------------------------- helpers
class _QuatGroup:
    """Per-step state of one quaternion group, kept as Python floats (cheaper than numpy for
    four numbers)."""

    __slots__ = ("dof", "lin", "goal", "target", "start", "qd", "offsets")

    def __init__(self, dof: int, lin: int, goal, start) -> None:
        self.dof = dof  # first column in the layout
        self.lin = lin  # first linear coordinate
        self.goal = [float(v) for v in goal]  # current (filtered) goal
        self.target = list(self.goal)  # goal the dynamics move towards
        self.start = [float(v) for v in start]
        self.qd = (0.0, 0.0, 0.0, 0.0)  # last dq/dt output
        self.offsets = (0, 0, 0)  # byte offsets of its y, yd, ydd in the runner's outputs


def _merge_runs(runs):
    out = []
    for d, l in runs:
        if out and out[-1][0].stop == d.start and out[-1][1].stop == l.start:
            pd, pl = out[-1]
            out[-1] = (slice(pd.start, d.stop), slice(pl.start, l.stop))
        else:
            out.append((d, l))
    return out


def _positive(name: str, value, *, zero: bool = False, inf: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DmpError(f"{name} must be a number, got {value!r}", value=value) from None
    if v != v or v < 0.0 or (v == 0.0 and not zero) or (v == math.inf and not inf):
        raise DmpError(f"{name} must be {'>=' if zero else '>'} 0"
                       f"{'' if inf else ' and finite'}, got {value!r}", value=value)
    return v

"""The joint impedance law both drivers apply: one pure function of one cycle's inputs.

Per joint i, joint space, SI units (angles [rad], velocities [rad/s], torques [N m])::

    tau_i = K_i (q_des_i - q_i) - D_i qd_i + tau_ff_i,   D_i = 2 zeta_i sqrt(K_i M_ii(q))

clipped to the iiwa's torque limits (:data:`cdmp.robot.iiwa14.TAU_MAX`). ``M_ii`` is the
diagonal of the joint-space inertia including the rotor inertia (armature); K [N m / rad]
and zeta (Lehr's damping ratio) [-] come with each setpoint. Gravity is not part of the
law: whoever applies it adds the gravity torque the drive compensates itself — the
simulator its own ``g(q)`` (passed as ``tau_bias``, inside the clip, since the limits
bound the drive's total torque), the real iiwa in FRI's TORQUE mode nothing (the robot
adds gravity compensation to the client's torque). Coriolis terms are not compensated (as
the iiwa's joint impedance controller does not).

:class:`JointImpedanceLaw` owns its buffers: a call allocates nothing, and the torque it
returns is its own array, overwritten by the next call. No I/O, no clock, not thread-safe.
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DriverError
from cdmp.robot import iiwa14

__all__ = ["JointImpedanceLaw"]

_N = iiwa14.N_JOINTS


class JointImpedanceLaw:
    """``tau = K (q_des - q) - D qd [+ tau_bias] + tau_ff``, clipped; preallocated.

    Args:
        tau_max: the torque limits the result is clipped to [N m], shape (7,); default the
            iiwa 14's.
    """

    def __init__(self, tau_max: np.ndarray | None = None) -> None:
        self._tau_max = np.array(iiwa14.TAU_MAX if tau_max is None else tau_max, dtype=float)
        if self._tau_max.shape != (_N,) or not np.all(self._tau_max > 0.0):
            raise DriverError(f"torque limits {self._tau_max.tolist()} must be {_N} values > 0",
                              value=self._tau_max.tolist())
        self._tau_min = -self._tau_max
        self._gains = np.zeros(2 * _N)  # K then zeta: one check for both
        self._k = self._gains[:_N]
        self._zeta = self._gains[_N:]
        self.damping = np.zeros(_N)
        """D of the last call [N m s / rad]."""
        self.tau = np.zeros(_N)
        """The torque of the last call [N m] (the array :meth:`compute` returns)."""
        self._tmp = np.zeros(_N)

    @property
    def stiffness(self) -> np.ndarray:
        """K of the last call [N m / rad] (broadcast to 7; a view: read, do not write)."""
        return self._k

    @property
    def damping_ratio(self) -> np.ndarray:
        """zeta of the last call [-] (broadcast to 7; a view: read, do not write)."""
        return self._zeta

    def compute(
        self,
        q_des: np.ndarray,
        stiffness: np.ndarray | float,
        damping_ratio: np.ndarray | float,
        q: np.ndarray,
        qd: np.ndarray,
        m_diag: np.ndarray,
        tau_ff: np.ndarray | None = None,
        tau_bias: np.ndarray | None = None,
    ) -> np.ndarray:
        """One cycle of the law.

        Args:
            q_des: joint position setpoint [rad], shape (7,).
            stiffness: joint stiffness K [N m / rad], shape (7,) or a scalar.
            damping_ratio: damping ratio zeta [-], shape (7,) or a scalar.
            q: measured joint positions [rad], shape (7,).
            qd: joint velocities [rad/s], shape (7,) (measured or estimated).
            m_diag: the diagonal of the joint-space inertia at ``q``, armature included
                [kg m^2], shape (7,).
            tau_ff: optional feed-forward torque [N m], shape (7,).
            tau_bias: optional torque the drive adds itself and the limits also bound (the
                simulator's gravity compensation) [N m], shape (7,); added before
                ``tau_ff``, inside the clip.

        Returns:
            The torque [N m], shape (7,): this object's :attr:`tau`, overwritten by the
            next call (copy it to keep it).

        Raises:
            DriverError: negative or NaN stiffness / damping ratio, or a non-finite torque
                (NaN/inf in ``q_des``, ``stiffness``, ``tau_ff`` or the state); nothing of the
                last call's result is then valid.
        """
        k, zeta, damping, tau, tmp = (self._k, self._zeta, self.damping,
                                      self.tau, self._tmp)
        k[:] = stiffness
        zeta[:] = damping_ratio
        gains = self._gains.tolist()  # 14 Python floats: cheaper than a numpy reduction
        g_sum = sum(gains)
        if not (min(gains) >= 0.0 and g_sum == g_sum):  # the sum is NaN if any one is
            raise DriverError(
                f"stiffness and damping ratio must be >= 0, got {k.tolist()}, "
                f"{zeta.tolist()}",
                value=(k.tolist(), zeta.tolist()),
                allowed=">= 0",
            )
        np.multiply(k, m_diag, out=tmp)
        np.sqrt(tmp, out=tmp)
        np.multiply(tmp, zeta, out=damping)
        damping *= 2.0
        np.subtract(q_des, q, out=tau)
        tau *= k
        np.multiply(damping, qd, out=tmp)
        tau -= tmp
        if tau_bias is not None:
            tau += tau_bias
        if tau_ff is not None:
            tau += tau_ff
        # the sum of 7 finite torques is finite (unless it overflows: then ask numpy); one
        # inf or NaN makes it inf or NaN
        if not math.isfinite(sum(tau.tolist())) and not np.isfinite(tau).all():
            raise DriverError(
                "joint impedance command gives a non-finite torque (NaN/inf in q_des, "
                "stiffness or tau_ff)",
                value=tau.tolist(),
                allowed="finite q_des, stiffness, tau_ff",
            )
        # the clip as two ufuncs (np.clip's Python wrapper costs more than both; no NaN here)
        np.minimum(tau, self._tau_max, out=tau)
        np.maximum(tau, self._tau_min, out=tau)
        return tau

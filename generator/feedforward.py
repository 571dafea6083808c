"""Model-based feed-forward torque of the commanded joint motion (issue 13, item 4).

The drivers apply joint impedance ``tau = K (q_des - q) - D qd + g(q) + tau_ff`` with
``D_i = 2 zeta_i sqrt(K_i M_ii(q))`` (the sim, :mod:`drivers.mujoco.sim`, as KUKA's joint
impedance): gravity is compensated, but the damping acts on the *absolute* velocity and
nothing supplies the torque that accelerates the arm, so with ``tau_ff = 0`` the arm lags the
command by ``(D qd_des + M qdd_des + C qd_des) / K``. :class:`FeedForward` sends that torque::

    tau_ff = RNEA(q_des, qd_des, qdd_des) - g(q_des) + D(q_des) qd_des

(Pinocchio's inverse dynamics of the commanded motion, less the gravity the driver adds
itself, plus the damping of the commanded velocity), so the impedance only has to correct
what the model gets wrong, and the stiffness, hence the compliance to contact, stays as
commanded. ``qd_des`` and ``qdd_des`` are the backward differences of the joint setpoints the
generator sends (the same in joint and task space). Measured on the sim (a 2 s joint reach,
Table 5.6 stiffness): TCP RMSE 21.5 mm without, 0.16 mm with. The torque is clipped to
:data:`FF_FRACTION` of the iiwa's joint torque limits (the driver refuses anything above
them).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics

__all__ = ["FeedForward", "FF_FRACTION"]

FF_FRACTION = 0.5
"""The feed-forward torque is clipped to this fraction of ``iiwa14.TAU_MAX``."""


class FeedForward:
    """``tau_ff`` [N m] of successive joint setpoints (see the module docstring).

    Args:
        kinematics: the Pinocchio model (its ``model``; this object keeps its own data).
        q: the setpoint the motion starts from [rad], at rest.
    """

    def __init__(self, kinematics: Kinematics, q: np.ndarray) -> None:
        self._model = kinematics.model
        self._data = self._model.createData()
        self._q = np.array(q, dtype=float)
        self._qd = np.zeros_like(self._q)
        self._qdd = np.zeros_like(self._q)
        self._limit = FF_FRACTION * np.asarray(iiwa14.TAU_MAX, dtype=float)
        self.tau = np.zeros_like(self._q)

    def step(self, q_des: np.ndarray, dt: float, stiffness: np.ndarray,
             damping_ratio: np.ndarray) -> np.ndarray:
        """The torque for the new setpoint ``q_des`` [rad], ``dt`` [s] after the last one, at
        the commanded ``stiffness`` [N m / rad] and ``damping_ratio`` [-] (``self.tau``,
        overwritten by the next step)."""
        qd = (q_des - self._q) / dt
        np.subtract(qd, self._qd, out=self._qdd)
        self._qdd /= dt
        self._q[:] = q_des
        self._qd[:] = qd
        m, d = self._model, self._data
        tau = pin.rnea(m, d, self._q, qd, self._qdd) - pin.computeGeneralizedGravity(
            m, d, self._q)
        mdiag = np.diag(pin.crba(m, d, self._q))
        tau += 2.0 * np.asarray(damping_ratio) * np.sqrt(np.asarray(stiffness) * mdiag) * qd
        np.clip(tau, -self._limit, self._limit, out=self.tau)
        return self.tau

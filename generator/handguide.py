"""Hand-guidance impedance schedule (thesis 4.1.1, Table 5.2, Figure 4.5).

Very low joint stiffness with the desired position following the measured one, and three
zones per joint, measured as the distance to the nearest joint limit over the joint's range:

- **free** (>= ``restricted`` = 10 %): the setpoint follows the measured position, stiffness at
  its minimum (Table 5.2);
- **restricted** (``blocking`` = 2 % .. 10 %): the setpoint stops at the zone's edge and the
  stiffness rises linearly with depth towards ``k_block = tau_block / zone width`` (higher
  towards the base), so the operator feels a spring pushing back, ``tau_block`` at the
  blocking edge;
- **blocking** (< 2 %): the whole arm stops: every other setpoint freezes where it is and
  takes at least ``k_hold``; the limit joint keeps being pulled back to the zone edge; motion is
  free again once it has left the blocking zone.

Pure logic: :meth:`HandGuidance.step` takes the measured joints and returns the setpoint and
the stiffness for this cycle. Nothing jumps: the stiffness is continuous across the free /
restricted edge, and where it steps (entering and leaving the block) the setpoint equals the
measured position or the zone edge the joint is being held at.
"""

from __future__ import annotations

import numpy as np

from cdmp.errors import GeneratorError
from cdmp.robot import iiwa14

__all__ = ["HandGuidance", "K_FREE", "D_FREE", "TAU_BLOCK", "K_HOLD"]

K_FREE = np.array(iiwa14.HAND_STIFFNESS)
"""Table 5.2 hand-guidance stiffness [N m / rad]."""
D_FREE = np.array(iiwa14.DAMPING_RATIO)
TAU_BLOCK = np.array([40.0, 40.0, 25.0, 25.0, 12.0, 6.0, 6.0])
"""Joint torque pushing back at the blocking edge, higher towards the base [N m]: about
50 N at the TCP for the base joints, ten times the force that moves the arm (Table 5.3)."""
K_HOLD = np.array([150.0, 150.0, 100.0, 100.0, 50.0, 30.0, 30.0])
"""Every joint's stiffness while the arm is blocked [N m / rad]."""


class HandGuidance:
    """The hand-guidance follow law with joint-limit zones.

    Args:
        restricted: start of the restricted zone, fraction of the joint range (0.10).
        blocking: start of the blocking zone, fraction of the joint range (0.02).
        k_free, k_hold: per-joint stiffness vectors [N m / rad]; tau_block: per-joint
            pushback torque at the blocking edge [N m] (see the module doc).
        cycle: the period of :meth:`step` calls [s]; bounds the setpoint's speed.
    """

    def __init__(
        self,
        *,
        restricted: float = 0.10,
        blocking: float = 0.02,
        k_free=None,
        tau_block=None,
        k_hold=None,
        q_min=None,
        q_max=None,
        cycle: float = 0.001,
    ) -> None:
        if not 0.0 < blocking < restricted < 0.5:
            raise GeneratorError(
                f"hand-guidance zones need 0 < blocking < restricted < 0.5, got "
                f"blocking={blocking!r}, restricted={restricted!r}",
                value=(blocking, restricted),
            )
        self.restricted = float(restricted)
        self.blocking = float(blocking)
        self.k_free = _vec(K_FREE if k_free is None else k_free, "k_free")
        tau_block = _vec(TAU_BLOCK if tau_block is None else tau_block, "tau_block")
        self.k_hold = _vec(K_HOLD if k_hold is None else k_hold, "k_hold")
        self.q_min = _vec(iiwa14.Q_MIN if q_min is None else q_min, "q_min")
        self.q_max = _vec(iiwa14.Q_MAX if q_max is None else q_max, "q_max")
        span = self.q_max - self.q_min
        self._edge_lo = self.q_min + self.restricted * span  # free zone bounds
        self._edge_hi = self.q_max - self.restricted * span
        self._block_lo = self.q_min + self.blocking * span
        self._block_hi = self.q_max - self.blocking * span
        self._span = span
        self.k_block = np.maximum(tau_block / ((restricted - blocking) * span), self.k_free)
        self._q_des = np.zeros(7)
        self._target = np.zeros(7)
        self._max_step = 0.75 * iiwa14.QD_MAX * cycle  # per call [rad]
        self._k = self.k_free.copy()
        self.blocked = False
        self.zones = np.zeros(7, dtype=int)  # 0 free, 1 restricted, 2 blocking

    def reset(self, q_des) -> None:
        self._q_des[:] = q_des
        self.blocked = False

    def depth(self, q: np.ndarray) -> np.ndarray:
        """Per joint: 0 in the free zone, rising to 1 at the blocking edge, > 1 beyond."""
        over = np.maximum(q - self._edge_hi, self._edge_lo - q)
        width = (self.restricted - self.blocking) * self._span
        return np.maximum(over, 0.0) / width

    def step(self, q: np.ndarray, q_des_prev: np.ndarray, k_nominal=None):
        """One cycle. Returns ``(q_des, stiffness)`` (arrays owned by this object)."""
        depth = self.depth(q)
        in_block = depth >= 1.0
        self.zones[:] = np.where(in_block, 2, np.where(depth > 0.0, 1, 0))
        a = np.minimum(depth, 1.0)
        np.multiply(self.k_free, 1.0 - a, out=self._k)
        self._k += a * self.k_block
        if in_block.any():
            if not self.blocked:
                self.blocked = True
                self._q_des[:] = q  # freeze where the arm is: no jump
            limit = depth > 0.0
            # joints past the free zone stay pulled to its edge; the rest hold still
            self._q_des[limit] = np.clip(q[limit], self._edge_lo[limit], self._edge_hi[limit])
            np.maximum(self._k, np.where(limit, 0.0, self.k_hold), out=self._k)
            return self._q_des, self._k
        self.blocked = False
        # free and restricted: follow, but never set a point beyond the free zone's edge, and
        # never faster than 0.75 x the joint's maximum velocity (after a block the setpoint
        # catches up with the arm smoothly instead of jumping to it)
        np.clip(q, self._edge_lo, self._edge_hi, out=self._target)
        self._target -= self._q_des
        np.clip(self._target, -self._max_step, self._max_step, out=self._target)
        self._q_des += self._target
        return self._q_des, self._k


def _vec(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (7,) or not np.all(np.isfinite(a)):
        raise GeneratorError(f"{name} must be 7 finite numbers", value=v)
    return a.copy()

"""A scripted operator's hand for the simulation: a wrench on the TCP that guides it.

The hand follows a path of timed waypoints (TCP position, optionally orientation) like an
operator's hand: a spring-damper from the TCP to the moving reference,
``F = kp (x_ref - x) - kd v``, ``T = kr log(q_ref q^-1) - dr w``, limited to ``max_force`` /
``max_torque``; after the last waypoint it holds for ``hold`` seconds, then lets go over
``release`` seconds. The force it needed is recorded: the thesis's Table 5.3 figure (the mean
TCP force needed to move the arm in hand guidance).

Waypoints are ``[t, x, y, z]`` or ``[t, x, y, z, qw, qx, qy, qz]`` with ``t`` in seconds from the
start (robot time), strictly increasing, the first at 0.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from cdmp.errors import SimError

__all__ = ["ScriptedHand"]


class ScriptedHand:
    """The operator's hand on one simulator (see the module docstring)."""

    def __init__(self, sim) -> None:
        self._sim = sim
        m = sim.model
        self._site = m.site("tcp").id
        self._body = int(m.site_bodyid[self._site])
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._wrench = np.zeros(6)
        self._quat_inv = np.zeros(4)  # work buffers of the orientation error
        self._quat_err = np.zeros(4)
        self._rotvec = np.zeros(3)
        self.active = False
        self._times = np.zeros(1)
        self._pos = np.zeros((1, 3))
        self._quat: np.ndarray | None = None
        self._moving_forces: list[float] = []

    def start(self, waypoints, *, kp: float = 300.0, kd: float = 40.0, kr: float = 10.0,
              dr: float = 1.0, max_force: float = 40.0, max_torque: float = 5.0,
              hold: float = 0.3, release: float = 0.2) -> dict:
        """Start guiding along ``waypoints`` from now (see the module docstring).

        Raises:
            SimError: malformed waypoints or gains.
        """
        try:
            w = np.asarray(waypoints, dtype=float)
        except (TypeError, ValueError):
            raise SimError("hand waypoints must be a list of number lists") from None
        if w.ndim != 2 or w.shape[1] not in (4, 8) or w.shape[0] < 2:
            raise SimError(f"hand waypoints must be N >= 2 rows of [t, x, y, z] or "
                           f"[t, x, y, z, qw, qx, qy, qz], got shape {w.shape}",
                           value=list(w.shape))
        if not np.all(np.isfinite(w)) or w[0, 0] != 0.0 or np.any(np.diff(w[:, 0]) <= 0):
            raise SimError("hand waypoint times must start at 0 and increase; values finite")
        for name, v in (("kp", kp), ("kd", kd), ("kr", kr), ("dr", dr),
                        ("max_force", max_force), ("max_torque", max_torque),
                        ("hold", hold), ("release", release)):
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 <= v <= 1e4):
                raise SimError(f"hand {name} must be in [0, 1e4], got {v!r}", value=v)
        self._t0 = self._sim.time
        self._times = w[:, 0]
        self._pos = w[:, 1:4]
        if w.shape[1] == 8:
            q = w[:, 4:8] / np.linalg.norm(w[:, 4:8], axis=1, keepdims=True)
            for i in range(1, len(q)):  # sign continuity
                if np.dot(q[i], q[i - 1]) < 0:
                    q[i] = -q[i]
            self._quat = q
        else:
            self._quat = None
        self._gains = (kp, kd, kr, dr, max_force, max_torque)
        self._hold, self._release = hold, release
        self._moving_forces = []
        self.active = True
        self._sim.clear_wrenches()
        self._push = self._sim.apply_wrench("tcp", np.zeros(6))  # its arrays updated in place
        return {"t0": self._t0, "duration": float(self._times[-1] + hold + release)}

    def stop(self) -> None:
        if self.active:
            self.active = False
            self._sim.clear_wrenches()

    def _reference(self, t: float):
        times = self._times
        t = min(max(t, 0.0), times[-1])
        i = min(int(np.searchsorted(times, t, side="right")) - 1, len(times) - 2)
        a = (t - times[i]) / (times[i + 1] - times[i])
        pos = (1 - a) * self._pos[i] + a * self._pos[i + 1]
        quat = None
        if self._quat is not None:
            quat = (1 - a) * self._quat[i] + a * self._quat[i + 1]
            quat /= np.linalg.norm(quat)
        return pos, quat

    def update(self) -> None:
        """Compute this cycle's wrench (call before each physics step)."""
        if not self.active:
            return
        sim = self._sim
        t = sim.time - self._t0
        end = self._times[-1]
        if t > end + self._hold + self._release:
            self.stop()
            return
        kp, kd, kr, dr, fmax, tmax = self._gains
        fade = 1.0 if t <= end + self._hold else max(
            0.0, 1.0 - (t - end - self._hold) / max(self._release, 1e-9))
        m, d = sim.model, sim.data
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._site)
        qd = d.qvel
        v = self._jacp @ qd
        w = self._jacr @ qd
        pose = sim.tcp_pose
        pos_ref, quat_ref = self._reference(t)
        f = kp * (pos_ref - pose[:3]) - kd * v
        n = float(np.linalg.norm(f))
        if n > fmax:
            f *= fmax / n
        if quat_ref is not None:
            # The world-frame rotation vector of q_ref q^-1, the shortest way.
            mujoco.mju_negQuat(self._quat_inv, pose[3:])
            mujoco.mju_mulQuat(self._quat_err, quat_ref, self._quat_inv)
            mujoco.mju_quat2Vel(self._rotvec, self._quat_err, 1.0)
            tq = kr * self._rotvec - dr * w
            nt = float(np.linalg.norm(tq))
            if nt > tmax:
                tq *= tmax / nt
        else:
            tq = np.zeros(3)
        self._push.force[:] = fade * f
        self._push.torque[:] = fade * tq
        if t <= end:
            self._moving_forces.append(float(np.linalg.norm(self._push.force)))

    def report(self) -> dict:
        f = np.asarray(self._moving_forces)
        return {
            "active": self.active,
            "mean_force": float(f.mean()) if f.size else 0.0,
            "max_force": float(f.max()) if f.size else 0.0,
            "samples": int(f.size),
        }

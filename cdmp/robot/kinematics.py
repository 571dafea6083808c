"""Kinematics and dynamics of the iiwa 14 with Pinocchio, from the simulator's own MJCF.

:class:`Kinematics` loads ``cdmp/robot/assets/iiwa14.xml`` (or another MJCF of the arm)
with ``pin.buildModelFromMJCF``, locks the gripper fingers, and answers the controller's
questions about the 7 arm joints: forward kinematics of the TCP (or any frame), the TCP
Jacobian, gravity torques, the joint-space inertia, Yoshikawa manipulability, and damped
least-squares inverse kinematics for the 1 kHz generator loop.

Frames: the world frame is the model's root (robot base, z up). Jacobians are
``LOCAL_WORLD_ALIGNED``: velocity of the frame origin and angular velocity, both in world
coordinates, linear rows first. Quaternions are ``w x y z`` with ``w >= 0``. SI units, radians.

A :class:`Kinematics` object holds Pinocchio work data: use one per thread.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import eigenpy
import numpy as np
import pinocchio as pin

from cdmp.errors import KinematicsError
from cdmp.robot import iiwa14

__all__ = ["Kinematics", "IkInfo"]

_N = iiwa14.N_JOINTS
_FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
# Column sets of the seven 6x6 minors of a 6x7 Jacobian, and their cofactor signs.
_MINOR_COLUMNS = np.array([[j for j in range(_N) if j != i] for i in range(_N)])
_MINOR_SIGNS = np.array([(-1.0) ** i for i in range(_N)])


class IkInfo(NamedTuple):
    """What an IK step (or solve) found.

    Attributes:
        position_error: TCP position error norm at the input configuration [m].
        orientation_error: TCP orientation error angle at the input configuration [rad].
        manipulability: Yoshikawa measure ``sqrt(det(J J^T))`` at the input configuration.
        damping: the damping ``lambda`` used in ``(J J^T + lambda^2 I)`` [-].
        velocity_scale: factor (<= 1) applied to the whole step to respect the velocity limits.
        limited: indices of joints held at a position limit during the step.
        iterations: iterations used (1 for :meth:`Kinematics.ik_step`).
        converged: error within tolerance (:meth:`Kinematics.ik`; for a step, after it the
            error is not known and this says whether the input was already within 1e-4).
    """

    position_error: float
    orientation_error: float
    manipulability: float
    damping: float
    velocity_scale: float
    limited: tuple[int, ...]
    iterations: int = 1
    converged: bool = False


def _quat_to_matrix(quat: Any) -> np.ndarray:
    try:
        if isinstance(quat, np.ndarray) and quat.dtype == np.float64 and quat.shape == (4,):
            w, x, y, z = quat.tolist()  # the hot path (a DMP output slice): one call
        else:
            w, x, y, z = (float(c) for c in quat)
    except (TypeError, ValueError):
        raise KinematicsError(
            f"quaternion must be 4 numbers w x y z, got {quat!r}", value=quat
        ) from None
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not (norm > 1e-9 and math.isfinite(norm)):
        raise KinematicsError(f"quaternion must be finite and non-zero, got {quat!r}", value=quat)
    return pin.Quaternion(w / norm, x / norm, y / norm, z / norm).toRotationMatrix()


def _matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    xyzw = pin.Quaternion(rotation).coeffs()
    quat = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
    if quat[0] < 0.0:
        quat *= -1.0
    return quat


class Kinematics:
    """Pinocchio model of the 7 arm joints (fingers locked), with IK.

    Build with :meth:`from_mjcf`. The joint limits, velocity limits and torque limits are the
    iiwa 14 R820 figures (:mod:`cdmp.robot.iiwa14`).

    Args:
        model: a Pinocchio model of exactly the 7 arm joints.
        tcp_frame: the frame :meth:`fk`, :meth:`jacobian` and IK act on by default.

    Raises:
        KinematicsError: the model is not a 7-joint arm or lacks the TCP frame.
    """

    def __init__(self, model: pin.Model, *, tcp_frame: str = iiwa14.TCP_SITE) -> None:
        if model.nq != _N or model.nv != _N:
            raise KinematicsError(
                f"expected a {_N}-joint arm model, got nq={model.nq}", value=model.nq, allowed=_N
            )
        self._model = model
        self._data = model.createData()
        self._jjt = np.zeros((6, 6))  # the DLS step's J J^T + lam^2 I
        self._llt = eigenpy.LLT(6)  # its Cholesky factorisation, made once per instance
        self._frames: dict[str, int] = {}
        for i, frame in enumerate(model.frames):
            self._frames.setdefault(frame.name, i)
        self._tcp = self._frame_id(tcp_frame)
        self._tcp_name = tcp_frame
        self.q_min = np.array(iiwa14.Q_MIN)
        self.q_max = np.array(iiwa14.Q_MAX)
        self.qd_max = np.array(iiwa14.QD_MAX)
        self.tau_max = np.array(iiwa14.TAU_MAX)
        self.q_home = np.array(iiwa14.Q_HOME)
        for array in (self.q_min, self.q_max, self.qd_max, self.tau_max, self.q_home):
            array.setflags(write=False)
        self._span = self.q_max - self.q_min

    @classmethod
    def from_mjcf(
        cls, path: str | os.PathLike[str] | None = None, *, tcp_frame: str = iiwa14.TCP_SITE
    ) -> Kinematics:
        """Load the arm from an MJCF file with ``pin.buildModelFromMJCF``.

        Finger joints (``finger_left_joint``, ``finger_right_joint``), if present, are locked at
        the ``home`` keyframe's opening (the two fingers move symmetrically, so gravity does
        not depend on the opening).

        Args:
            path: the arm MJCF; default the packaged ``cdmp/robot/assets/iiwa14.xml``.
            tcp_frame: default frame for FK, Jacobian and IK (an MJCF site or body name).

        Raises:
            KinematicsError: missing file, unparsable model, wrong joints, unknown frame.
        """
        mjcf = Path(path) if path is not None else iiwa14.ARM_XML
        if not mjcf.is_file():
            raise KinematicsError(f"no MJCF file at {str(mjcf)!r}", value=str(mjcf))
        try:
            full = pin.buildModelFromMJCF(str(mjcf))
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
            raise KinematicsError(f"cannot load {str(mjcf)!r}: {exc}", value=str(mjcf)) from exc
        names = list(full.names)[1:]
        if tuple(names[:_N]) != iiwa14.ARM_JOINTS:
            raise KinematicsError(
                f"{str(mjcf)!r} must start with the joints {iiwa14.ARM_JOINTS}, has {names}",
                value=names,
                allowed=iiwa14.ARM_JOINTS,
            )
        extra = [name for name in names[_N:] if name not in _FINGER_JOINTS]
        if extra:
            raise KinematicsError(
                f"unexpected joints {extra} in {str(mjcf)!r}", value=extra, allowed=_FINGER_JOINTS
            )
        lock = [full.getJointId(name) for name in names[_N:]]
        model = full
        if lock:
            q_ref = pin.neutral(full)
            for entry in full.referenceConfigurations:
                if entry.key() == "home":
                    q_ref = np.array(entry.data())
            model = pin.buildReducedModel(full, lock, q_ref)
        return cls(model, tcp_frame=tcp_frame)

    # ------------------------------------------------------------------ model facts

    @property
    def model(self) -> pin.Model:
        """The Pinocchio model (7 arm joints)."""
        return self._model

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of the frames (bodies, joints, sites) usable as ``frame=``."""
        return tuple(self._frames)

    @property
    def tcp_frame(self) -> str:
        """The default frame of :meth:`fk`, :meth:`jacobian` and the IK."""
        return self._tcp_name

    def _frame_id(self, frame: str) -> int:
        try:
            return self._frames[frame]
        except (KeyError, TypeError):
            raise KinematicsError(
                f"unknown frame {frame!r}", value=frame, allowed=sorted(self._frames)
            ) from None

    def _config(self, q: Any) -> np.ndarray:
        array = np.asarray(q, dtype=np.float64)
        if array.shape != (_N,):
            raise KinematicsError(
                f"q must have shape ({_N},), got {array.shape}", value=q, allowed=(_N,)
            )
        return array

    # ------------------------------------------------------------------ kinematics, dynamics

    def fk(self, q: Any, frame: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of a frame.

        Args:
            q: joint positions [rad], shape (7,).
            frame: frame name; default the TCP.

        Returns:
            ``(position [m] shape (3,), quaternion w x y z shape (4,))`` in the world frame.

        Raises:
            KinematicsError: bad ``q`` or unknown frame.
        """
        fid = self._tcp if frame is None else self._frame_id(frame)
        pin.forwardKinematics(self._model, self._data, self._config(q))
        placement = pin.updateFramePlacement(self._model, self._data, fid)
        return placement.translation.copy(), _matrix_to_quat(placement.rotation)

    def jacobian(self, q: Any, frame: str | None = None) -> np.ndarray:
        """Frame Jacobian, world-aligned at the frame origin, linear rows then angular, (6, 7).

        Raises:
            KinematicsError: bad ``q`` or unknown frame.
        """
        fid = self._tcp if frame is None else self._frame_id(frame)
        return pin.computeFrameJacobian(
            self._model, self._data, self._config(q), fid, pin.LOCAL_WORLD_ALIGNED
        ).copy()

    def gravity(self, q: Any) -> np.ndarray:
        """Gravity torques g(q) [N*m], shape (7,): what the drives hold at rest (arm + gripper)."""
        return pin.computeGeneralizedGravity(self._model, self._data, self._config(q)).copy()

    def mass_matrix(self, q: Any) -> np.ndarray:
        """Joint-space inertia M(q) [kg*m^2] including the rotor inertia (armature), (7, 7)."""
        upper = pin.crba(self._model, self._data, self._config(q))
        return np.triu(upper) + np.triu(upper, 1).T

    def manipulability(self, q: Any, frame: str | None = None) -> float:
        """Yoshikawa manipulability ``sqrt(det(J J^T))`` of the frame Jacobian [-]."""
        jac = self.jacobian(q, frame)
        return math.sqrt(max(float(np.linalg.det(jac @ jac.T)), 0.0))

    def within_limits(self, q: Any, margin: float = 0.0) -> bool:
        """Whether ``q`` is inside the joint limits shrunk by ``margin`` [rad]."""
        array = self._config(q)
        return bool(np.all(array >= self.q_min + margin) and np.all(array <= self.q_max - margin))

    # ------------------------------------------------------------------ inverse kinematics

    def ik_step(
        self,
        q: Any,
        target_pos: Any,
        target_quat: Any,
        dt: float,
        *,
        q_posture: Any = None,
        gain: float | None = None,
        twist_ff: Any = None,
        posture_gain: float = 2.0,
        limit_gain: float = 10.0,
        limit_zone: float = 0.1,
        limit_margin: float = 0.02,
        velocity_scale: float = 1.0,
        damping_max: float = 0.05,
        manipulability_threshold: float = 0.02,
        frame: str | None = None,
    ) -> tuple[np.ndarray, IkInfo]:
        """One damped least-squares IK step: the next joint setpoint towards a TCP target.

        ``qd = J# (twist_ff + gain * e) + (I - J# J) qd_0`` with ``J# = J^T (J J^T + lambda^2
        I)^-1``, ``e`` the position error and rotation vector ``log(R_target R^T)`` (world
        frame), and ``qd_0 = posture_gain (q_posture - q) + limit_gain (clip(q, zone) - q)``
        (posture and joint-limit avoidance in the null space). ``lambda`` grows as the
        manipulability falls below ``manipulability_threshold``:
        ``lambda = damping_max (1 - w / w_0)``. The step is then scaled as a whole to the
        joint velocity limits, and joints that would cross a position limit (less
        ``limit_margin``) are held at it while the others solve the remaining task.

        Args:
            q: current joint positions [rad], shape (7,).
            target_pos: target TCP position in the world frame [m], shape (3,).
            target_quat: target TCP orientation ``w x y z`` (normalised here), shape (4,).
            dt: step duration [s], > 0.
            q_posture: null-space rest posture [rad]; default the home pose.
            gain: task error feedback gain [1/s]; default ``1/dt`` (full correction per step,
                within the velocity limits).
            twist_ff: target twist ``[vx vy vz wx wy wz]`` (world) [m/s, rad/s] to feed forward.
            posture_gain: null-space gain towards ``q_posture`` [1/s].
            limit_gain: null-space gain pushing joints out of the limit zone [1/s].
            limit_zone: fraction of each joint's range, at each end, where avoidance acts.
            limit_margin: distance [rad] to the joint limits that the result never crosses.
            velocity_scale: fraction (0, 1] of the iiwa velocity limits to respect.
            damping_max: largest damping ``lambda`` (at zero manipulability).
            manipulability_threshold: ``w_0``, below which damping is added.
            frame: the frame to move; default the TCP.

        Returns:
            ``(q_next [rad] shape (7,), info)``.

        Raises:
            KinematicsError: bad shapes, non-finite input, unknown frame, bad ``dt``.
        """
        if not (isinstance(dt, int | float) and dt > 0.0 and math.isfinite(dt)):
            raise KinematicsError(f"dt must be a positive duration in s, got {dt!r}", value=dt)
        if not 0.0 < velocity_scale <= 1.0:
            raise KinematicsError(
                f"velocity_scale must be in (0, 1], got {velocity_scale!r}",
                value=velocity_scale,
                allowed=(0.0, 1.0),
            )
        q = self._config(q)
        alpha = 1.0 if gain is None else min(1.0, gain * dt)
        posture = self.q_home if q_posture is None else self._config(q_posture)
        span = self._span * limit_zone
        zone_push = np.minimum(np.maximum(q, self.q_min + span), self.q_max - span)
        zone_push -= q
        null_dq = posture - q
        null_dq *= posture_gain * dt
        zone_push *= limit_gain * dt
        null_dq += zone_push
        dq_lim = self.qd_max * (velocity_scale * dt)
        lo = self.q_min + limit_margin - q
        hi = self.q_max - limit_margin - q
        np.minimum(np.maximum(lo, -dq_lim, out=lo), dq_lim, out=lo)
        np.minimum(np.maximum(hi, -dq_lim, out=hi), dq_lim, out=hi)
        feed = None if twist_ff is None else self._vector(twist_ff, 6, "twist_ff") * dt
        dq, info = self._solve(
            q,
            target_pos,
            target_quat,
            alpha,
            feed,
            null_dq,
            dq_lim,
            lo,
            hi,
            damping_max,
            manipulability_threshold,
            frame,
        )
        dq += q
        return dq, info

    def ik(
        self,
        q_init: Any,
        target_pos: Any,
        target_quat: Any,
        *,
        q_posture: Any = None,
        tol_position: float = 1e-4,
        tol_orientation: float = 1e-4,
        max_iterations: int = 300,
        restarts: int = 8,
        seed: int = 0,
        max_step: float = 0.2,
        posture_gain: float = 0.05,
        limit_margin: float = 0.02,
        damping_max: float = 0.05,
        manipulability_threshold: float = 0.02,
        frame: str | None = None,
    ) -> tuple[np.ndarray, IkInfo]:
        """Iterate damped least-squares steps until the TCP reaches the target.

        Same law as :meth:`ik_step` with a full correction per iteration, each joint moving at
        most ``max_step`` per iteration (the whole step scaled), within the joint limits less
        ``limit_margin``; the singularity damping also shrinks with the error (below 1 cm /
        0.01 rad) so the last iterations converge fast. A redundant arm's DLS can stall in a
        local minimum (typically a joint pinned at a limit); then the solve restarts from
        random configurations (reproducible: ``seed``), up to ``restarts`` times.

        Args:
            q_init: start configuration [rad], shape (7,), within the joint limits.
            target_pos: target position in the world frame [m], shape (3,).
            target_quat: target orientation ``w x y z``, shape (4,).
            q_posture: null-space rest posture [rad]; default ``q_init``.
            tol_position: position tolerance [m].
            tol_orientation: orientation tolerance [rad].
            max_iterations: iteration budget per attempt.
            restarts: random restarts after the attempt from ``q_init``.
            seed: seed of the restart configurations.
            max_step: largest joint change per iteration [rad].
            posture_gain: fraction of the posture error corrected per iteration (null space).
            limit_margin: distance [rad] to the joint limits the solution keeps.
            damping_max: largest damping ``lambda``.
            manipulability_threshold: ``w_0`` of the adaptive damping.
            frame: the frame to place; default the TCP.

        Returns:
            ``(q [rad] shape (7,), info)``: ``info.converged`` is True, ``info.iterations`` counts
            every iteration of every attempt, the errors are the final ones.

        Raises:
            KinematicsError: no convergence (``value`` holds the best configuration found), or
                bad input.
        """
        q0 = self._config(q_init).copy()
        if not self.within_limits(q0):
            raise KinematicsError(
                f"q_init {q0.tolist()} is outside the joint limits",
                value=q0.tolist(),
                allowed=(self.q_min.tolist(), self.q_max.tolist()),
            )
        posture = q0.copy() if q_posture is None else self._config(q_posture)
        step_lim = np.full(_N, float(max_step))
        rng = np.random.default_rng(seed)
        best_q, best_err, best_info = q0.copy(), math.inf, None
        used = 0
        for attempt in range(restarts + 1):
            q = q0.copy() if attempt == 0 else rng.uniform(self.q_min * 0.9, self.q_max * 0.9)
            for _ in range(max_iterations):
                lo = np.clip(self.q_min + limit_margin - q, -step_lim, step_lim)
                hi = np.clip(self.q_max - limit_margin - q, -step_lim, step_lim)
                dq, info = self._solve(
                    q,
                    target_pos,
                    target_quat,
                    1.0,
                    None,
                    posture_gain * (posture - q),
                    step_lim,
                    lo,
                    hi,
                    damping_max,
                    manipulability_threshold,
                    frame,
                    0.01,
                )
                used += 1
                err = info.position_error + 0.1 * info.orientation_error
                if err < best_err:
                    best_q, best_err, best_info = q.copy(), err, info
                if (
                    info.position_error <= tol_position
                    and info.orientation_error <= tol_orientation
                ):
                    return q, info._replace(iterations=used, converged=True)
                q = q + dq
        assert best_info is not None
        raise KinematicsError(
            f"IK did not converge in {restarts + 1} attempts of {max_iterations} iterations: "
            f"best position error {best_info.position_error:.2e} m, orientation error "
            f"{best_info.orientation_error:.2e} rad",
            value=best_q.tolist(),
            allowed=(tol_position, tol_orientation),
        )

    def _vector(self, value: Any, size: int, what: str) -> np.ndarray:
        array = np.asarray(value, dtype=np.float64)
        if array.shape != (size,):
            raise KinematicsError(
                f"{what} must have shape ({size},), got {array.shape}", value=value, allowed=(size,)
            )
        return array

    def _solve(
        self,
        q: np.ndarray,
        target_pos: Any,
        target_quat: Any,
        alpha: float,
        feed: np.ndarray | None,
        null_dq: np.ndarray,
        dq_lim: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        damping_max: float,
        threshold: float,
        frame: str | None,
        damping_error_scale: float = 0.0,
    ) -> tuple[np.ndarray, IkInfo]:
        """Joint step ``dq`` for one DLS iteration (see :meth:`ik_step`) within ``[lo, hi]``.

        ``damping_error_scale`` > 0 shrinks the damping with the error (``lambda *
        min(1, |e| / damping_error_scale)``, Levenberg-Marquardt style) so a solve converges
        quadratically at the end even near a singularity.
        """
        model, data = self._model, self._data
        fid = self._tcp if frame is None else self._frame_id(frame)
        target_p = self._vector(target_pos, 3, "target_pos")
        target_r = _quat_to_matrix(target_quat)
        if not math.isfinite(float(q.sum()) + float(target_p.sum())):
            raise KinematicsError(
                f"q and target_pos must be finite, got {q.tolist()}, {target_p.tolist()}",
                value=(q.tolist(), target_p.tolist()),
            )

        pin.computeJointJacobians(model, data, q)
        placement = pin.updateFramePlacement(model, data, fid)
        jac = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        err = np.empty(6)
        np.subtract(target_p, placement.translation, out=err[:3])
        err[3:] = pin.log3(target_r @ placement.rotation.T)
        pos_err = math.sqrt(float(err[:3] @ err[:3]))
        rot_err = math.sqrt(float(err[3:] @ err[3:]))
        err *= alpha
        if feed is not None:
            err += feed

        # The kernel of the 6x7 Jacobian is spanned by its signed 6x6 minors (a generalised
        # cross product), whose norm is sqrt(det(J J^T)) (Cauchy-Binet): the exact null space
        # direction and Yoshikawa's manipulability in one batched determinant.
        kernel = np.linalg.det(jac[:, _MINOR_COLUMNS].transpose(1, 0, 2))
        kernel *= _MINOR_SIGNS
        w2 = float(kernel @ kernel)
        w = math.sqrt(w2)
        lam = damping_max * (1.0 - w / threshold) if w < threshold else 0.0
        if damping_error_scale > 0.0:
            lam *= min(1.0, (pos_err + rot_err) / damping_error_scale)
        lam = max(lam, 1e-4)

        a = np.matmul(jac, jac.T, out=self._jjt)
        a.flat[::7] += lam * lam
        # J J^T + lam^2 I (lam >= 1e-4) is symmetric positive definite: Eigen's Cholesky
        # (eigenpy, Pinocchio's own binding), 5x cheaper than numpy's general solve at 6x6
        llt = self._llt
        llt.compute(a)
        dq = jac.T @ llt.solve(err)
        if w2 > 1e-18:  # exact null-space motion (posture, limit avoidance)
            dq += kernel * (float(kernel @ null_dq) / w2)
        scale = 1.0
        ratio = float((np.abs(dq) / dq_lim).max())
        if ratio > 1.0:  # whole-step scaling to the velocity (step) limits keeps the direction
            scale = 1.0 / ratio
            dq *= scale
        over = (dq < lo) | (dq > hi)
        limited: tuple[int, ...] = ()
        if over.any():
            dq, scale, limited = self._hold_at_limits(
                jac, err, lam, dq, over, dq_lim, lo, hi, scale
            )
        converged = pos_err <= 1e-4 and rot_err <= 1e-4
        return dq, IkInfo(pos_err, rot_err, w, lam, scale, limited, 1, converged)

    @staticmethod
    def _hold_at_limits(
        jac: np.ndarray,
        task: np.ndarray,
        lam: float,
        dq: np.ndarray,
        over: np.ndarray,
        dq_lim: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        scale: float,
    ) -> tuple[np.ndarray, float, tuple[int, ...]]:
        """Hold the joints that would cross ``[lo, hi]`` there; re-solve the task with the rest."""
        free = ~over
        dq_fixed = np.zeros(_N)
        dq_fixed[over] = np.minimum(np.maximum(dq[over], lo[over]), hi[over])
        for _ in range(_N):
            jac_free = jac * free
            a = jac_free @ jac_free.T
            a.flat[::7] += lam * lam
            dq = jac_free.T @ np.linalg.solve(a, task - jac @ dq_fixed)
            ratio = float(np.max(np.abs(dq) / dq_lim))
            if ratio > 1.0:
                scale = min(scale, 1.0 / ratio)
                dq *= 1.0 / ratio
            dq += dq_fixed
            over = free & ((dq < lo) | (dq > hi))
            if not over.any():
                break
            dq_fixed[over] = np.minimum(np.maximum(dq[over], lo[over]), hi[over])
            free &= ~over
        dq = np.minimum(np.maximum(dq, lo), hi)
        return dq, scale, tuple(int(i) for i in np.flatnonzero(~free))

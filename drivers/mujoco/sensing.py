"""The iiwa's joint torque sensing and external torque estimate, as a sensor model for the sim.

The real LBR iiwa measures the torque at each joint's output with a strain-gauge sensor and
estimates the external joint torque as ``tau_ext = tau_model(q, qd, qdd) - tau_sensor``, the
model being the controller's own rigid-body dynamics; its TCP wrench comes from that estimate
through the Jacobian. What the simulator knows exactly, the real estimate gets wrong in five
ways, each modelled here per joint i (A1..A7), every physics step (1 ms):

- **white noise** of the sensor: ``n_i ~ N(0, noise_i^2)`` [N m], drawn each step;
- **bias**: a constant offset ``b_i ~ N(0, bias_i^2)`` (clipped to 3 sigma) drawn once per
  seed, what is left after the robot's zeroing;
- **drift**: an Ornstein-Uhlenbeck process ``x_i`` with stationary standard deviation
  ``drift_i`` [N m] and correlation time ``drift_time`` [s] (temperature, sensor creep),
  started from its stationary distribution;
- **model error**: the estimator's link masses and inertias are off by a relative error
  ``e_l ~ N(0, mass_error^2)`` per arm body l (link1..link7, gripper, fingers; clipped to
  3 sigma). Its inertial and Coriolis torques are then off by ``sum_l e_l tau_l(q, qd, qdd)``,
  computed exactly by one recursive Newton-Euler pass over a copy of the scene whose body
  masses and inertias are ``e_l m_l``, ``e_l I_l`` and whose gravity is zero (the dynamics
  are linear in the inertial parameters). The gravity model is taken as calibrated: its
  residual at rest is part of the bias. So the estimate shows dynamic residuals in free
  motion that grow with the acceleration;
- **unmodelled joint friction**: ``-friction_i tanh(qd_i / friction_velocity)`` [N m], the
  part of the output-side friction the estimator's model misses (it opposes the motion, so
  it reads like an environment that resists it). It is a sensing error only: the simulated
  joints do not feel it;

and the sum passes the controller's **first-order low-pass** (cut-off ``cutoff`` [Hz], the
discrete ``y += a (x - y)``, ``a = 1 - exp(-2 pi cutoff dt)``), which also filters (and
delays) the true external torque, as a momentum observer does::

    x_i   = tau_ext_true_i + model_error_i - friction_i tanh(qd_i / v) + b_i + x_drift_i + n_i
    y_i  += a (x_i - y_i)                                       (the published tau_ext)

The numbers, where they come from and which are assumptions: ``drivers/mujoco/SENSING.md``.
The parameters and their defaults live in the cell file's ``sensing`` section
(:class:`cdmp.config.SensingConfig`), the one place they are configured.

Frames and units: joint space of the arm, SI (N m, rad/s, s). Not thread safe; allocation-free
per step (every buffer is preallocated, the random numbers are drawn into them).
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np

from cdmp.config import SensingConfig
from cdmp.errors import DriverError
from cdmp.robot import iiwa14

__all__ = ["TorqueSensing", "ARM_BODIES"]

_N = iiwa14.N_JOINTS
ARM_BODIES = ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "gripper",
              "finger_left", "finger_right")
"""The bodies whose inertial parameters the estimator's model gets wrong (those present)."""
_CLIP = 3.0  # drawn bias and mass errors are clipped to this many standard deviations


class TorqueSensing:
    """The sensor model: the exact external joint torque in, the iiwa-like estimate out.

    Args:
        config: the model's parameters (the cell file's ``sensing`` section); ``ideal`` is not
            looked at here: an ideal sim simply has no sensing model.
        model: the compiled scene the simulator steps (copied, never modified).
        data: the simulator's data (read after each step: ``qpos``, ``qvel``, ``qacc``).

    Raises:
        DriverError: the scene has none of :data:`ARM_BODIES`.
    """

    def __init__(self, config: SensingConfig, model: mujoco.MjModel,
                 data: mujoco.MjData) -> None:
        self._config = config
        self._dt = float(model.opt.timestep)
        self._src = (data.qpos, data.qvel, data.qacc)  # views, fixed for the data's life
        self._qd = data.qvel[:_N]
        self._rng = np.random.default_rng(config.seed)
        rng = self._rng
        self._noise = np.array(config.noise)
        self._bias = np.clip(rng.standard_normal(_N), -_CLIP, _CLIP) * np.array(config.bias)
        drift = np.array(config.drift)
        self._drift_a = math.exp(-self._dt / config.drift_time)
        self._drift_b = drift * math.sqrt(1.0 - self._drift_a ** 2)  # keeps the std at drift
        self._drift = rng.standard_normal(_N) * drift  # started stationary
        self._friction = np.array(config.friction)
        self._inv_v = 1.0 / config.friction_velocity
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * config.cutoff * self._dt)

        # The estimator's model error as a model of its own: masses e_l m_l, no gravity.
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in
                 range(model.nbody)]
        arm = [names.index(b) for b in ARM_BODIES if b in names]
        if not arm:
            raise DriverError("the scene has none of the arm bodies the sensing model needs",
                              value=sorted(filter(None, names)), allowed=ARM_BODIES)
        scale = np.zeros(model.nbody)
        scale[arm] = np.clip(rng.standard_normal(len(arm)), -_CLIP, _CLIP) * config.mass_error
        self._mass_error = {names[i]: float(scale[i]) for i in arm}
        em = copy.copy(model)
        em.body_mass[:] = model.body_mass * scale
        em.body_inertia[:] = model.body_inertia * scale[:, None]
        em.opt.gravity[:] = 0.0
        self._em = em
        self._ed = mujoco.MjData(em)
        self._qpos, self._qvel, self._qacc = self._ed.qpos, self._ed.qvel, self._ed.qacc
        self._rne = np.zeros(em.nv)

        # Preallocated work buffers and the filter's state.
        self._x = np.zeros(_N)
        self._w = np.zeros(_N)
        self._model_error = np.zeros(_N)
        self._out = np.zeros(_N)
        self._fresh = True  # the filter starts at its first input (no start-up transient)

    # ------------------------------------------------------------------ read-only

    @property
    def config(self) -> SensingConfig:
        """The parameters this model was built from."""
        return self._config

    @property
    def bias(self) -> np.ndarray:
        """The constant offset drawn for this seed [N m], shape (7,) (a copy)."""
        return self._bias.copy()

    @property
    def drift(self) -> np.ndarray:
        """The drift's present value [N m], shape (7,) (a copy)."""
        return self._drift.copy()

    @property
    def mass_error(self) -> dict[str, float]:
        """The estimator's relative mass and inertia error of each arm body [-]."""
        return dict(self._mass_error)

    @property
    def model_error(self) -> np.ndarray:
        """The last step's inertial and Coriolis torque error of the estimator [N m] (a copy)."""
        return self._model_error.copy()

    @property
    def alpha(self) -> float:
        """The low-pass's gain per step ``1 - exp(-2 pi cutoff dt)`` [-]."""
        return self._alpha

    # ------------------------------------------------------------------ stepping

    def reset(self, seed: int | None = None) -> None:
        """Restart the filter at the next input (after a teleport of the simulated arm); the
        bias, the drift and the random stream carry on, as the real sensors' would. With
        ``seed`` (an int >= 0) the noise's random stream starts again from ``[config seed,
        seed]`` and the drift is drawn from its stationary distribution again: what the
        sensors read from here on no longer depends on how long the simulation ran before
        (a lockstep case replays exactly); the bias and the model's mass errors stay."""
        self._fresh = True
        if seed is not None:
            self._rng = np.random.default_rng([self._config.seed, seed])
            self._drift = self._rng.standard_normal(_N) * np.array(self._config.drift)

    def update(self, tau_ext_true: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """One step: the estimate of this step's external joint torque, from the state in the
        simulator's data after the step.

        Args:
            tau_ext_true: the exact external joint torque of the step [N m], shape (7,).
            out: where to write the estimate [N m], shape (7,); default an internal buffer
                (overwritten next step).

        Returns:
            ``out`` (or the internal buffer) holding the filtered estimate [N m].
        """
        em, ed = self._em, self._ed
        qpos, qvel, qacc = self._src
        self._qpos[:] = qpos
        self._qvel[:] = qvel
        self._qacc[:] = qacc
        mujoco.mj_kinematics(em, ed)
        mujoco.mj_comPos(em, ed)
        mujoco.mj_comVel(em, ed)
        mujoco.mj_rne(em, ed, 1, self._rne)
        x, w = self._x, self._w
        self._model_error[:] = self._rne[:_N]
        np.add(tau_ext_true, self._model_error, out=x)
        np.multiply(self._qd, self._inv_v, out=w)
        np.tanh(w, out=w)
        w *= self._friction
        x -= w
        x += self._bias
        self._rng.standard_normal(out=w)  # the drift's increment
        w *= self._drift_b
        self._drift *= self._drift_a
        self._drift += w
        x += self._drift
        self._rng.standard_normal(out=w)  # the white noise
        w *= self._noise
        x += w
        y = self._out
        if self._fresh:
            y[:] = x
            self._fresh = False
        else:
            x -= y
            x *= self._alpha
            y += x
        if out is None:
            return y
        out[:] = y
        return out

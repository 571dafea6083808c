"""Feed-forward torque of the commanded motion: Pinocchio's inverse dynamics plus the damping of
the commanded velocity, checked against the MuJoCo sim's joint impedance and through the core."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from drivers.mujoco.sim import IiwaSim
from generator import fit
from generator.feedforward import FF_FRACTION, FeedForward
from generator.machine import DEFAULT_DAMPING, DEFAULT_STIFFNESS

Q0 = np.array(iiwa14.Q_HOME)
DQ = np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.2, 0.3])  # [rad]


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def reach():
    """2 s minimum-jerk joint reach (TCP peak about 0.26 m/s)."""
    t = np.linspace(0.0, 2.0, 2001)
    u = t / 2.0
    return fit(t, Q0 + np.outer(10 * u**3 - 15 * u**4 + 6 * u**5, DQ))


def _tracking_rmse(kin, reach, feedforward: bool) -> float:
    """TCP RMSE [m] of the sim following the runner's joint setpoints at Table 5.6 stiffness."""
    with IiwaSim.load() as sim:
        sim.reset(Q0.tolist())
        runner = reach.runner()
        ff = FeedForward(kin, Q0)
        err = []
        for _ in range(2500):
            q_des, _, _ = runner.step(sim.timestep)
            tau = ff.step(q_des, sim.timestep, DEFAULT_STIFFNESS, DEFAULT_DAMPING)
            sim.step(q_des, DEFAULT_STIFFNESS, DEFAULT_DAMPING, tau if feedforward else None)
            err.append(np.linalg.norm(kin.fk(sim.q)[0] - kin.fk(q_des)[0]))
    return float(np.sqrt(np.mean(np.square(err))))


def test_feedforward_tracks_within_a_millimetre_at_table_5_6_stiffness(kin, reach):
    without = _tracking_rmse(kin, reach, False)
    with_ff = _tracking_rmse(kin, reach, True)
    assert without > 0.01  # the damping of the absolute velocity alone lags it by cm
    assert with_ff < 1e-3, with_ff


def test_feedforward_is_the_inverse_dynamics_of_the_setpoints(kin):
    dt = 0.001
    ff = FeedForward(kin, Q0)
    qs = [Q0 + DQ * (0.5 * (i * dt) ** 2) for i in range(1, 4)]  # qdd = DQ
    for q in qs:
        tau = ff.step(q, dt, DEFAULT_STIFFNESS, DEFAULT_DAMPING).copy()
    qd = (qs[2] - qs[1]) / dt
    qdd = (qd - (qs[1] - qs[0]) / dt) / dt
    m, d = kin.model, kin.model.createData()
    mdiag = np.diag(kin.mass_matrix(qs[2]))
    want = (pin.rnea(m, d, qs[2], qd, qdd) - kin.gravity(qs[2])
            + 2 * DEFAULT_DAMPING * np.sqrt(DEFAULT_STIFFNESS * mdiag) * qd)
    np.testing.assert_allclose(tau, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(qdd, DQ, rtol=1e-6)
    jump = ff.step(Q0 + 0.5, dt, DEFAULT_STIFFNESS, DEFAULT_DAMPING)  # a setpoint jump
    assert np.all(np.abs(jump) <= FF_FRACTION * np.asarray(iiwa14.TAU_MAX))  # clipped

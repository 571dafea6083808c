"""The sim's sensor model (drivers.mujoco.sensing): each error source measured against its
configured figure, the low-pass's step response, seeded reproducibility, ideal = exact, and a
model error that grows with the acceleration; on the real scene model and the real sim."""

from __future__ import annotations

import copy
import dataclasses
import math

import mujoco
import numpy as np
import pytest

from cdmp.config import SensingConfig
from cdmp.errors import ConfigError
from cdmp.robot import iiwa14
from drivers.mujoco.sensing import TorqueSensing
from drivers.mujoco.sim import IiwaSim

Z7 = (0.0,) * 7
QUIET = SensingConfig(noise=Z7, bias=Z7, drift=Z7, mass_error=0.0, friction=Z7)
"""Every error source off: only the low-pass is left."""
K = np.array(iiwa14.AUTONOMOUS_STIFFNESS)
READY = np.array([0.0, 0.3, 0.0, -1.4, 0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(iiwa14.SCENE_XML))


def _at_rest(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    data.qvel[:] = 0.0
    data.qacc[:] = 0.0
    return data


def _series(sensing: TorqueSensing, n: int, tau: np.ndarray | None = None) -> np.ndarray:
    tau = np.zeros(7) if tau is None else tau
    return np.array([sensing.update(tau).copy() for _ in range(n)])


def test_white_noise_after_the_low_pass_has_the_configured_level(model):
    noise = np.array([0.4, 0.4, 0.3, 0.3, 0.2, 0.1, 0.1])
    for cutoff in (10.0, 200.0):
        s = TorqueSensing(dataclasses.replace(QUIET, noise=tuple(noise), cutoff=cutoff, seed=5),
                          model, _at_rest(model))
        y = _series(s, 40_000)[1000:]
        a = s.alpha
        want = noise * math.sqrt(a / (2.0 - a))  # a first-order low-pass of white noise
        assert a == pytest.approx(1.0 - math.exp(-2 * math.pi * cutoff * 1e-3))
        np.testing.assert_allclose(y.std(axis=0), want, rtol=0.10)
        np.testing.assert_allclose(y.mean(axis=0), 0.0, atol=0.2 * want.max())


def test_bias_is_constant_drawn_per_seed_with_the_configured_spread(model):
    sigma = np.array([0.2, 0.2, 0.15, 0.15, 0.1, 0.05, 0.05])
    cfg = dataclasses.replace(QUIET, bias=tuple(sigma))
    s = TorqueSensing(cfg, model, _at_rest(model))
    y = _series(s, 200)
    np.testing.assert_allclose(y, np.broadcast_to(s.bias, y.shape), atol=1e-12)  # constant
    draws = np.array([TorqueSensing(dataclasses.replace(cfg, seed=k), model,
                                    _at_rest(model)).bias for k in range(300)])
    assert np.all(np.abs(draws) <= 3.0 * sigma + 1e-12)  # clipped at 3 sigma
    np.testing.assert_allclose(draws.std(axis=0), sigma, rtol=0.2)
    np.testing.assert_allclose(draws.mean(axis=0), 0.0, atol=0.25 * sigma.max())


def test_drift_is_an_ornstein_uhlenbeck_process_of_the_configured_spread_and_time(model):
    sigma, tc = np.array([0.1, 0.1, 0.08, 0.08, 0.05, 0.03, 0.03]), 0.1
    s = TorqueSensing(dataclasses.replace(QUIET, drift=tuple(sigma), drift_time=tc, seed=2),
                      model, _at_rest(model))
    drift = np.empty((30_000, 7))
    for i in range(len(drift)):
        s.update(np.zeros(7))
        drift[i] = s.drift
    np.testing.assert_allclose(drift.std(axis=0), sigma, rtol=0.2)
    lag = round(tc / 1e-3)  # one correlation time: autocorrelation exp(-1)
    x = drift / sigma
    rho = np.mean([np.corrcoef(x[:-lag, j], x[lag:, j])[0, 1] for j in range(7)])
    assert rho == pytest.approx(math.exp(-1.0), abs=0.1)
    steps = np.diff(x, axis=0)  # the increments of a 1 ms step: small, as the process is slow
    assert steps.std() == pytest.approx(math.sqrt(1.0 - math.exp(-2e-3 / tc)), rel=0.05)


def test_the_low_pass_step_response_is_first_order_at_the_cutoff(model):
    cutoff = 10.0
    s = TorqueSensing(dataclasses.replace(QUIET, cutoff=cutoff), model, _at_rest(model))
    s.update(np.zeros(7))  # the filter starts at its first input: 0
    step = np.arange(1.0, 8.0)
    y = _series(s, 200, step)
    a = s.alpha
    n = np.arange(1, 201)[:, None]
    np.testing.assert_allclose(y, step * (1.0 - (1.0 - a) ** n), rtol=1e-12)
    tau = round(1.0 / (2 * math.pi * cutoff) / 1e-3)  # one time constant: 16 steps
    assert y[tau - 1, 0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)
    s.reset()  # after a reset the next input is taken as it is (no transient)
    np.testing.assert_array_equal(s.update(-step), -step)


def test_unmodelled_friction_opposes_the_joint_motion(model):
    fric = np.array([0.1, 0.1, 0.08, 0.08, 0.04, 0.02, 0.02])
    data = _at_rest(model)
    s = TorqueSensing(dataclasses.replace(QUIET, friction=tuple(fric)), model, data)
    qd = np.array([0.5, -0.5, 0.2, -0.2, 1.0, -1.0, 0.01])
    data.qvel[:7] = qd
    y = s.update(np.zeros(7))
    np.testing.assert_allclose(y, -fric * np.tanh(qd / 0.02), rtol=1e-12)
    assert np.all(np.sign(y) == -np.sign(qd))


def test_the_model_error_is_the_wrong_mass_estimator_minus_the_true_dynamics(model):
    data = _at_rest(model)
    rng = np.random.default_rng(4)
    data.qpos[:7] = READY + rng.uniform(-0.3, 0.3, 7)
    data.qvel[:7] = rng.normal(0.0, 1.0, 7)
    data.qacc[:7] = rng.normal(0.0, 3.0, 7)
    s = TorqueSensing(dataclasses.replace(QUIET, mass_error=0.1, seed=9), model, data)
    y = s.update(np.zeros(7))

    def rne(scale: np.ndarray) -> np.ndarray:  # inertial + Coriolis torques, no gravity
        m = copy.copy(model)
        m.body_mass[:] = model.body_mass * scale
        m.body_inertia[:] = model.body_inertia * scale[:, None]
        m.opt.gravity[:] = 0.0
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:], d.qacc[:] = data.qpos, data.qvel, data.qacc
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        out = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, out)
        return out[:7]

    scale = np.ones(model.nbody)
    for name, e in s.mass_error.items():
        scale[model.body(name).id] += e
    assert s.mass_error and any(abs(e) > 0.01 for e in s.mass_error.values())
    np.testing.assert_allclose(y, rne(scale) - rne(np.ones(model.nbody)), atol=1e-9)
    assert np.abs(y).max() > 0.01


def _reach(sensing: SensingConfig | None, duration: float,
           settle: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A minimum-jerk reach of ``duration`` [s]: the estimate's error from the true external
    torque, and the joint positions, every step."""
    sim = IiwaSim.load(sensing=sensing)
    sim.reset(READY)
    goal = READY + np.array([0.6, -0.3, 0.4, 0.4, -0.4, 0.3, 0.5])
    err, qs = [], []
    for i in range(round((duration + settle) / sim.timestep)):
        u = min(i * sim.timestep / duration, 1.0)
        sim.step(READY + (goal - READY) * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5), K, 0.9)
        err.append(sim.tau_ext - sim.tau_ext_true)
        qs.append(sim.q)
    sim.close()
    return np.array(err), np.array(qs)


def test_free_motion_residual_grows_with_the_acceleration():
    cfg = dataclasses.replace(QUIET, mass_error=0.1, seed=3)
    slow, _ = _reach(cfg, 2.0)
    fast, _ = _reach(cfg, 1.0, settle=1.5)  # twice as fast: four times the acceleration
    rms_slow, rms_fast = (float(np.sqrt(np.mean(e[:2000] ** 2))) for e in (slow, fast))
    assert rms_fast > 2.5 * rms_slow > 0.0
    assert np.abs(fast[-50:]).max() < 0.05 * np.abs(fast).max()  # at rest again: no residual


def test_ideal_is_exact_and_the_model_never_changes_the_physics():
    ideal_err, q_ideal = _reach(SensingConfig(ideal=True), 1.0)
    none_err, q_none = _reach(None, 1.0)
    noisy_err, q_noisy = _reach(SensingConfig(seed=1), 1.0)
    assert np.abs(ideal_err).max() == 0.0 and np.abs(none_err).max() == 0.0
    np.testing.assert_array_equal(q_noisy, q_ideal)  # sensing only reads the physics
    np.testing.assert_array_equal(q_none, q_ideal)
    assert np.abs(noisy_err).max() > 0.01


def test_a_seed_reproduces_the_estimate_and_another_seed_does_not():
    a, _ = _reach(SensingConfig(seed=7), 0.5)
    b, _ = _reach(SensingConfig(seed=7), 0.5)
    c, _ = _reach(SensingConfig(seed=8), 0.5)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_a_real_push_is_still_measured_through_the_noise():
    with IiwaSim.load(sensing=SensingConfig(seed=11)) as sim:
        sim.reset(READY)
        push = np.array([0.0, 0.0, -20.0, 0.0, 0.0, 0.0])  # 20 N down on the TCP
        sim.apply_wrench("tcp", push)
        forces = []
        for _ in range(1500):
            sim.step(READY, K, 0.9)
            forces.append((sim.wrench_tcp[:3], sim.wrench_tcp_true[:3]))
        est, true = (np.array(f)[-500:] for f in zip(*forces, strict=True))
        np.testing.assert_allclose(true.mean(axis=0), push[:3], atol=0.3)  # the force on the arm
        assert np.abs(est.mean(axis=0) - true.mean(axis=0)).max() < 3.0
        assert np.linalg.norm(est, axis=1).min() > 15.0


def test_bad_sensing_values_are_config_errors_naming_the_key():
    for bad, key in ((dict(cutoff=0.0), "sensing.cutoff"), (dict(noise=(0.1,) * 6),
                     "sensing.noise"), (dict(mass_error=-0.1), "sensing.mass_error"),
                     (dict(friction_velocity=0.0), "sensing.friction_velocity"),
                     (dict(seed=-1), "sensing.seed")):
        with pytest.raises(ConfigError) as e:
            SensingConfig(**bad)
        assert str(e.value).startswith(key)


def test_a_reset_with_a_seed_replays_the_noise_and_keeps_the_bias(model):
    """After ``reset(seed)`` what the sensors read no longer depends on how long they ran
    before (a lockstep case replays): two models that ran 300 and 1700 steps read the same
    series after the same reset seed, another seed reads another, and the bias stays."""
    cfg = SensingConfig(seed=11)
    a = TorqueSensing(cfg, model, _at_rest(model))
    b = TorqueSensing(cfg, model, _at_rest(model))
    bias = a.bias
    _series(a, 300)
    _series(b, 1700)
    a.reset(4)
    b.reset(4)
    ya, yb = _series(a, 500), _series(b, 500)
    np.testing.assert_array_equal(ya, yb)
    np.testing.assert_array_equal(a.bias, bias)
    b.reset(5)
    a.reset(4)
    assert np.abs(_series(a, 500) - _series(b, 500)).max() > 1e-3
    # no seed: the stream carries on from where it was (a: 500 draws after reset(4))
    c = TorqueSensing(cfg, model, _at_rest(model))
    c.reset(4)
    _series(c, 500)
    a.reset()
    c.reset()
    np.testing.assert_array_equal(_series(a, 200), _series(c, 200))
    a.reset()
    c.reset(4)  # ...unlike a seeded one
    assert np.abs(_series(a, 200) - _series(c, 200)).max() > 1e-3


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_a_reset_refuses_a_bad_sensing_seed_and_leaves_the_sim_alone(bad):
    from cdmp.errors import SimError
    sim = IiwaSim.load(sensing=SensingConfig(seed=2))
    sim.step(sim.q, K, np.full(7, 0.7))
    t = sim.time
    with pytest.raises(SimError, match="sensing_seed"):
        sim.reset(sensing_seed=bad)
    assert sim.time == t  # not reset
    sim.reset(sensing_seed=3)
    assert sim.time == 0.0

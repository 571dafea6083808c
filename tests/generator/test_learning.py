"""Learning: reproduction, noise, regressors, several demonstrations, errors."""

from __future__ import annotations

import numpy as np
import pytest
from dmp_testdata import GROUPS, reach_demo

from cdmp.errors import DmpError
from generator import fit, fit_many
from generator.canonical import decay_rate
from generator.forcing import Basis
from generator.preprocess import central_differences, normalize
from generator.regression import (
    forcing_targets,
    lwr_weights,
    ridge_banded,
    ridge_weights,
    solve_normal,
)
from generator.transformation import forcing_target

# Stated tolerances: the Euler rollout at the demonstration's rate reproduces a smooth
# thesis-size demonstration to a fraction of a millimetre / milliradian.
SMOOTH_RMSE = {"joints": 2e-4, "position": 2e-4, "quaternion": 3e-4}


def _group_rmse(p, name):
    sl = p.layout.group(name).dof
    return float(p.rmse[sl].max())


def test_smooth_thesis_demo_is_reproduced(thesis_primitive, thesis_demo):
    p = thesis_primitive
    for name, tol in SMOOTH_RMSE.items():
        assert _group_rmse(p, name) < tol, name
    # the stored RMSE is what a rollout at the demo's rate gives
    t, y = thesis_demo
    r = p.rollout()
    assert r.y.shape == y.shape
    np.testing.assert_allclose(np.sqrt(np.mean((r.y - y) ** 2, axis=0)), p.rmse, rtol=1e-6,
                               atol=1e-12)
    assert p.n_demos == 1 and p.duration == pytest.approx(6.75) and p.dt == pytest.approx(1e-3)
    np.testing.assert_allclose(p.start, y[0])
    np.testing.assert_allclose(p.goal, y[-1])


def test_noisy_demo_is_reproduced_with_the_lowpass(thesis_demo):
    t, y = thesis_demo
    noisy = y.copy()
    noisy[:, :10] += np.random.default_rng(0).normal(scale=1e-3, size=(len(t), 10))
    p = fit(t, noisy, groups=GROUPS, lowpass=5.0)
    assert p.rmse[:10].max() < 1.3e-3  # within the noise (sigma 1e-3) of the recording
    clean = np.sqrt(np.mean((p.rollout().y - y) ** 2, axis=0))
    assert clean[:10].max() < 5e-4  # and closer than that to the clean motion
    raw = fit(t, noisy, groups=GROUPS)
    assert raw.rmse[:10].mean() > 3 * p.rmse[:10].mean()  # differentiating noise hurts


def test_ridge_is_more_accurate_than_lwr(thesis_demo):
    """The measurement behind the default regressor."""
    t, y = thesis_demo
    ridge = fit(t, y, groups=GROUPS)
    for overlap in (0.1, 0.2, 0.5):
        lwr = fit(t, y, groups=GROUPS, regressor="lwr", overlap=overlap)
        assert ridge.rmse.mean() * 3 < lwr.rmse.mean()
    assert lwr.regressor == "lwr"


def test_lwr_is_eq_3_12():
    rng = np.random.default_rng(0)
    psi, s, f = rng.random((40, 5)), rng.random(40), rng.normal(size=(40, 2))
    w = lwr_weights(psi, s, f)
    for i in range(5):
        for j in range(2):
            gam = np.diag(psi[:, i])
            assert w[i, j] == pytest.approx((s @ gam @ f[:, j]) / (s @ gam @ s))


def test_banded_ridge_equals_dense_ridge():
    alpha = decay_rate(6.75, 0.01)
    basis = Basis.in_time(50, alpha, 6.75)
    s = np.exp(-alpha * np.linspace(0, 6.75, 6751))
    f = np.column_stack([np.sin(3 * s), s**2])
    chunks = basis.chunks(s)
    dense = ridge_weights(basis.design(s), f, 1e-6)
    banded = ridge_weights(basis.design_blocks(s, chunks), f, 1e-6, chunks=chunks)
    np.testing.assert_allclose(banded, dense, rtol=1e-7, atol=1e-9 * np.abs(dense).max())


@pytest.mark.parametrize("n, rows", [(1000, 64), (6751, 256)])
def test_banded_normal_equations_equal_dense_ridge(n, rows):
    alpha = decay_rate(6.75, 0.01)
    basis = Basis.in_time(50, alpha, 6.75)
    s = np.exp(-alpha * np.linspace(0, 6.75, n))
    f = np.column_stack([np.sin(3 * s), s**2, np.cos(20 * s)])
    padded = np.full(-(-n // rows) * rows, s[-1])
    padded[:n] = s
    targets = np.zeros((3, padded.size))
    targets[:, :n] = f.T
    k0, width = basis.band_layout(padded, rows)
    values = basis.design_banded(padded, k0, width)
    values[-1, :, n - (k0.size - 1) * rows:] = 0.0  # padding rows carry no weight
    dense = ridge_weights(basis.design(s), f, 1e-6)
    banded = ridge_banded(values, k0, targets, 1e-6, basis.size)
    np.testing.assert_allclose(banded, dense, rtol=1e-7, atol=1e-9 * np.abs(dense).max())


def test_stored_rmse_is_the_rollout_error_for_2d_and_several_demos():
    t, y = reach_demo(n=1000, duration=1.0)
    p = fit(t, y)
    r = p.rollout()
    np.testing.assert_allclose(np.sqrt(np.mean((r.y - y) ** 2, axis=0)), p.rmse, rtol=1e-6)
    # demonstrations of lengths that are not whole blocks: the pooled error of both rollouts
    t2, y2 = reach_demo(n=1301, duration=1.3, start=(0.3, -0.3), goal=(1.1, 0.4))
    q = fit_many([(t, y), (t2, y2)])
    sq = np.zeros(2)
    for tt, yy in ((t, y), (t2, y2)):
        r = q.rollout(tt[1] - tt[0], start=yy[0], goal=yy[-1], tau=tt[-1] / q.duration,
                      duration=tt[-1])
        sq += ((r.y[:len(yy)] - yy) ** 2).sum(axis=0)
    np.testing.assert_allclose(np.sqrt(sq / (len(t) + len(t2))), q.rmse, rtol=1e-6)


@pytest.mark.parametrize("regressor", ["ridge", "lwr"])
def test_the_rmse_read_after_other_fits_is_its_own_fits(regressor):
    """The reproduction error is computed when first read, after other fits have reused the
    learning's scratch buffers (the design, the forcing): it is still this fit's, equal to
    the rollout error, and reading it from two threads at once gives both the same."""
    import threading

    t, y = reach_demo(n=1000, duration=1.0)
    p = fit(t, y, regressor=regressor)
    t2, y2 = reach_demo(n=1733, duration=1.7, start=(0.3, -0.3), goal=(1.1, 0.4))
    # larger designs (fresh buffers) and smaller ones (the same buffers, overwritten)
    t3, y3 = reach_demo(n=700, duration=0.7, start=(0.1, 0.2), goal=(0.9, -0.2))
    other = [fit(tt, yy, n_kernels=n, regressor=regressor)
             for tt, yy in ((t2, y2), (t, y), (t3, y3)) for n in (20, 50, 70)]
    r = p.rollout()
    np.testing.assert_allclose(np.sqrt(np.mean((r.y - y) ** 2, axis=0)), p.rmse, rtol=1e-6)
    assert p.rmse is p.rmse and not p.rmse.flags.writeable
    got = []
    threads = [threading.Thread(target=lambda q=q: got.append(q.rmse)) for q in other * 2]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(got) == 2 * len(other) and all(g.shape == (2,) for g in got)
    assert {id(g) for g in got} == {id(q.rmse) for q in other}  # each computed once
    for q, yy in zip(other, [y2] * 3 + [y] * 3 + [y3] * 3, strict=True):
        r = q.rollout()
        np.testing.assert_allclose(np.sqrt(np.mean((r.y[:len(yy)] - yy) ** 2, axis=0)),
                                   q.rmse, rtol=1e-6)
    # an input changed after the fit does not change its error (1-D: the fit's array is a view)
    ts = np.linspace(0.0, 1.0, 800)
    ys = np.sin(2 * np.pi * ts)
    p1 = fit(ts, ys, regressor=regressor)
    ys[:] = 0.0
    np.testing.assert_allclose(p1.rmse, fit(ts, np.sin(2 * np.pi * ts),
                                            regressor=regressor).rmse, rtol=1e-9)


@pytest.mark.parametrize("form", ["modified", "classic"])
def test_fused_targets_equal_the_explicit_pipeline(form):
    t, y = reach_demo(n=301)
    dt = t[1] - t[0]
    s = np.exp(-2.3 * t)
    xh, off, scale = normalize(y)
    xd, xdd = central_differences(xh, dt)
    g, x0 = (y[-1] - off) / scale, (y[0] - off) / scale
    ref = forcing_target(form, xh, xd, xdd, s, g, x0, 400.0, 40.0, tau=1.3)
    out = np.empty((2, len(t)))
    forcing_targets(form, np.ascontiguousarray(y.T), dt, s, y[-1], y[0], scale, 400.0, 40.0, 1.3,
             out=out)
    if form == "classic":
        ref = forcing_target(form, y, *central_differences(y, dt), s, y[-1], y[0], 400.0, 40.0,
                             tau=1.3)
    np.testing.assert_allclose(out.T, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_start_equal_goal_still_reproduces_the_motion():
    t = np.linspace(0, 2, 1001)
    loop = np.column_stack([np.sin(np.pi * t) ** 2, 0.3 * np.sin(np.pi * t / 2) ** 2 *
                            np.sin(np.pi * t)])  # out and back, at rest at both ends
    p = fit(t, loop)
    np.testing.assert_allclose(p.start, p.goal, atol=1e-12)
    assert p.rmse.max() < 2e-3
    assert np.ptp(p.rollout().y[:, 0]) > 0.9  # it moves, although start == goal
    classic = fit(t, loop, form="classic")  # the drawback the modified form fixes
    assert np.ptp(classic.rollout().y[:, 0]) < 1e-9


def test_translation_invariance_of_learning():
    t, y = reach_demo()
    a, b = fit(t, y), fit(t, y + np.array([10.0, -3.0]))
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.rmse, b.rmse, rtol=1e-6, atol=1e-12)


def test_several_demonstrations_are_aligned_in_phase():
    # the same motion, slower and shifted (the modified form's forcing is in absolute units:
    # demonstrations may differ in duration and position, not in amplitude)
    t, y = reach_demo(n=801, duration=2.0)
    t2, y2 = reach_demo(n=1201, duration=3.0, start=(0.25, -0.35), goal=(1.05, 0.35))
    p = fit_many([(t, y), (t2, y2)])
    assert p.n_demos == 2
    assert p.duration == pytest.approx(2.5)
    np.testing.assert_allclose(p.start, (y[0] + y2[0]) / 2)
    np.testing.assert_allclose(p.goal, (y[-1] + y2[-1]) / 2)
    assert p.rmse.max() < 5e-3
    # each demonstration is the primitive at its own tau, start and goal
    for tt, yy in ((t, y), (t2, y2)):
        r = p.rollout(tt[1] - tt[0], start=yy[0], goal=yy[-1], tau=tt[-1] / p.duration)
        assert np.sqrt(np.mean((r.y[:len(yy)] - yy) ** 2)) < 5e-3


def test_several_quaternion_demonstrations_with_opposite_signs(thesis_demo):
    t, y = thesis_demo
    y2 = y.copy()
    y2[:, 10:] *= -1.0  # the same orientations
    p = fit_many([(t[::5], y[::5]), (t[::5], y2[::5])], groups=GROUPS)
    assert p.rmse[10:].max() < 1e-3


def test_quaternion_components_form(thesis_demo):
    t, y = thesis_demo
    p = fit(t[::4], y[::4], groups=GROUPS, orientation="components")
    assert p.orientation == "components" and p.weights.shape == (50, 14)
    assert p.rmse[10:].max() < 2e-3
    r = p.rollout()
    np.testing.assert_allclose(np.linalg.norm(r.y[:, 10:], axis=1), 1.0, atol=1e-12)


def test_jittery_time_is_resampled():
    t, y = reach_demo()
    tj = t + np.random.default_rng(3).uniform(-2e-4, 2e-4, t.size) * (np.arange(t.size) % 800
                                                                       != 0)
    p = fit(tj, np.column_stack([np.interp(tj, t, y[:, i]) for i in range(2)]))
    assert p.rmse.max() < 3e-3


@pytest.mark.parametrize("kwargs, match", [
    ({"regressor": "gmr"}, "regressor"),
    ({"form": "pastor"}, "form"),
    ({"stiffness": -1.0}, "stiffness"),
    ({"damping": float("nan")}, "damping"),
    ({"phase_end": 1.0}, "phase_end"),
    ({"alpha_goal": 0.0}, "alpha_goal"),
    ({"kernels": 10}, "unknown fit parameter"),
    ({"lowpass": 1e6}, "cutoff"),
    ({"orientation": "euler"}, "orientation"),
])
def test_bad_parameters(kwargs, match):
    t, y = reach_demo(n=101)
    with pytest.raises(DmpError, match=match):
        fit(t, y, **kwargs)


def test_bad_data_names_the_sample():
    t, y = reach_demo(n=101)
    y = y.copy()
    y[17, 1] = np.nan
    with pytest.raises(DmpError, match=r"Y\[17, 1\]"):
        fit(t, y)
    with pytest.raises(DmpError, match="rows"):
        fit(t[:-1], y)
    with pytest.raises(DmpError, match="cover 3 columns"):
        fit(t, np.zeros((101, 2)), groups={"a": 3})
    with pytest.raises(DmpError, match="zero quaternion"):
        fit(t, np.zeros((101, 4)), groups={"q": "quaternion"})
    with pytest.raises(DmpError, match="non-empty"):
        fit_many([])
    with pytest.raises(DmpError, match="n_kernels"):
        fit(*reach_demo(n=101), n_kernels=1)
    with pytest.raises(DmpError, match="more samples than kernels"):
        fit(*reach_demo(n=30), n_kernels=50)


def test_a_coarse_recording_is_reproduced_with_substeps():
    t, y = reach_demo(n=41)  # 20 Hz: beyond forward Euler's safe step for K=400, D=40
    p = fit(t, y, n_kernels=20)
    r = p.rollout()
    np.testing.assert_allclose(np.sqrt(np.mean((r.y - y) ** 2, axis=0)), p.rmse, rtol=1e-9)
    assert p.rmse.max() < 0.02 and np.all(np.isfinite(r.y))


def test_the_normal_equations_solve_matches_numpy_and_refuses_a_singular_system():
    rng = np.random.default_rng(7)
    a = rng.standard_normal((50, 50))
    gram = a @ a.T + 50.0 * np.eye(50)
    rhs = rng.standard_normal((50, 3))
    lam = 1e-6 * np.trace(gram) / 50
    expected = np.linalg.solve(gram + lam * np.eye(50), rhs)
    np.testing.assert_allclose(solve_normal(gram.copy(), rhs, 1e-6), expected, rtol=1e-10)
    with pytest.raises(DmpError, match="singular"):  # rank 1, no regularisation
        solve_normal(np.ones((4, 4)), np.ones((4, 1)), 0.0)

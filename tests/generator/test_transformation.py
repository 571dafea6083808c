"""Transformation systems: the forms, their inverse (3.10) and the vectorised Euler rollout."""

from __future__ import annotations

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.transformation import acceleration, euler_rollout, forcing_target, lti_euler


def _loop(x0, g, u, c, k, d):
    x, v = x0.copy(), np.zeros_like(x0)
    xs, vs, acc = [], [], []
    for n in range(len(u)):
        a = k * (g - x) - d * v + u[n]
        xs.append(x.copy())
        vs.append(v.copy())
        acc.append(a)
        x = x + c * v  # eq. 4.8: position from the old velocity
        v = v + c * a
    return np.array(xs), np.array(vs), np.array(acc)


@pytest.mark.parametrize("n", [1, 2, 5, 64, 97, 1000, 2048, 2080, 6751])  # direct + scan
@pytest.mark.parametrize("k, d, c", [(50.0, 80.0, 1e-3), (100.0, 20.0, 4e-3), (25.0, 2.0, 1e-2)])
def test_vectorised_rollout_equals_the_euler_loop(n, k, d, c):
    rng = np.random.default_rng(n)
    u = rng.normal(size=(n, 3)) * 10
    x0, g = rng.normal(size=3), rng.normal(size=3)
    x, v, a = euler_rollout(x0, g, u, c, k, d)
    xr, vr, ar = _loop(x0, g, u, c, k, d)
    scale = 1.0 + np.abs(xr).max()
    np.testing.assert_allclose(x, xr, atol=1e-10 * scale)
    np.testing.assert_allclose(v, vr, atol=1e-9 * (1 + np.abs(vr).max()))
    np.testing.assert_allclose(a, ar, atol=1e-8 * (1 + np.abs(ar).max()))
    xi, none = lti_euler(x0 - g, np.ascontiguousarray(u.T), c, k, d, velocity=False)
    assert none is None
    np.testing.assert_allclose(xi.T + g, xr, atol=1e-10 * scale)


@pytest.mark.parametrize("form", ["modified", "classic"])
def test_forcing_target_inverts_the_form(form):
    t = np.linspace(0, 1, 50)
    x = np.column_stack([np.sin(t), t**3 + 1])
    xd = np.column_stack([np.cos(t), 3 * t**2])
    xdd = np.column_stack([-np.sin(t), 6 * t])
    s = np.exp(-4.6 * t)
    g, x0 = x[-1], x[0]
    for tau in (1.0, 2.0):
        f = forcing_target(form, x, xd, xdd, s, g, x0, 50.0, 80.0, tau=tau)
        a = acceleration(form, x, tau * xd, s, f, g, x0, 50.0, 80.0)
        np.testing.assert_allclose(a, tau * tau * xdd, atol=1e-10)


def test_modified_form_is_eq_3_10():
    x, xd, xdd, s = np.array([[0.3]]), np.array([[1.5]]), np.array([[-2.0]]), np.array([0.4])
    f = forcing_target("modified", x, xd, xdd, s, np.array([1.0]), np.array([0.0]), 50.0, 80.0)
    assert f[0, 0] == pytest.approx(-2.0 / 50 + 80 / 50 * 1.5 - (1.0 - 0.3) + 1.0 * 0.4)


def test_classic_form_cannot_learn_start_equal_goal():
    x = np.array([[0.0], [0.5], [0.0]])
    f = forcing_target("classic", x, x, x, np.ones(3), np.array([0.0]), np.array([0.0]),
                       50.0, 80.0)
    np.testing.assert_array_equal(f, 0.0)


def test_unknown_form():
    with pytest.raises(DmpError, match="form"):
        acceleration("hoffmann", 0, 0, 0, 0, 0, 0, 1, 1)

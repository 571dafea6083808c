"""Preprocessing: resampling, normalisation (4.1), central differences (4.2/4.3), low-pass."""

from __future__ import annotations

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.preprocess import central_differences, lowpass, normalize, uniform_time


def test_normalisation_4_1():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3)) * [1.0, 10.0, 0.0] + [5.0, -2.0, 7.0]
    xh, off, scale = normalize(x)
    np.testing.assert_allclose(xh.mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose((xh.max(0) - xh.min(0))[:2], 1.0)
    assert scale[2] == 1.0  # a column that does not move keeps its units
    np.testing.assert_allclose(xh * scale + off, x)


def test_central_differences_are_exact_on_quadratics_and_second_order():
    t = np.linspace(0.0, 1.0, 11)
    x = (3 * t**2 - t + 2)[:, None]
    xd, xdd = central_differences(x, t[1] - t[0])
    np.testing.assert_allclose(xd[:, 0], 6 * t - 1, atol=1e-11)
    np.testing.assert_allclose(xdd[:, 0], 6.0, atol=1e-8)
    errors = []
    for n in (101, 201, 401):
        t = np.linspace(0.0, 2.0, n)
        xd, xdd = central_differences(np.sin(t)[:, None], t[1] - t[0])
        errors.append((np.max(np.abs(xd[:, 0] - np.cos(t))),
                       np.max(np.abs(xdd[:, 0] + np.sin(t)))))
    for (a1, b1), (a2, b2) in zip(errors, errors[1:], strict=False):
        assert 3.5 < a1 / a2 < 4.5  # halving h quarters the error
        assert 3.0 < b1 / b2 < 5.0


def test_lowpass_is_zero_phase_keeps_ends_and_cuts_at_cutoff():
    dt = 0.001
    t = np.arange(0.0, 4.0, dt)
    slow = np.sin(2 * np.pi * 0.5 * t)
    at_cut = np.sin(2 * np.pi * 5.0 * t)
    x = np.column_stack([slow, at_cut, slow + 0.2 * np.sin(2 * np.pi * 80 * t)])
    y = lowpass(x, dt, 5.0)
    mid = slice(1000, 3000)
    gain_cut = np.std(y[mid, 1]) / np.std(at_cut[mid])
    assert 0.66 < gain_cut < 0.75  # -3 dB at the cutoff
    np.testing.assert_allclose(y[mid, 0], slow[mid], atol=5e-3)  # passband, no phase lag
    assert abs(np.argmax(y[mid, 0]) - np.argmax(slow[mid])) <= 1
    np.testing.assert_allclose(y[mid, 2], slow[mid], atol=6e-3)  # stopband removed
    np.testing.assert_allclose(y[[0, -1]], x[[0, -1]], atol=1e-12)  # start and goal kept
    with pytest.raises(DmpError):
        lowpass(x, dt, 600.0)
    with pytest.raises(DmpError):
        lowpass(x, dt, 0.0)


def test_uniform_time_and_resampling():
    t = np.linspace(0, 1, 101)
    y = np.column_stack([t, t * t])
    dt, out = uniform_time(t, y)
    assert dt == pytest.approx(0.01) and out is y
    rng = np.random.default_rng(1)
    tj = t + rng.uniform(-0.002, 0.002, t.size) * (np.arange(t.size) % 100 != 0)
    dt, out = uniform_time(tj, np.column_stack([tj, tj * tj]))
    grid = tj[0] + dt * np.arange(t.size)
    np.testing.assert_allclose(out[:, 0], grid, atol=1e-12)
    np.testing.assert_allclose(out[:, 1], grid**2, atol=2e-4)


@pytest.mark.parametrize("t, match", [
    (np.array([0.0, 1.0, 1.0, 2.0, 3.0]), "strictly increasing"),
    (np.array([0.0, 1.0, np.nan, 2.0, 3.0]), "NaN"),
    (np.array([0.0, 1.0, 2.0]), "at least"),
])
def test_bad_time(t, match):
    with pytest.raises(DmpError, match=match):
        uniform_time(t, np.zeros((t.size, 1)))


def test_resampling_pairs_columns_as_one_column_at_a_time_does():
    """Two columns per np.interp call (a complex view) against one call per column, on odd
    column counts, Fortran order, an int Y and a 1-D Y."""
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.5, 1.5, 200)) * 1e-3
    grid_dt, _ = uniform_time(t, np.zeros(200))
    grid = t[0] + grid_dt * np.arange(200)
    grid[-1] = t[-1]
    for y in (rng.normal(size=(200, 3)), np.asfortranarray(rng.normal(size=(200, 5))),
              rng.integers(-9, 9, (200, 2)), rng.normal(size=(200, 8))[:, ::2]):
        _, out = uniform_time(t, y)
        ref = np.column_stack([np.interp(grid, t, y[:, j].astype(float))
                               for j in range(y.shape[1])])
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
    y1 = rng.normal(size=200)
    _, out1 = uniform_time(t, y1)
    assert out1.shape == (200,)
    np.testing.assert_allclose(out1, np.interp(grid, t, y1), rtol=0, atol=1e-14)


@pytest.mark.parametrize("shape", [(400,), (200, 2, 3), (199, 2)])
def test_y_of_another_length_or_rank_is_refused(shape):
    t = np.cumsum(np.random.default_rng(1).uniform(0.5, 1.5, 200)) * 1e-3
    with pytest.raises(DmpError, match="must be"):
        uniform_time(t, np.zeros(shape))

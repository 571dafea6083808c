"""Forcing term basis: kernels in phase, centres even in time, bandwidth rule, banding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.canonical import decay_rate
from generator.forcing import Basis

ALPHA = decay_rate(6.75, 0.01)


def test_centres_are_even_in_time():
    b = Basis.in_time(50, ALPHA, 6.75)
    t = -np.log(b.centres) / ALPHA
    np.testing.assert_allclose(np.diff(t), 6.75 / 49, rtol=1e-9)
    assert b.centres[0] == 1.0 and b.centres[-1] == pytest.approx(0.01)


@pytest.mark.parametrize("overlap", [0.1, 0.5, 0.9])
def test_automatic_bandwidth_rule(overlap):
    b = Basis.in_time(20, ALPHA, 2.0, overlap=overlap)
    psi = b.activations(b.centres[1:])  # kernel i at centre i+1
    np.testing.assert_allclose(np.diag(psi[:, :-1]), overlap, rtol=1e-9)


def test_given_bandwidth_is_the_thesis_h():
    b = Basis.in_time(50, ALPHA, 6.75, bandwidth=1.0)
    np.testing.assert_array_equal(b.widths, 1.0)
    assert b.band_width() is None  # far too wide to band


def test_design_is_normalised_and_safe_far_away():
    b = Basis.in_time(50, ALPHA, 6.75)
    s = np.concatenate([np.linspace(1.0, 0.01, 500), [1e-3, 1e-6, 0.0]])
    phi = b.design(s)
    assert np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi.sum(axis=1), s, rtol=1e-12, atol=1e-300)
    # matches the textbook formula (3.7, 3.8) where that does not underflow
    psi = np.exp(-b.widths * (s[:500, None] - b.centres) ** 2)
    np.testing.assert_allclose(phi[:500], s[:500, None] * psi / psi.sum(1, keepdims=True),
                               rtol=1e-9, atol=1e-95)


def test_forcing_is_the_weighted_mean_times_phase():
    b = Basis.in_time(10, ALPHA, 1.0, overlap=0.5)
    w = np.ones((10, 2)) * np.array([2.0, -3.0])
    s = np.linspace(1, 0.05, 7)
    np.testing.assert_allclose(b.forcing(s, w), s[:, None] * np.array([2.0, -3.0]))


def test_quadratic_form_matches_exponents():
    b = Basis.in_time(30, ALPHA, 3.0)
    s = np.linspace(0.0, 1.0, 101)
    powers = np.column_stack([np.ones_like(s), s, s * s])
    np.testing.assert_allclose(powers @ b.quadratic(), b.exponents(s), atol=1e-6, rtol=1e-12)


def test_banded_blocks_equal_the_dense_design():
    b = Basis.in_time(50, ALPHA, 6.75)
    s = np.exp(-ALPHA * np.linspace(0, 6.75, 3001))
    chunks = b.chunks(s, rows=256)
    assert chunks is not None and b.band_width() < 25
    dense = b.design(s)
    covered = np.zeros(s.size, dtype=int)
    for block, (n0, n1, k0, k1) in zip(b.design_blocks(s, chunks), chunks, strict=True):
        np.testing.assert_allclose(block, dense[n0:n1, k0:k1], rtol=1e-10, atol=1e-60)
        outside = dense[n0:n1].sum(1) - dense[n0:n1, k0:k1].sum(1)
        assert np.all(outside <= 2e-12 * s[n0:n1])
        covered[n0:n1] += 1
    assert np.all(covered == 1)


@pytest.mark.parametrize("n, duration, rows", [(1000, 1.0, 64), (6751, 6.75, 256),
                                               (3001, 6.75, 128)])
def test_banded_layout_equals_the_dense_design(n, duration, rows):
    alpha = decay_rate(duration, 0.01)
    b = Basis.in_time(50, alpha, duration)
    s = np.exp(-alpha * np.linspace(0, duration, n))
    padded = np.full(-(-n // rows) * rows, s[-1])  # the learning pads with the last phase
    padded[:n] = s
    k0, width = b.band_layout(padded, rows)
    assert k0.shape == (padded.size // rows,) and width < 25
    assert np.all(np.diff(k0) >= 0) and k0.min() >= 0 and k0.max() + width <= b.size
    values = b.design_banded(padded, k0, width)
    dense = b.design(padded)
    for j, first in enumerate(k0):
        block = dense[j * rows:(j + 1) * rows]
        np.testing.assert_allclose(values[j].T, block[:, first:first + width], rtol=1e-10,
                                   atol=1e-60)
        outside = block.sum(1) - block[:, first:first + width].sum(1)
        assert np.all(outside <= 2e-12 * padded[j * rows:(j + 1) * rows])


def test_banded_layout_is_refused_when_it_does_not_pay():
    s = np.exp(-ALPHA * np.linspace(0, 6.75, 1024))
    assert Basis.in_time(50, ALPHA, 6.75, bandwidth=1.0).band_layout(s, 64) is None
    assert Basis.in_time(8, ALPHA, 6.75).band_layout(s, 64) is None  # window ~ all kernels
    assert Basis.in_time(50, ALPHA, 6.75).band_layout(s[:1000], 64) is None  # not whole blocks


def test_equal_parameters_share_one_basis():
    a = Basis.in_time(50, ALPHA, 6.75)
    assert Basis.in_time(50, ALPHA, 6.75) is a
    assert Basis.in_time(50, ALPHA, 6.75, overlap=0.3) is not a
    assert not a.centres.flags.writeable and not a.widths.flags.writeable


def test_bad_bases():
    with pytest.raises(DmpError):
        Basis.in_time(1, ALPHA, 1.0)
    with pytest.raises(DmpError):
        Basis.in_time(10, ALPHA, 1.0, overlap=1.0)
    with pytest.raises(DmpError):
        Basis([1.0, 0.5], [1.0, -1.0])
    with pytest.raises(DmpError):
        Basis([1.0, math.nan], [1.0, 1.0])
    with pytest.raises(DmpError):
        Basis([1.0, 0.5], [1.0])

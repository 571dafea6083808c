"""Quaternions: Euler conversion (4.4/4.5), continuity (4.1.2.3), log/exp, products."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmp.errors import DmpError
from generator.orientation import (
    euler_to_quat,
    exp_rows,
    log_rows,
    make_continuous,
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_matrix,
    quat_multiply,
    quat_normalize,
    quat_to_euler,
)

angles = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
pitches = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_euler_round_trip(a, b, c):
    q = euler_to_quat(a, b, c)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(quat_to_euler(q), [a, b, c], atol=1e-9)


def test_quat_to_euler_is_eq_4_5():
    rng = np.random.default_rng(0)
    q = quat_normalize(rng.normal(size=(20, 4)))
    w, x, y, z = q.T
    expected = np.column_stack([
        np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
        np.arcsin(2 * (w * y - z * x)),
        np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
    ])
    np.testing.assert_allclose(quat_to_euler(q), expected, atol=1e-12)


def test_euler_convention_is_kuka_zyx():
    # A about z first: a pure alpha is a rotation about z
    q = euler_to_quat(0.7, 0.0, 0.0)
    np.testing.assert_allclose(q, [math.cos(0.35), 0, 0, math.sin(0.35)], atol=1e-15)
    q = euler_to_quat(0.0, 0.0, 0.7)  # gamma about x
    np.testing.assert_allclose(q, [math.cos(0.35), math.sin(0.35), 0, 0], atol=1e-15)


def test_continuity_fix_on_a_180_degree_crossing():
    # yaw sweeps 170 -> 190 deg, reported wrapped into [-180, 180] as a robot would
    yaw = np.radians(np.linspace(170.0, 190.0, 401))
    wrapped = (yaw + np.pi) % (2 * np.pi) - np.pi
    raw = euler_to_quat(wrapped, 0.1, 0.2)
    assert np.max(np.abs(np.diff(raw, axis=0))) > 1.0  # the jump the thesis describes
    fixed = make_continuous(raw)
    assert np.max(np.abs(np.diff(fixed, axis=0))) < 0.01
    # same orientations, only signs changed
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", fixed, raw)), 1.0, atol=1e-12)
    assert np.dot(fixed[0], raw[0]) > 0  # first sample keeps its sign


def test_continuity_keeps_a_continuous_signal():
    q = euler_to_quat(np.linspace(0, 1, 50), 0.2, 0.1)
    np.testing.assert_array_equal(make_continuous(q), q)


def test_log_exp_inverse_and_sign_invariance():
    rng = np.random.default_rng(1)
    q = quat_normalize(rng.normal(size=(100, 4)))
    u = quat_log(q)
    assert np.all(np.linalg.norm(u, axis=1) <= math.pi / 2 + 1e-12)
    np.testing.assert_allclose(quat_log(-q), u, atol=1e-12)
    back = quat_exp(u)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_log(np.array([1.0, 0, 0, 0])), 0.0, atol=0)
    np.testing.assert_allclose(quat_exp(np.zeros(3)), [1, 0, 0, 0])


def test_rotation_vector_is_twice_the_log():
    q = euler_to_quat(0.0, 0.0, 0.8)  # 0.8 rad about x
    np.testing.assert_allclose(2 * quat_log(q), [0.8, 0, 0], atol=1e-14)


def test_product_identity_inverse_associativity():
    rng = np.random.default_rng(2)
    p, q, r = quat_normalize(rng.normal(size=(3, 4)))
    np.testing.assert_allclose(quat_multiply(p, quat_conjugate(p)), [1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat_multiply(quat_multiply(p, q), r),
                               quat_multiply(p, quat_multiply(q, r)), atol=1e-15)
    np.testing.assert_allclose(quat_matrix(p) @ q, quat_multiply(p, q), atol=1e-15)
    np.testing.assert_allclose(quat_matrix(p, side="right") @ q, quat_multiply(q, p),
                               atol=1e-15)


def test_row_helpers_match():
    rng = np.random.default_rng(3)
    q = quat_normalize(rng.normal(size=(30, 4)))
    np.testing.assert_allclose(log_rows(np.ascontiguousarray(q.T)), quat_log(q).T, atol=1e-15)
    u = rng.normal(size=(3, 30))
    u[:, 0] = 0.0
    np.testing.assert_allclose(exp_rows(u), quat_exp(u.T).T, atol=1e-15)


def test_errors():
    with pytest.raises(DmpError):
        quat_to_euler(np.zeros(3))
    with pytest.raises(DmpError):
        quat_normalize(np.zeros(4))
    with pytest.raises(DmpError):
        make_continuous(np.zeros(4))
    with pytest.raises(DmpError, match="side"):
        quat_matrix([1, 0, 0, 0], side="up")

"""Tracking error e2 (thesis 3.14, 3.17): scalar DOFs, quaternion groups, the part ahead."""

from __future__ import annotations

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.layout import Layout
from generator.orientation import euler_to_quat
from generator.tracking import TrackingError

LAYOUT = Layout({"joints": 2, "position": 3, "quaternion": "quaternion"})
Y = np.array([0.1, 0.2, 0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])


def test_e2_sums_scalar_squares_and_the_quaternion_term():
    err = TrackingError(LAYOUT, (), Y)
    m = Y.copy()
    m[2:5] += [0.03, -0.04, 0.0]
    m[5:] = euler_to_quat(0.0, 0.0, 0.2)
    assert err(m) == pytest.approx(0.05**2 + 2 - 2 * np.cos(0.1))
    m[5:] *= -1.0  # sign-invariant
    assert err(m) == pytest.approx(0.05**2 + 2 - 2 * np.cos(0.1))
    with pytest.raises(DmpError, match="measured"):
        err(np.zeros(3))


def test_the_error_ahead_along_the_path_is_left_out():
    err = TrackingError(LAYOUT, ("position",), Y)
    ahead = np.zeros(9)
    ahead[2:5] = [2.0, 0.0, 0.0]  # the path goes along +x
    m = Y.copy()
    m[2:5] += [0.05, 0.0, 0.0]  # pushed ahead: no deviation
    assert err(m, ahead) == 0.0 and err(m) == pytest.approx(0.05**2)
    m[2:5] = Y[2:5] + [0.05, 0.03, 0.0]  # ahead and aside: the aside part counts
    assert err(m, ahead) == pytest.approx(0.03**2)
    m[2:5] = Y[2:5] + [-0.05, 0.03, 0.0]  # behind: all of it counts
    assert err(m, ahead) == pytest.approx(0.05**2 + 0.03**2)
    assert err(m, np.zeros(9)) == pytest.approx(0.05**2 + 0.03**2)  # no tangent: all of it
    # non-contiguous DOFs (a joint and the position) take the same rule
    err2 = TrackingError(LAYOUT, ("joints.0", "position"), Y)
    m = Y.copy()
    m[0] += 0.02
    m[2] += 0.05
    assert err2(m, ahead) == pytest.approx(0.02**2)

"""Canonical system: decay rate, coupling configuration and the rate laws 3.14 / 3.17."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdmp.errors import DmpError
from generator.canonical import SOFT_ZERO, Coupling, GuidanceRate, decay_rate, phase, soft_zero


def test_decay_rate_reaches_phase_end_at_the_duration():
    a = decay_rate(6.75, 0.01)
    assert phase(6.75, a) == pytest.approx(0.01)
    assert phase(0.0, a) == 1.0
    assert phase(13.5, a, tau=2.0) == pytest.approx(0.01)  # tau stretches time
    with pytest.raises(DmpError):
        decay_rate(0.0, 0.01)
    with pytest.raises(DmpError):
        decay_rate(1.0, 1.5)


def test_error_law_3_14():
    cp = Coupling(law="error", gamma=4.0)
    assert cp.rate(0.0) == 1.0  # eq. 3.16: no error, no change
    assert cp.rate(0.25) == pytest.approx(1.0 / (1.0 + 4.0 * 0.25))
    assert cp.rate(math.inf) == 0.0  # eq. 3.15: infinite error halts
    assert cp.rate(math.nan) == 0.0  # a broken measurement never speeds up
    assert cp.crossing_error == math.inf


def test_log_law_3_17_with_thesis_numbers():
    cp = Coupling(law="log", a=1.0, b=0.1, c=0.1)
    assert cp.rate(0.0) == pytest.approx(1.0)  # "maximum decay rate 1.0"
    assert cp.nominal_rate == pytest.approx(1.0)
    assert cp.rate(9.0) == pytest.approx(0.0, abs=1e-12)  # zero at 9 for B = 0.1
    assert cp.crossing_error == pytest.approx(3.0)
    assert cp.rate(8.0) > 0.0 > cp.rate(10.0)
    assert cp.rate(1e9) == cp.rate_min == -1.0  # floored
    assert cp.rate(math.inf) == -1.0 and cp.rate(math.nan) == -1.0
    e2 = np.linspace(0, 20, 50)
    rates = [cp.rate(v) for v in e2]
    assert all(x >= y for x, y in zip(rates, rates[1:], strict=False))  # monotone


def test_plain_ignores_errors():
    assert Coupling().rate(1e12) == 1.0


def test_presets_and_list_dofs():
    cp = Coupling.autonomous(dofs=["position"], force_threshold=3.0)
    assert (cp.law, cp.mode, cp.dofs, cp.force_threshold) == ("log", "autonomous",
                                                              ("position",), 3.0)
    assert Coupling.guidance().mode == "guidance"
    assert Coupling(dofs="joints").dofs == ("joints",)
    # the supervisor builds couplings from plain dicts
    assert Coupling(**{"law": "log", "mode": "autonomous", "a": 1.0, "c": 0.1, "b": 2250.0,
                       "dofs": ["position"], "force_threshold": 5.0,
                       "retreat_time": 2.0}).crossing_error == pytest.approx(0.02)


@pytest.mark.parametrize("kw, field", [
    ({"law": "linear"}, "law"), ({"mode": "manual"}, "mode"), ({"a": 1.5}, " a "),
    ({"a": 0.0}, " a "), ({"b": 0.0}, " b "), ({"c": 1.0}, " c "), ({"gamma": -1.0}, "gamma"),
    ({"force_threshold": -1.0}, "force_threshold"), ({"retreat_time": 0.0}, "retreat_time"),
    ({"retreat_min": 2.0}, "retreat_min"), ({"rate_min": 0.5}, "rate_min"),
    ({"dofs": [1]}, "dofs"), ({"b": math.nan}, " b "),
])
def test_rules_3_18_and_friends_are_enforced(kw, field):
    with pytest.raises(DmpError) as e:
        Coupling(**kw)
    assert field.strip() in str(e.value)


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError):
        Coupling(lawz="log")


def test_soft_zero_is_max_rho_0_rounded_to_c1():
    eps = SOFT_ZERO
    assert soft_zero(1.0) == 1.0 and soft_zero(eps) == eps  # untouched above eps
    assert soft_zero(0.0) == 0.0 and soft_zero(-3.0) == 0.0
    r = np.linspace(-0.02, 2 * eps, 2001)
    v = np.array([soft_zero(x) for x in r])
    slope = np.diff(v) / np.diff(r)
    assert np.all(slope >= 0.0) and np.all(slope <= 4.0 / 3.0 + 1e-6)  # monotone, bounded
    assert np.all(v <= np.maximum(r, 0.0))  # never faster than the law
    assert np.abs(np.diff(slope)).max() < 1e-2  # no kink: the slope is continuous


def test_guidance_rate_ramps_to_exactly_zero_and_never_rises_unpushed():
    dt, gate = 0.001, 0.1
    g = GuidanceRate(gate)
    assert g.rate == 0.0  # a threshold: closed until pushed
    up = [g.step(dt, True, 1.0) for _ in range(150)]
    assert up[-1] == 1.0 and int(np.argmax(np.array(up) == 1.0)) + 1 == pytest.approx(100, abs=1)
    assert np.abs(np.diff(up)).max() <= 1.5 * dt / gate * 1.001  # smoothstep: peak 1.5 / T
    rates, dots = [], []
    for _ in range(150):
        rates.append(g.step(dt, False, 1.0))
        dots.append(g.rate_dot)
    assert rates[99] == 0.0 and rates[98] > 0.0  # exactly 0 gate_time after letting go
    dots = np.array(dots)  # the analytic derivative, checked by the trapezoidal rule
    np.testing.assert_allclose(np.diff(rates)[:98], 0.5 * (dots[1:99] + dots[:98]) * dt,
                               atol=1e-5)
    assert g.step(dt, False, 1.0) == 0.0  # the error vanishing does not move it either
    half = GuidanceRate(gate, pushed=True)
    for _ in range(50):
        half.step(dt, False, 1.0)
    held = half.step(dt, False, 0.4)  # let go and pulled: slows...
    assert half.step(dt, False, 1.0) <= held  # ...and never speeds up again unpushed
    again = half.step(dt, True, 1.0)  # a new push ramps up from where it is
    assert again - held == pytest.approx(0.0, abs=0.02)
    assert Coupling.guidance().gate_time == 0.1
    with pytest.raises(DmpError, match="gate_time"):
        Coupling.guidance(gate_time=-0.1)

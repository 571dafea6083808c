"""Hand-guidance zones (thesis 4.1.1, Figure 4.5): follow, restricted, blocking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdmp.errors import GeneratorError
from cdmp.robot import iiwa14
from generator.handguide import K_FREE, HandGuidance

HOME = np.array(iiwa14.Q_HOME)
SPAN = iiwa14.Q_MAX - iiwa14.Q_MIN


def _at_depth(frac_from_limit: float) -> np.ndarray:
    q = HOME.copy()
    q[0] = iiwa14.Q_MAX[0] - frac_from_limit * SPAN[0]
    return q


def test_free_zone_follows_the_arm_with_table_5_2_stiffness():
    hg = HandGuidance()
    hg.reset(HOME)
    q = HOME + 0.0005
    q_des, k = hg.step(q, HOME)
    assert np.allclose(q_des, q) and np.allclose(k, K_FREE)
    assert not hg.zones.any()


def test_restricted_zone_holds_the_edge_and_stiffens_with_depth():
    hg = HandGuidance()
    edge = iiwa14.Q_MAX[0] - 0.10 * SPAN[0]
    ks = []
    for frac in (0.09, 0.06, 0.03):
        hg.reset(_at_depth(frac))  # starting inside: the setpoint moves to the edge smoothly
        for _ in range(1000):
            q_des, k = hg.step(_at_depth(frac), _at_depth(frac))
        assert hg.zones[0] == 1
        assert q_des[0] <= edge + 1e-12
        ks.append(k[0])
    assert ks[0] < ks[1] < ks[2]
    # the pushback at the blocking edge is the configured torque (40 N m for A1)
    q = _at_depth(0.0201)
    hg.reset(q)
    for _ in range(1000):
        q_des, k = hg.step(q, q)
    assert abs(k[0] * (q_des[0] - q[0])) == pytest.approx(40.0, rel=0.02)


def test_blocking_zone_freezes_the_arm_and_release_never_jumps():
    hg = HandGuidance()
    q = _at_depth(0.05)
    hg.reset(q)
    hg.step(q, q)
    q_block = _at_depth(0.015)
    q_des, k = hg.step(q_block, q)
    assert hg.blocked and hg.zones[0] == 2
    frozen = q_des.copy()
    moved = q_block.copy()
    moved[3] += 0.05  # the operator moves another joint while blocked
    q_des, _ = hg.step(moved, frozen)
    assert q_des[3] == pytest.approx(frozen[3])  # held, not followed
    # back out of the block: the setpoint catches up with A4 at a bounded speed
    out = _at_depth(0.05)
    out[3] = moved[3]
    prev = q_des.copy()
    for _ in range(200):
        q_des, _ = hg.step(out, prev)
        assert np.all(np.abs(q_des - prev) <= 0.75 * iiwa14.QD_MAX * 0.001 + 1e-12)
        prev = q_des.copy()
    assert not hg.blocked and q_des[3] == pytest.approx(out[3])


@pytest.mark.parametrize("kw", [{"blocking": 0.2, "restricted": 0.1}, {"blocking": 0.0},
                                {"k_free": [1.0] * 6}, {"tau_block": [math.nan] * 7}])
def test_rejects_bad_zone_parameters(kw):
    with pytest.raises(GeneratorError):
        HandGuidance(**kw)

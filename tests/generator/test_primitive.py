"""Primitive: open-loop rollouts (convergence, goal changes, tau, invariance), select."""

from __future__ import annotations

import numpy as np
import pytest
from dmp_testdata import GROUPS, reach_demo

from cdmp.errors import DmpError
from generator import Primitive, fit
from generator.orientation import euler_to_quat, quat_multiply


@pytest.fixture(scope="module")
def reach():
    t, y = reach_demo()
    return {form: fit(t, y, form=form) for form in ("modified", "classic")}


@pytest.mark.parametrize("form", ["modified", "classic"])
def test_every_form_converges_to_its_goal(reach, form):
    p = reach[form]
    for goal in (p.goal, p.goal + np.array([0.4, -0.9])):
        r = p.rollout(duration=4 * p.duration, goal=goal)
        np.testing.assert_allclose(r.y[-1], goal, atol=1e-3)
        assert np.abs(r.yd[-1]).max() < 1e-2


@pytest.mark.parametrize("orientation", ["log", "components"])
def test_orientation_converges_and_stays_unit(thesis_demo, orientation):
    t, y = thesis_demo
    p = fit(t[::4], y[::4], groups=GROUPS, orientation=orientation).select("quaternion")
    goal = quat_multiply(euler_to_quat(0.4, -0.2, 0.3), p.goal)
    r = p.rollout(0.004, goal=goal, duration=3 * p.duration)
    np.testing.assert_allclose(np.linalg.norm(r.y, axis=1), 1.0, atol=1e-12)
    assert abs(abs(np.dot(r.y[-1], goal)) - 1.0) < 1e-6


def test_rollout_shape_and_defaults(reach):
    p = reach["modified"]
    r = p.rollout()
    assert r.y.shape == (801, 2) and r.t[0] == 0.0 and r.t[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(r.y[0], p.start)
    np.testing.assert_allclose(r.yd[0], 0.0)
    assert r.phase[0] == 1.0 and r.phase[-1] == pytest.approx(p.phase_end)
    # yd and ydd are the derivatives of y (Euler: y[n+1] = y[n] + dt yd[n])
    np.testing.assert_allclose(np.diff(r.y, axis=0), r.yd[:-1] * p.dt, atol=1e-15)
    np.testing.assert_allclose(np.diff(r.yd, axis=0), r.ydd[:-1] * p.dt, atol=1e-12)


def test_classic_goal_change_scales_the_shape_exactly(reach):
    p = reach["classic"]
    base = p.rollout()
    goal = p.start + 1.7 * (p.goal - p.start)
    scaled = p.rollout(goal=goal)
    np.testing.assert_allclose(scaled.y - p.start, 1.7 * (base.y - p.start), atol=1e-12)
    mirrored = p.rollout(goal=2 * p.start - p.goal)  # across the start: the shape inverts
    np.testing.assert_allclose(mirrored.y - p.start, -(base.y - p.start), atol=1e-12)


def test_modified_goal_change_adapts_without_instability(reach):
    p = reach["modified"]
    base = p.rollout(duration=3 * p.duration)
    for dg in (np.array([0.5, -0.8]), np.array([-2.0, 3.0])):  # also far across zero
        r = p.rollout(goal=p.goal + dg, duration=3 * p.duration)
        dev = r.y - base.y
        # the change blends in monotonically from 0 to the goal offset, no overshoot
        assert np.all(np.abs(dev) <= np.abs(dg) * (1 + 1e-9))
        frac = dev / dg
        assert np.all(np.diff(frac, axis=0) >= -1e-9)
        assert np.abs(r.ydd).max() < 40 * np.abs(dg).max() + np.abs(base.ydd).max()
    # the response is linear in the goal offset (no shape inversion across zero)
    d1 = p.rollout(goal=p.goal + 0.3).y - p.rollout().y
    d2 = p.rollout(goal=p.goal - 0.6).y - p.rollout().y
    np.testing.assert_allclose(d2, -2 * d1, atol=1e-12)


@pytest.mark.parametrize("form", ["modified", "classic"])
def test_translation_invariance(reach, form):
    p = reach[form]
    shift = np.array([-5.0, 12.0])
    a = p.rollout()
    b = p.rollout(start=p.start + shift, goal=p.goal + shift)
    np.testing.assert_allclose(b.y, a.y + shift, atol=1e-9)
    np.testing.assert_allclose(b.ydd, a.ydd, atol=1e-8)


def test_tau_scales_time(reach):
    p = reach["modified"]
    a = p.rollout(0.0025)
    b = p.rollout(0.005, tau=2.0)
    assert b.t[-1] == pytest.approx(2 * a.t[-1])
    np.testing.assert_allclose(b.y, a.y, atol=1e-12)
    np.testing.assert_allclose(b.yd, a.yd / 2, atol=1e-12)
    np.testing.assert_allclose(b.ydd, a.ydd / 4, atol=1e-10)


def test_select_is_the_same_motion(thesis_primitive):
    p = thesis_primitive
    full = p.rollout(0.005)
    for names in (("joints",), ("position", "quaternion"), ("quaternion", "joints")):
        sub = p.select(*names)
        cols = np.concatenate([np.arange(14)[p.layout.group(n).dof] for n in names])
        np.testing.assert_allclose(sub.rollout(0.005).y, full.y[:, cols], atol=1e-12)
        np.testing.assert_array_equal(sub.rmse, p.rmse[cols])
        assert sub.dof_names == tuple(p.dof_names[i] for i in cols)
    with pytest.raises(DmpError) as e:
        p.select("gripper")
    assert e.value.allowed == ("joints", "position", "quaternion")
    with pytest.raises(DmpError):
        p.select()
    with pytest.raises(DmpError):
        p.select("joints", "joints")


def test_public_attributes(thesis_primitive):
    p = thesis_primitive
    assert list(p.groups) == ["joints", "position", "quaternion"]
    assert p.groups["quaternion"].kind == "quaternion"
    assert len(p.dof_names) == p.n_dofs == 14
    assert p.start.shape == p.goal.shape == p.rmse.shape == (14,)
    assert p.duration == pytest.approx(6.75) and p.form == "modified"
    assert p.stiffness == 400.0 and p.damping == 40.0
    with pytest.raises(ValueError):
        p.weights[0, 0] = 1.0  # immutable
    assert "Primitive(" in repr(p)


def test_quaternion_start_and_goal_sign_does_not_matter(thesis_primitive):
    p = thesis_primitive.select("quaternion")
    a = p.rollout(0.01)
    b = p.rollout(0.01, start=-p.start, goal=-p.goal)
    np.testing.assert_allclose(a.y, b.y, atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    ({"start": [0.0]}, "start must have 2"),
    ({"goal": [0.0, np.nan]}, "goal contains NaN"),
    ({"tau": 0.0}, "tau"),
    ({"dt": -1.0}, "dt"),
    ({"duration": np.inf}, "duration"),
])
def test_bad_rollout_arguments(reach, kwargs, match):
    with pytest.raises(DmpError, match=match):
        reach["modified"].rollout(**kwargs)


def test_primitive_checks_its_parts(reach):
    d = reach["modified"]
    with pytest.raises(DmpError, match="weights must have shape"):
        Primitive(layout=d.layout, form="modified", stiffness=1.0, damping=1.0, alpha=1.0,
                  phase_end=0.01, duration=1.0, dt=0.01, alpha_goal=1.0, basis=d.basis,
                  weights=np.zeros((3, 2)), offset=d.offset, scale=d.scale, start=d.start,
                  goal=d.goal, rmse=None)

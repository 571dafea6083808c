"""Runner: online stepping, canonical coupling, collision/retreat/stop, pause, goal dynamics."""

from __future__ import annotations

import math
import time
import tracemalloc

import numpy as np
import pytest
from dmp_testdata import reach_demo
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdmp.errors import DmpError
from generator import Coupling, RunnerState, fit
from generator.orientation import euler_to_quat, quat_multiply

DT = 0.001
CROSSING = 0.02  # log law crosses zero at 2 cm of error in these tests


@pytest.fixture(scope="module")
def reach():
    t, y = reach_demo()
    return fit(t, y)


def _autonomous(**kw):
    kw.setdefault("force_threshold", 5.0)
    return Coupling.autonomous(b=0.9 / CROSSING**2, **kw)


def _run(runner, n, **step):
    ys, yds, ydds, phases, states = [], [], [], [], []
    for _ in range(n):
        y, yd, ydd = runner.step(DT, **step)
        ys.append(y.copy())
        yds.append(yd.copy())
        ydds.append(ydd.copy())
        phases.append(runner.phase)
        states.append(runner.state)
    return np.array(ys), np.array(yds), np.array(ydds), np.array(phases), states


def test_runner_without_coupling_is_the_rollout(thesis_primitive):
    p = thesis_primitive
    r = p.rollout()
    runner = p.runner()
    np.testing.assert_allclose(runner.y, r.y[0], atol=1e-15)
    ys, yds, ydds, phases, _ = _run(runner, len(r.t) - 1)
    np.testing.assert_allclose(ys, r.y[1:], atol=1e-10)
    np.testing.assert_allclose(yds, r.yd[1:], atol=1e-9)
    np.testing.assert_allclose(ydds[:, :10], r.ydd[1:, :10], atol=1e-7)
    np.testing.assert_allclose(phases, r.phase[1:], rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ys[:, 10:], axis=1), 1.0, atol=1e-12)


def test_substeps_follow_the_finer_rollout(reach):
    r = reach.rollout(DT / 4)
    runner = reach.runner(max_dt=DT / 4)
    ys, *_ = _run(runner, 400)
    np.testing.assert_allclose(ys, r.y[4:1601:4], atol=1e-10)


def test_outputs_are_read_only_views(reach):
    runner = reach.runner()
    y, yd, ydd = runner.step(DT)
    for a in (y, yd, ydd, runner.y):
        with pytest.raises(ValueError):
            a[0] = 1.0
    assert y is runner.step(DT)[0]  # the same buffer every tick: copy to keep


def test_infinite_or_nan_error_freezes_the_phase(reach):
    runner = reach.runner(coupling=Coupling(law="error", gamma=10.0))
    _run(runner, 100)
    s = runner.phase
    for bad in (np.full(2, np.inf), np.array([np.nan, 0.0])):
        *_, phases, states = _run(runner, 50, measured=bad)
        np.testing.assert_array_equal(phases, s)
        assert set(states) == {RunnerState.RUNNING}


def test_error_coupling_slows_the_phase(reach):
    plain, coupled = reach.runner(), reach.runner(coupling=Coupling(law="error", gamma=1e4))
    for _ in range(300):
        plain.step(DT)
        coupled.step(DT, measured=coupled.y + 0.01)  # 1 cm behind: rate 1 / (1 + 2)
    assert math.log(coupled.phase) == pytest.approx(math.log(plain.phase) / 3.0, rel=1e-3)


def test_force_gating_ignores_errors_without_contact(reach):
    plain = reach.runner()
    gated = reach.runner(coupling=_autonomous())
    for _ in range(500):
        plain.step(DT)
        gated.step(DT, measured=gated.y + 0.05, force=1.0)  # big error, light touch
    assert gated.phase == plain.phase and gated.state is RunnerState.RUNNING
    gated.step(DT, measured=gated.y + 0.05, force=10.0)  # now the force is felt
    assert gated.state is RunnerState.COLLIDED and gated.collisions == 1


def _blocked_run(runner, block_at=1.0, n=6000):
    """Robot tracks the command until ``block_at`` s, then is held by an obstacle; once the
    runner retreats the robot follows again and the contact force is gone."""
    blocked = None
    out = {"y": [], "phase": [], "state": [], "alpha": []}
    for i in range(n):
        if i * DT < block_at:
            meas, force = runner.y.copy(), 0.0
        elif runner.state in (RunnerState.RUNNING, RunnerState.COLLIDED) and blocked is None \
                or runner.collisions == 0:
            blocked = runner.y.copy() if blocked is None else blocked
            meas, force = blocked, 12.0
        else:
            meas, force = runner.y.copy(), 0.0
        runner.step(DT, measured=meas, force=force)
        for k, v in (("y", runner.y.copy()), ("phase", runner.phase), ("state", runner.state),
                     ("alpha", runner.alpha)):
            out[k].append(v)
        if runner.state is RunnerState.STOPPED and runner.speed == 0.0:
            break
    return {k: (np.array(v) if k != "state" else v) for k, v in out.items()}, blocked


def test_collision_latches_a_retreat_back_to_the_start_then_stops(reach):
    runner = reach.runner(coupling=_autonomous(retreat_time=None))
    out, blocked = _blocked_run(runner)
    states = out["state"]
    i_col = states.index(RunnerState.COLLIDED)
    assert states.count(RunnerState.COLLIDED) == 1 and runner.collisions == 1
    assert states[i_col + 1] is RunnerState.RETREATING
    assert out["alpha"][i_col] < 0.0  # negative decay rate: backwards in phase
    # it runs back along the phase all the way to the start and stops there
    assert np.all(np.diff(out["phase"][i_col:]) >= 0.0)
    assert out["phase"][-1] == 1.0 and states[-1] is RunnerState.STOPPED
    np.testing.assert_allclose(out["y"][-1], reach.start, atol=0.03)
    assert np.abs(out["y"][-1] - reach.start).max() < 0.1 * np.abs(blocked - reach.start).max()
    # and it never pushed far into the obstacle
    direction = (reach.goal - reach.start) / np.linalg.norm(reach.goal - reach.start)
    into = (out["y"][i_col:] - blocked) @ direction
    assert into.max() < 4 * CROSSING  # (the thesis's overdamped K=50, D=80 goes ~17x that)


def _pressed_run(runner, n=3000, hold_error=0.9 * CROSSING):
    """From 0.5 s on the robot presses on something that gives way only as far as keeps the
    tracking error at ``hold_error``: the log rate stays just above its zero crossing."""
    y0 = np.asarray(runner.y, float)
    e = np.full(y0.shape, hold_error / np.sqrt(y0.size))  # an error of norm hold_error
    first = None
    for i in range(n):
        pressed = i * DT >= 0.5
        meas = runner.y - e if pressed else runner.y.copy()
        runner.step(DT, measured=meas, force=12.0 if pressed else 0.0)
        if runner.collisions and first is None:
            first = i * DT
    return first


def test_a_phase_held_just_short_of_the_crossing_under_contact_is_a_collision(reach):
    """Against an obstacle met slowly the log law creeps: without the stall rule the arm
    would press on for good; with it, a rate below stall_rate under contact for stall_time
    latches the retreat."""
    creeping = reach.runner(coupling=_autonomous(stall_time=None))
    assert _pressed_run(creeping) is None and creeping.state is RunnerState.RUNNING
    assert 0.0 < creeping.alpha < 0.1 * reach.runner().alpha  # crawling, not stopped
    stalled = reach.runner(coupling=_autonomous(stall_time=0.25))
    t = _pressed_run(stalled)
    assert t is not None and 0.5 + 0.25 - 2 * DT <= t < 0.5 + 0.25 + 0.05, t
    assert stalled.collisions == 1 and stalled.state in (RunnerState.RETREATING,
                                                        RunnerState.STOPPED)
    lighter = reach.runner(coupling=_autonomous(stall_time=0.25))
    assert _pressed_run(lighter, hold_error=0.5 * CROSSING) is None  # a rate of ~0.5: slowed only
    with pytest.raises(DmpError):
        _autonomous(stall_time=0.0)
    with pytest.raises(DmpError):
        _autonomous(stall_rate=1.0)


def test_retreat_stops_after_retreat_time(reach):
    runner = reach.runner(coupling=_autonomous(retreat_time=0.3))
    out, _ = _blocked_run(runner)
    states = out["state"]
    i_col = states.index(RunnerState.COLLIDED)
    i_stop = states.index(RunnerState.STOPPED)
    assert (i_stop - i_col) * DT == pytest.approx(0.3, abs=2 * DT)
    assert out["phase"][i_stop] < 1.0
    with pytest.raises(DmpError, match="cannot resume"):
        runner.resume()


def test_guidance_saturates_never_reverses(reach):
    cp = Coupling.guidance(b=0.9 / CROSSING**2, force_threshold=2.0)
    runner = reach.runner(coupling=cp)
    _run(runner, 200, force=5.0)
    s = runner.phase
    *_, phases, states = _run(runner, 300, measured=runner.y + 0.2, force=5.0)  # pulled away
    np.testing.assert_array_equal(phases, s)  # pauses...
    assert runner.alpha == 0.0 and RunnerState.RETREATING not in states  # ...never reverses
    *_, phases, _ = _run(runner, 100)  # no force: no motion either
    np.testing.assert_array_equal(phases, s)
    *_, phases, _ = _run(runner, 100, force=5.0)  # pushed along the path: moves on
    assert phases[-1] < s


def test_pause_and_resume_are_smooth(reach):
    ref = reach.runner()
    ys_ref, yds_ref, ydds_ref, *_ = _run(ref, 3000)
    runner = reach.runner(ramp_time=0.2)
    ys1, yds1, *_ = _run(runner, 600)
    runner.pause()
    ys2, yds2, *_, states = _run(runner, 600)
    assert set(states) == {RunnerState.PAUSED}
    np.testing.assert_array_equal(yds2[-200:], 0.0)  # held still...
    assert np.all(ys2[-200:] == ys2[-1])
    runner.resume()
    ys3, yds3, *_, states = _run(runner, 4000)
    ys = np.concatenate([ys1, ys2, ys3])
    yds = np.concatenate([yds1, yds2, yds3])
    max_step = np.abs(np.diff(ys_ref, axis=0)).max()
    assert np.abs(np.diff(ys, axis=0)).max() <= max_step * 1.01  # no jump in position
    max_acc = np.abs(ydds_ref).max()
    assert np.abs(np.diff(yds, axis=0)).max() <= 1.5 * max_acc * DT  # no velocity step
    assert runner.done


def test_goal_dynamics_keep_the_acceleration_continuous(reach):
    def jerk_and_peak(alpha_goal):
        runner = reach.runner(alpha_goal=alpha_goal)
        _, _, a1, *_ = _run(runner, 500)
        runner.set_goal(reach.goal + np.array([0.3, 0.3]))
        _, _, a2, *_ = _run(runner, 4500)
        acc = np.concatenate([a1, a2])
        np.testing.assert_allclose(runner.y, reach.goal + 0.3, atol=1e-3)
        return np.abs(np.diff(acc, axis=0)).max(), np.abs(a2).max()

    jerk_step, peak_step = jerk_and_peak(math.inf)
    jerk_dyn, peak_dyn = jerk_and_peak(None)  # the primitive's alpha_goal
    assert jerk_dyn < jerk_step / 5  # no acceleration step
    assert peak_dyn < peak_step / 2  # and a bounded acceleration peak


def test_set_goal_on_a_quaternion_group(thesis_primitive):
    p = thesis_primitive.select("position", "quaternion")
    runner = p.runner()
    _run(runner, 2000)
    goal = p.goal.copy()
    goal[3:] = quat_multiply(euler_to_quat(0.3, 0.2, -0.4), p.goal[3:])
    runner.set_goal(-goal)  # sign does not matter
    ys, *_ = _run(runner, 12000)
    np.testing.assert_allclose(np.linalg.norm(ys[:, 3:], axis=1), 1.0, atol=1e-12)
    assert abs(abs(np.dot(ys[-1, 3:], goal[3:])) - 1.0) < 1e-6
    np.testing.assert_allclose(runner.goal[3:], goal[3:], atol=1e-9)
    assert np.abs(np.diff(ys, axis=0)).max() < 0.01


def test_done_after_the_duration(reach):
    runner = reach.runner(tau=1.5)
    *_, states = _run(runner, int(1.5 * reach.duration / DT) - 5)
    assert RunnerState.DONE not in states and not runner.done
    *_, states = _run(runner, 3000)
    assert runner.done and runner.state is RunnerState.DONE
    np.testing.assert_allclose(runner.y, reach.goal, atol=1e-3)


def test_forced_retreat_and_stop(reach):
    runner = reach.runner()
    _run(runner, 800)
    s = runner.phase
    runner.retreat()
    *_, phases, states = _run(runner, 200)
    assert states[-1] is RunnerState.RETREATING and np.all(np.diff(phases) > 0) and phases[0] > s
    runner.stop()
    *_, states = _run(runner, 300)
    assert states[-1] is RunnerState.STOPPED and runner.speed == 0.0
    with pytest.raises(DmpError):
        runner.retreat()


def test_bad_step_arguments(reach):
    runner = reach.runner(coupling=_autonomous())
    for dt in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(DmpError, match="dt"):
            runner.step(dt)
    with pytest.raises(DmpError, match="measured"):
        runner.step(DT, measured=np.zeros(3), force=10.0)
    with pytest.raises(DmpError, match="goal"):
        runner.set_goal([1.0])
    with pytest.raises(DmpError, match="coupling"):
        reach.runner(coupling={"law": "log"})
    with pytest.raises(DmpError, match="unknown DOF"):
        reach.runner(coupling=Coupling(law="log", dofs=("elbow",)))
    with pytest.raises(DmpError, match="tau"):
        reach.runner(tau=-1.0)


ops = st.lists(st.tuples(
    st.sampled_from(["step", "step", "step", "pause", "resume", "retreat", "goal", "stop"]),
    st.floats(1e-4, 0.05), st.floats(-0.5, 0.5), st.floats(0.0, 20.0)), max_size=60)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=ops, mode=st.sampled_from(["autonomous", "guidance", "error", "plain"]))
def test_phase_stays_in_range_whatever_happens(thesis_primitive, ops, mode):
    p = thesis_primitive.select("position", "quaternion")
    cp = {"plain": Coupling(), "error": Coupling(law="error", gamma=100.0),
          "autonomous": _autonomous(dofs=("position",), retreat_time=0.05),
          "guidance": Coupling.guidance(dofs=("position",), b=0.9 / CROSSING**2)}[mode]
    runner = p.runner(coupling=cp, max_dt=0.01)
    commanded_retreat = False
    for op, dt, err, force in ops:
        if op == "step":
            meas = runner.y.copy()
            meas[:3] += err
            runner.step(dt, measured=meas, force=force)
        elif op == "goal":
            g = p.goal.copy()
            g[:3] += err
            runner.set_goal(g)
        elif op == "resume":
            if runner.state is not RunnerState.STOPPED:
                runner.resume()
        elif op == "retreat":
            if runner.state is not RunnerState.STOPPED:
                runner.retreat()  # an explicit command: allowed even in guidance
                commanded_retreat = True
        else:
            getattr(runner, op)()
        assert 0.0 <= runner.phase <= 1.0
        assert np.all(np.isfinite(runner.y))
        assert abs(np.linalg.norm(runner.y[3:]) - 1.0) < 1e-9
        if mode == "guidance" and not commanded_retreat:
            assert runner.alpha >= 0.0  # the coupling itself never reverses


def test_no_allocation_storm_per_step(thesis_primitive):
    runner = thesis_primitive.runner(coupling=_autonomous(dofs=("position",)))
    meas = thesis_primitive.start.copy()
    for _ in range(200):
        runner.step(DT, measured=meas, force=1.0)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for _ in range(2000):
            runner.step(DT, measured=meas, force=1.0)
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 4096 and peak - before < 16384


def test_step_cost_smoke(thesis_primitive):
    """Real figures come from ``python -m cdmp.apps.bench_dmp``; this only catches a
    regression by an order of magnitude (shared CI machines are noisy)."""
    runner = thesis_primitive.runner(coupling=_autonomous(dofs=("position",)))
    meas = thesis_primitive.start.copy()
    times = []
    for _ in range(2000):
        t0 = time.perf_counter()
        runner.step(DT, measured=meas, force=1.0)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 300e-6


def test_a_too_long_dt_is_split_so_setpoints_never_diverge(reach):
    fine = reach.rollout(0.001, duration=4.0)
    runner = reach.runner()
    for i in range(20):  # 0.2 s per call: twice forward Euler's stability limit
        runner.step(0.2)
        np.testing.assert_allclose(runner.y, fine.y[200 * (i + 1)], atol=0.05)
    np.testing.assert_allclose(runner.y, reach.goal, atol=2e-3)


# ------------------------------------------------------------------ robot guidance stays put
# A 0.2 m minimum-jerk reach in 1 s (peak 0.375 m/s at 0.5 s), K, D of our defaults and of
# the thesis's Table 5.4. Before the time coupling, letting go at the peak coasted the
# command 37.5 mm (K 400, D 40) and 430 mm in 2 s (K 50, D 80) with the phase frozen.
STAY_KD = [(400.0, 40.0), (50.0, 80.0)]
PUSH = 10.0  # [N], above guidance's 2 N threshold


def _line(k: float, d: float):
    t = np.linspace(0.0, 1.0, 1001)
    mj = 10 * t**3 - 15 * t**4 + 6 * t**5
    return fit(t, np.column_stack([0.2 * mj, 0.0 * mj, 0.0 * mj]), stiffness=k, damping=d)


def _guided(runner, n, force, offset=lambda i: 0.0):
    """``n`` steps pushed with ``force(i)`` [N], the arm measured at the command plus
    ``offset(i)`` [m] sideways; returns the commands and the rates."""
    ys, rates = [], []
    for i in range(n):
        m = runner.y.copy()
        m[1] += offset(i)
        y, _, _ = runner.step(DT, measured=m, force=force(i))
        ys.append(y.copy())
        rates.append(runner.rate)
    return np.array(ys), np.array(rates)


def _still_after(ys, rates, start: int) -> tuple[int, float]:
    """First step from ``start`` with rate 0, and the command's drift [m] over 2 s from it."""
    i0 = start + int(np.argmax(rates[start:] == 0.0))
    assert rates[i0] == 0.0, "the rate never reached 0"
    return i0, float(np.linalg.norm(ys[i0 + 2000] - ys[i0]))


def _accel(ys):
    return np.diff(ys, 2, axis=0) / DT**2


@pytest.mark.parametrize(("k", "d"), STAY_KD)
def test_guidance_release_stops_the_command_where_it_is(k, d):
    runner = _line(k, d).runner(coupling=Coupling.guidance())
    gate = runner._coupling.gate_time
    ys, rates = _guided(runner, 3000, lambda i: PUSH if i < 500 else 0.0)
    speed = np.linalg.norm(ys[499] - ys[498]) / DT
    assert speed > 0.35  # let go near the peak speed
    i0, drift = _still_after(ys, rates, 500)
    assert (i0 - 500) * DT <= gate + DT  # the rate is 0 gate_time after letting go...
    assert drift < 1e-3  # ...and the command stays put (was 37.5 / 430 mm)
    braking = np.linalg.norm(ys[i0] - ys[499])
    assert braking <= 1.05 * speed * gate / 2  # a smoothstep's stop: speed * gate_time / 2
    acc = _accel(ys[400:i0 + 50])
    assert np.abs(acc).max() <= 1.5 / gate * speed * 1.1  # no velocity step at letting go


@pytest.mark.parametrize(("k", "d"), STAY_KD)
def test_guidance_large_deviation_stops_the_command_where_it_is(k, d):
    # pushed all along; from 0.4 s the arm is pulled sideways at 0.1 m/s until the error
    # saturates the log law at 0 (2 cm)
    runner = _line(k, d).runner(coupling=Coupling.guidance(b=0.9 / CROSSING**2))
    ys, rates = _guided(runner, 3000, lambda i: PUSH,
                        offset=lambda i: min(max(i - 400, 0) * DT * 0.1, 0.03))
    i0, drift = _still_after(ys, rates, 400)
    assert drift < 1e-3
    assert np.all(rates[i0:] == 0.0)  # pulled away, it never moves on or back


@pytest.mark.parametrize(("k", "d"), STAY_KD)
def test_guidance_push_again_moves_on_without_a_step(k, d):
    prim = _line(k, d)
    runner = prim.runner(coupling=Coupling.guidance())
    gate = runner._coupling.gate_time
    push = lambda i: PUSH if i < 500 or i >= 1500 else 0.0  # noqa: E731
    ys, rates = _guided(runner, 3500, push)
    i0 = 500 + int(np.argmax(rates[500:] == 0.0))
    assert i0 < 1000 and np.linalg.norm(ys[1499] - ys[i0]) < 1e-3  # still until pushed
    acc = _accel(ys)
    # what the ramps imply: the demonstration's own acceleration plus the gate's
    # d(rate)/dt = 1.5 / gate_time times the DMP velocity held through the stop
    ref, _ = _guided(prim.runner(), 1000, lambda i: 0.0)
    held = np.linalg.norm(ys[499] - ys[498]) / DT
    bound = np.abs(_accel(ref)).max() + 1.5 / gate * held
    around = acc[1400:1700]
    assert np.abs(around).max() <= 1.05 * bound
    # no acceleration step: it changes at most by the ramps' jerk over a step
    jerk = np.abs(np.diff(_accel(ref), axis=0)).max() / DT + 6.0 / gate**2 * held
    assert np.abs(np.diff(around, axis=0)).max() <= 1.5 * jerk * DT
    assert rates[-1] > 0.99 and ys[-1, 0] > ys[1499, 0] + 0.05  # moving on at full rate


@pytest.mark.parametrize(("k", "d"), STAY_KD)
def test_pause_stops_the_command_where_it_is_and_resumes_without_a_step(k, d):
    prim = _line(k, d)
    runner = prim.runner(coupling=Coupling.autonomous(), ramp_time=0.2)
    ys, sp = [], []
    for i in range(4000):
        if i == 500:
            runner.pause()
        if i == 3000:
            runner.resume()
        y, _, _ = runner.step(DT, measured=runner.y.copy(), force=0.0)
        ys.append(y.copy())
        sp.append(runner.speed)
    ys, sp = np.array(ys), np.array(sp)
    _, drift = _still_after(ys, sp, 500)
    assert drift < 1e-3
    acc = _accel(ys)
    ref, _ = _guided(prim.runner(), 1000, lambda i: 0.0)
    held = np.linalg.norm(ys[499] - ys[498]) / DT
    bound = np.abs(_accel(ref)).max() + 1.5 / 0.2 * held
    assert np.abs(acc[400:]).max() <= 1.05 * bound


def test_guidance_pushed_ahead_along_the_path_moves_on_and_behind_stops():
    # the arm pushed 3 cm (beyond the 2 cm crossing) ahead along the path is not a deviation;
    # held 3 cm behind it is
    def run(offset):
        runner = _line(400.0, 40.0).runner(coupling=Coupling.guidance(b=0.9 / CROSSING**2))
        _guided(runner, 200, lambda i: PUSH)
        ys, rates = [], []
        for _ in range(300):
            m = runner.y.copy()
            m[0] += offset
            y, _, _ = runner.step(DT, measured=m, force=PUSH)
            ys.append(y[0])
            rates.append(runner.rate)
        return np.array(ys), np.array(rates)

    ys, rates = run(+0.03)
    assert rates.min() > 0.99 and ys[-1] - ys[0] > 0.05
    ys, rates = run(-0.03)
    assert rates[-1] == 0.0 and ys[-1] - ys[0] < 0.01

"""The driver contract core: guard, watchdog, status, counters."""

from __future__ import annotations

import math
import re
import time

import msgpack
import numpy as np
import pytest
from fuzzcases import repack

from cdmp.protocol import (
    SCHEMA_VERSION,
    ClockMode,
    DriverState,
    DriverStatus,
    JointCommand,
    decode,
    encode,
)
from drivers.contract import IIWA14_LIMITS, DriverCore, Measured, Setpoint

HOME = np.array([0.0, 0.785398, 0.0, -1.5708, 0.0, 0.0, 0.0])


def _measured(q=HOME, t=0.0):
    z = np.zeros(7)
    return Measured(robot_time=t, q=np.array(q, float), qd=z, tau_measured=z, tau_ext=z,
                    wrench_tcp=np.zeros(6), tcp_pose=np.array([0.5, 0, 0.6, 1, 0, 0, 0.0]))


def _cmd(seq, q, *, stamp=None, k=300.0, d=0.9, tau_ff=None, state_seq=-1):
    return encode(JointCommand(seq=seq, stamp=time.time() if stamp is None else stamp,
                               q_des=np.asarray(q, float), stiffness=np.full(7, k),
                               damping_ratio=np.full(7, d), tau_ff=tau_ff,
                               state_seq=state_seq))


@pytest.fixture
def core():
    c = DriverCore(dt=0.001, command_timeout=0.02)
    c.start(_measured())
    return c


def test_start_adopts_measured_pose_and_is_idle(core):
    assert core.status is DriverStatus.IDLE
    assert np.array_equal(core.setpoint.q_des, HOME)


def test_small_step_is_accepted_and_commands(core):
    m = _measured()
    assert core.offer(_cmd(1, HOME + 0.001), 0.001, m)
    sp = core.update(0.001, m)
    assert core.status is DriverStatus.COMMANDING
    assert np.allclose(sp.q_des, HOME + 0.001)
    assert core.last_command_seq == 1


@pytest.mark.parametrize(
    "make,reason",
    [
        (lambda: b"\x93garbage", "bad_payload"),
        (lambda: msgpack.packb({"_t": "JointCommand", "_v": SCHEMA_VERSION, "seq": 1}),
         "bad_payload"),
        (lambda: _nan_payload(), "bad_payload"),
        (lambda: _cmd(1, np.r_[HOME[:6], math.radians(175)]), "joint_limit"),
        (lambda: _cmd(1, np.r_[3.0, HOME[1:]]), "joint_limit"),
        (lambda: _cmd(1, HOME + 0.05), "step"),
        (lambda: _raw(stiffness=np.full(7, 6000.0)), "bad_payload"),  # beyond the schema range
        (lambda: _cmd(1, HOME, d=0.05), "damping"),
        (lambda: _cmd(1, HOME, stamp=time.time() - 5.0), "stale"),
        (lambda: _cmd(1, HOME, tau_ff=np.full(7, 100.0)), "torque"),
    ],
)
def test_guard_rejects_counts_and_keeps_setpoint(core, make, reason):
    m = _measured()
    assert not core.offer(make(), 0.001, m)
    assert core.counters.values[f"rejected_{reason}"] == 1
    assert core.counters.values["rejected"] == 1
    assert reason in core.reason
    assert np.array_equal(core.update(0.001, m).q_des, HOME)
    assert core.status is DriverStatus.IDLE
    assert [r.value for r, _ in core.drain_rejections()] == [reason]


def _raw(**arrays):
    """A command payload with arrays written past the encoder's validation."""
    return repack(_cmd(1, HOME), JointCommand, **arrays)  # in the wire layout (the block)


def _nan_payload():
    return _raw(q_des=np.r_[np.nan, HOME[1:]])


def test_stiffness_above_sunrise_maximum_is_refused():
    c = DriverCore(IIWA14_LIMITS.__class__(**{**IIWA14_LIMITS.__dict__, "stiffness_max": 1000}))
    c.start(_measured())
    assert not c.offer(_cmd(1, HOME, k=2000.0), 0.001, _measured())
    assert c.counters.values["rejected_stiffness"] == 1


def test_out_of_order_and_duplicate_seq_are_stale(core):
    m = _measured()
    assert core.offer(_cmd(5, HOME), 0.001, m)
    assert not core.offer(_cmd(5, HOME), 0.002, m)
    assert not core.offer(_cmd(4, HOME), 0.002, m)
    assert core.counters.values["rejected_stale"] == 2
    assert core.offer(_cmd(6, HOME), 0.002, m)


def test_step_allowance_grows_with_elapsed_time_up_to_the_timeout(core):
    m = _measured()
    assert core.offer(_cmd(1, HOME), 0.0, m)
    v = IIWA14_LIMITS.qd_max[0]
    # 10 ms later a step of 1.2 x v x 10 ms is legal (slack 1.5)
    assert core.offer(_cmd(2, np.r_[1.2 * v * 0.01, HOME[1:]]), 0.01, m)


def test_watchdog_holds_measured_pose_after_timeout(core):
    m = _measured()
    assert core.offer(_cmd(1, HOME + 0.001), 0.0, m)
    core.update(0.019, m)
    assert core.status is DriverStatus.COMMANDING
    drifted = _measured(HOME + 0.003)
    sp = core.update(0.0211, drifted)
    assert core.status is DriverStatus.HOLD
    assert np.allclose(sp.q_des, HOME + 0.003)  # holds where the robot is, no jump back
    assert core.counters.values["watchdog_trips"] == 1
    assert "watchdog" in core.reason
    assert sp.stiffness[0] == 300.0  # with its current impedance


def test_resume_from_hold_only_close_to_held_pose(core):
    m = _measured()
    core.offer(_cmd(1, HOME), 0.0, m)
    core.update(0.05, m)
    assert core.status is DriverStatus.HOLD
    seen = core.state(m).seq  # the generator sees the HOLD in this state
    assert not core.offer(_cmd(2, HOME + 0.02, state_seq=seen), 0.06, m)
    assert core.counters.values["rejected_far_from_hold"] == 1
    assert core.status is DriverStatus.HOLD
    assert core.offer(_cmd(3, HOME + 0.005, state_seq=seen), 0.07, m)
    assert core.status is DriverStatus.COMMANDING


def test_a_backlog_from_before_the_hold_does_not_leave_it(core):
    """A stalled link releases commands computed before the generator saw the HOLD: close
    to the held pose or not, they are refused as stale; the first computed from a state that
    showed the HOLD resumes."""
    m = _measured()
    before = core.state(m).seq
    core.offer(_cmd(1, HOME, state_seq=before), 0.0, m)
    core.update(0.05, m)
    assert core.status is DriverStatus.HOLD
    for seq in (2, 3):  # within the resume tolerance, but from before the hold
        assert not core.offer(_cmd(seq, HOME + 0.001, state_seq=before), 0.05 + seq * 1e-3, m)
    assert core.counters.values["rejected_stale"] == 2
    assert "before the HOLD" in core.reason and core.status is DriverStatus.HOLD
    assert not core.offer(_cmd(4, HOME), 0.055, m)  # answering no state at all: refused too
    seen = core.state(m)
    assert seen.status is DriverStatus.HOLD
    assert core.offer(_cmd(5, HOME + 0.001, state_seq=seen.seq), 0.056, m)
    assert core.status is DriverStatus.COMMANDING


def test_fault_refuses_everything_until_cleared(core):
    m = _measured()
    core.fault("FRI session left COMMANDING_ACTIVE")
    assert not core.offer(_cmd(1, HOME), 0.0, m)
    assert core.status is DriverStatus.FAULT
    core.clear_fault(m)
    assert core.status is DriverStatus.HOLD
    assert core.offer(_cmd(2, HOME, state_seq=core.state(m).seq), 0.001, m)


def test_state_message_carries_contract_fields(core):
    m = _measured()
    core.offer(b"junk", 0.0, m)
    s = decode(encode(core.state(m)), DriverState)
    assert s.status is DriverStatus.IDLE and s.clock is ClockMode.REALTIME
    assert s.counters["rejected"] == 1
    assert s.seq == 1 and s.last_command_seq == -1
    assert np.array_equal(s.q_cmd, HOME)


def test_sim_backend_cycle_is_a_whole_number_of_physics_steps():
    from cdmp.errors import ConfigError
    from drivers.mujoco.driver import SimBackend

    with pytest.raises(ConfigError, match="outside"):
        SimBackend(cycle_ms=20.0)
    with pytest.raises(ConfigError, match="whole number"):
        SimBackend(cycle_ms=2.5).open()
    backend = SimBackend(cycle_ms=3.0)
    m0 = backend.open()
    try:
        assert backend.dt == pytest.approx(0.003) and backend.substeps == 3
        hold = Setpoint(m0.q.copy(), np.full(7, 300.0), np.full(7, 0.7))
        m1 = backend.cycle(hold)
        assert m1.robot_time == pytest.approx(m0.robot_time + 0.003)  # three 1 ms steps
    finally:
        backend.close()


# ---------------------------------------------------------------------- extrapolation
V = np.array([0.2, -0.1, 0.3, 0.25, -0.4, 0.5, 0.6])  # a joint velocity [rad/s]
DT = 0.001


def _ramp(seq: int) -> np.ndarray:
    """The command stream of a constant-velocity motion: command ``seq`` at ``seq`` ms."""
    return HOME + V * seq * DT


def _run(core: DriverCore, seqs, *, t0: int = 0) -> list[np.ndarray]:
    """One driver cycle per entry of ``seqs`` (robot time (t0 + i) ms): offer command ``seq``
    (``None``: nothing arrived) and update; returns the applied setpoints."""
    out = []
    for i, seq in enumerate(seqs):
        t = (t0 + i) * DT
        if seq is not None:
            core.offer(_cmd(seq, _ramp(seq)), t, _measured(t=t))
        out.append(core.update(t, _measured(t=t)).q_des.copy())
    return out


def test_a_lost_command_is_extrapolated_from_the_last_velocity_and_counted(core):
    applied = _run(core, [1, 2, 3, None, 5, None, None, 8, 9])
    # each cycle applies the command of its own millisecond, lost or not: no hold, no double
    # step (sample and hold would repeat 3, then step 3 -> 5)
    for i, q in enumerate(applied):
        assert np.allclose(q, _ramp(i + 1), atol=1e-12), i
    assert core.counters.values["extrapolated"] == 3
    assert core.last_command_seq == 9
    assert core.counters.values.get("rejected", 0) == 0  # the step back onto the stream is legal


def test_extrapolation_stops_after_a_few_cycles_and_the_watchdog_still_holds(core):
    n = core.extrapolate_cycles
    applied = _run(core, [1, 2] + [None] * 30)
    assert core.counters.values["extrapolated"] == n
    far = _ramp(2 + n)
    for q in applied[2 + n - 1:19]:  # held where the extrapolation stopped: no jump back
        assert np.allclose(q, far, atol=1e-12)
    # the watchdog counts from the last accepted command (robot time 1 ms, timeout 20 ms)
    assert core.status is DriverStatus.HOLD and core.counters.values["watchdog_trips"] == 1
    assert np.allclose(applied[-1], HOME)  # holds the measured pose, as before


def test_extrapolation_never_leaves_the_joint_limits_or_the_top_speed():
    c = DriverCore(dt=DT, command_timeout=0.02, extrapolate_cycles=10)
    hi = IIWA14_LIMITS.q_max - IIWA14_LIMITS.margin
    near = np.r_[HOME[:6], hi[6] - 0.01]
    c.start(_measured(near))
    m = _measured(near)
    top = IIWA14_LIMITS.qd_max[6] * DT
    # A7 steps 1.4 x its top speed per cycle (the guard's slack allows 1.5): the guess is
    # capped at the top speed, and stops at the limit minus the margin
    assert c.offer(_cmd(1, near), 0.0, m)
    c.update(0.0, m)
    assert c.offer(_cmd(2, near + np.r_[np.zeros(6), 1.4 * top]), DT, m)
    c.update(DT, m)
    q = [c.update(k * DT, m).q_des[6] for k in range(2, 8)]
    assert np.diff([near[6] + 1.4 * top, *q]).max() <= top + 1e-12
    assert max(q) == pytest.approx(hi[6]) and c.counters.values["extrapolated"] == 6


def test_no_extrapolation_from_hold_or_without_a_known_velocity(core):
    m = _measured()
    assert core.offer(_cmd(1, HOME + 0.001), 0.0, m)
    for k in range(1, 4):  # one command: no velocity known, the setpoint holds
        assert np.allclose(core.update(k * DT, m).q_des, HOME + 0.001)
    core.hold(HOME, "test")
    seen = core.state(m).seq
    assert core.offer(_cmd(2, HOME + 0.002, state_seq=seen), 0.005, m)  # resumes from HOLD
    core.update(0.005, m)
    assert np.allclose(core.update(0.006, m).q_des, HOME + 0.002)  # from HOLD: none known
    assert core.counters.values.get("extrapolated", 0) == 0


def test_a_refused_command_is_a_missing_one_and_zero_cycles_is_sample_and_hold(core):
    _run(core, [1, 2])
    m = _measured(t=0.002)
    assert not core.offer(_cmd(2, _ramp(2)), 0.002, m)  # a duplicate: refused as stale
    assert np.allclose(core.update(0.002, m).q_des, _ramp(3))
    hold = DriverCore(dt=DT, command_timeout=0.02, extrapolate_cycles=0)
    hold.start(_measured())
    applied = _run(hold, [1, 2, None, 4])
    assert np.allclose(applied[2], _ramp(2)) and np.allclose(applied[3], _ramp(4))
    assert hold.counters.values.get("extrapolated", 0) == 0


@pytest.mark.parametrize("bad", [-1, 21, 2.5, True])
def test_extrapolate_cycles_is_checked(bad):
    from cdmp.errors import ConfigError

    with pytest.raises(ConfigError, match="extrapolate_cycles"):
        DriverCore(extrapolate_cycles=bad)


def _vector_verdict(c: DriverCore, cmd: JointCommand, now: float) -> str:
    """The guard's checks written with numpy vectors, as they were before the guard moved to
    Python floats: the reference of the test below (first failing check, or "ok")."""
    lim = c.limits
    q = cmd.q_des
    bad = (q < c._lo) | (q > c._hi)
    if bad.any():
        return f"joint_limit A{int(np.argmax(bad)) + 1}"
    if cmd.stiffness.max() > lim.stiffness_max:
        return "stiffness"
    d = cmd.damping_ratio
    if d.min() < lim.damping_min or d.max() > lim.damping_max:
        return "damping"
    if cmd.tau_ff is not None and (np.abs(cmd.tau_ff) > lim.tau_max).any():
        return "torque"
    if c.status is DriverStatus.HOLD:
        step = np.abs(q - c._q_hold)
        return f"far_from_hold A{int(np.argmax(step)) + 1}" \
            if step.max() > lim.resume_tolerance else "ok"
    elapsed = min(max(now - c._last_cmd_time, c.dt), c.command_timeout)
    step, allowed = np.abs(q - c._q_cmd), lim.step_slack * lim.qd_max * elapsed
    return f"step A{int(np.argmax(step / allowed)) + 1}" if (step > allowed).any() else "ok"


def test_the_guard_judges_seeded_commands_at_its_bounds_as_the_vector_checks_do():
    """2000 seeded random commands, each one value drawn on or about a bound (a joint limit,
    the step allowance, the stiffness or damping range, the torque limit, the resume
    tolerance) from a driver commanding or holding: the guard refuses exactly those the
    vector form of its checks refuses, naming the same check and the same joint."""
    rng = np.random.default_rng(20261218)
    # a stiffness bound within the schema's range, so that both sides of it reach the guard
    lim = IIWA14_LIMITS.__class__(**{**IIWA14_LIMITS.__dict__, "stiffness_max": 1000.0})
    seen = {}
    for i in range(2000):
        c = DriverCore(lim, dt=0.001, command_timeout=0.02)
        m = _measured()
        c.start(m)
        assert c.offer(_cmd(1, HOME), 0.0, m)
        if i % 5 == 4:
            c.hold(HOME, "test")
        now = float(rng.choice([0.001, 0.004, 0.03]))
        q = HOME + rng.uniform(-1e-4, 1e-4, 7)
        k = np.full(7, 300.0)
        d = np.full(7, 0.9)
        tau_ff = None
        j, j2 = (int(v) for v in rng.choice(7, 2, replace=False))  # two joints at a bound
        ulp = float(rng.choice([-1.0, 0.0, 1.0])) * float(rng.choice([1e-12, 1e-9, 1e-6]))
        ulp2 = float(rng.choice([-1.0, 1.0])) * float(rng.choice([1e-12, 1e-9, 1e-6]))
        what = int(rng.integers(6))
        if what == 0:  # a joint limit, either side (which joint is named: the first over)
            for jj, u in ((j, ulp), (j2, ulp2)):
                q[jj] = (c._lo[jj] if rng.random() < 0.5 else c._hi[jj]) + u
        elif what == 1:  # the step allowance (from the last command, HOME): the joint named
            elapsed = min(max(now, c.dt), c.command_timeout)  # is the one most over it
            for jj, u in ((j, ulp), (j2, ulp2 * rng.uniform(1, 1e3))):
                q[jj] = HOME[jj] + float(rng.choice([-1, 1])) * (
                    lim.step_slack * lim.qd_max[jj] * elapsed + u)
        elif what == 2:
            k[j] = lim.stiffness_max + ulp * 1e3
        elif what == 3:
            d[j] = (lim.damping_min if rng.random() < 0.5 else lim.damping_max) + ulp
        elif what == 4:
            tau_ff = np.zeros(7)
            tau_ff[j] = float(rng.choice([-1, 1])) * (lim.tau_max[j] + ulp * 1e2)
        else:  # the resume tolerance (from HOLD: the joint named is the farthest)
            q[j] = HOME[j] + lim.resume_tolerance + ulp
            q[j2] = HOME[j2] - lim.resume_tolerance - ulp2 * rng.uniform(1, 1e3)
        try:
            payload = encode(JointCommand(seq=2, stamp=time.time(), q_des=q, stiffness=k,
                                          damping_ratio=d, tau_ff=tau_ff, state_seq=10**6))
        except Exception:  # noqa: BLE001 - beyond the schema's range: the decoder's to refuse
            continue
        cmd = decode(payload, JointCommand)
        want = _vector_verdict(c, cmd, now)
        accepted = c.offer(payload, now, m)
        got = "ok" if accepted else c.reason.split("(")[1].split(")")[0]
        assert got == want.split(" ")[0], (i, what, j, j2, ulp, c.reason)
        if " A" in want:  # the same joint named
            assert re.search(rf"\b{want.split(' ')[1]}\b", c.reason), (want, c.reason)
        seen[want.split(" ")[0]] = seen.get(want.split(" ")[0], 0) + 1
    # every verdict was exercised on both sides of its bound
    assert set(seen) >= {"ok", "joint_limit", "step", "stiffness", "damping", "torque",
                         "far_from_hold"}, seen

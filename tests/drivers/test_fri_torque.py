"""The FRI driver in TORQUE client command mode, on real UDP against the fake controller (in
lockstep: tests/_lib/fri_lockstep.py, so a loaded machine cannot drop the link quality): the
Sunrise side it configures, the joint impedance law honouring each setpoint's stiffness
(hand guidance gives way to a push, the hold stiffness does not), bad gains refused and
held, the Sunrise hold after the overlay, and the configuration paths (cell file key, CLI
flag). Judged in robot time."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

import drivers.fri.driver as fri_driver
from cdmp.config import CellConfig, override
from cdmp.robot import iiwa14
from drivers.cli import parser as _parser
from drivers.contract import Setpoint
from drivers.fri.driver import FriBackend, FriConfig, make_backend
from drivers.fri.session import ClientCommandMode, SessionState
from drivers.fri.transport import NativeTransport
from tests._lib.fri_lockstep import LockstepFake
from tests._lib.fri_ports import quiet_fri_port

HAND = np.array(iiwa14.HAND_STIFFNESS)
AUTO = np.array(iiwa14.AUTONOMOUS_STIFFNESS)
ZETA = np.array(iiwa14.DAMPING_RATIO)
PUSH = {"body": "tcp", "wrench": [0.0, 10.0, 0.0, 0.0, 0.0, 0.0], "duration": 0.3}


def _cell(mode: str):
    port = quiet_fri_port()
    config = FriConfig(port=port, send_period=0.002, command_mode=mode, activate_timeout=60.0,
                       receive_timeout=10.0)
    return config, FriBackend(config, transport=NativeTransport(port=port, probe=0.05))


def _run(backend, seconds: float, setpoint: Setpoint, cycles: list | None = None):
    """Cycle for ``seconds`` of robot time; the last measurement (``cycles`` gets the
    number of cycles)."""
    m = backend._measured
    t_end = m.robot_time + seconds
    n = 0
    while m.robot_time < t_end - 1e-9:
        m = backend.cycle(setpoint)
        n += 1
        assert backend.fault() == "", backend.fault()
    if cycles is not None:
        cycles.append(n)
    return m


def test_torque_mode_sets_sunrise_to_zero_stiffness_and_holds_with_the_configured():
    config = FriConfig(command_mode="TORQUE", stiffness=(200.0,) * 7)
    cell = config.fake_cell()
    assert cell.command_mode is ClientCommandMode.TORQUE
    assert cell.stiffness == (0.0,) * 7  # Sunrise adds only gravity compensation
    assert cell.hold_stiffness == (200.0,) * 7  # ... and holds with this after the overlay
    assert config.stiffness == (200.0,) * 7
    position = FriConfig(stiffness=(200.0,) * 7).fake_cell()
    assert position.stiffness == (200.0,) * 7 and position.hold_stiffness is None


def test_the_cell_file_and_the_cli_choose_torque_mode():
    cell = override(CellConfig(), {"driver.kind": "fri", "driver.fri.command_mode": "torque"})
    argv = list(cell.process_argv()["driver"])
    assert argv[argv.index("--command-mode") + 1] == "torque"
    args = _parser().parse_args(argv[argv.index("driver") + 1:])
    assert make_backend(args).config.command_mode is ClientCommandMode.TORQUE
    default = CellConfig().process_argv()["driver"]
    assert "--command-mode" not in default
    assert make_backend(argparse.Namespace()).config.command_mode is ClientCommandMode.POSITION


@pytest.mark.parametrize("mode", ["TORQUE", "POSITION"])
def test_hand_guidance_stiffness_gives_way_to_a_push_only_in_torque_mode(mode):
    config, backend = _cell(mode)
    with LockstepFake(config.fake_cell(), config.port) as fake:
        try:
            q0 = backend.open().q.copy()
            guide = Setpoint(q0, HAND, ZETA)
            m = _run(backend, 0.4, guide)
            # gravity is the robot's: the law at q_des = q holds the arm exactly (no sag)
            assert np.abs(m.q - q0).max() < 1e-4
            fake.at(backend.last.time, "wrench", PUSH)
            m = _run(backend, 0.4, guide)
            moved = float(np.abs(m.q - q0).max())
            c = backend.counters
            if mode == "TORQUE":
                assert moved > 0.1  # 2 N m/rad: the arm follows the hand
                assert c["fri_impedance_ignored"] == 0 and c["fri_torque_cycles"] > 300
            else:
                assert moved < 0.05  # Sunrise's stiffness, not the setpoint's
                assert c["fri_impedance_ignored"] > 300 and c["fri_torque_cycles"] == 0
        finally:
            backend.close()


def test_bad_gains_never_reach_the_robot_the_law_holds_the_last_good_setpoint():
    config, backend = _cell("TORQUE")
    with LockstepFake(config.fake_cell(), config.port):
        try:
            q0 = backend.open().q.copy()
            q_des = q0 + np.array([0, 0, 0, 0.02, 0, 0, 0])
            m = _run(backend, 0.3, Setpoint(q0, AUTO, ZETA))
            m = _run(backend, 1.0, Setpoint(q_des, AUTO, ZETA))
            err = float(np.abs(m.q - q_des).max())
            assert err < 3e-3  # Table 5.6 stiffness tracks (gravity compensated)
            c = backend.counters
            refused, held = c["fri_law_refused"], c["fri_held_sent"]
            bad = Setpoint(q0, np.full(7, np.nan), ZETA)
            n: list[int] = []
            m = _run(backend, 0.3, bad, n)
            assert c["fri_law_refused"] - refused == n[0] and n[0] > 10
            assert c["fri_held_sent"] - held == n[0]  # every cycle held, none refused a send
            # held at the last q_des with the last stiffness: not back to q0, not floating
            assert np.abs(m.q - q_des).max() < err + 1e-3
            assert backend.last.session is SessionState.COMMANDING_ACTIVE
        finally:
            backend.close()


def test_when_the_overlay_ends_the_sunrise_hold_keeps_the_arm_where_it_is():
    """Sunrise's stiffness is 0 in the overlay: after it (here the application stops the
    motion) the fake cell holds with the configured stiffness where the arm is, neither
    floating in gravity compensation nor jumping back to the setpoint."""
    config, backend = _cell("TORQUE")
    with LockstepFake(config.fake_cell(), config.port) as fake:
        try:
            q0 = backend.open().q.copy()
            guide = Setpoint(q0, HAND, ZETA)
            fake.at(backend.last.time, "wrench", PUSH)
            m = _run(backend, 0.25, guide)  # pushed away from q_des, still moving
            assert np.abs(m.q - q0).max() > 0.05
            fake.at(backend.last.time, "stop_motion")
            m = backend.cycle(guide)
            for _ in range(20):
                if backend.fault():
                    break
                m = backend.cycle(guide)
            assert "MONITORING_READY" in backend.fault()
            stopped = m.q.copy()
            t_end = m.robot_time + 1.0
            while m.robot_time < t_end:
                m = backend.cycle(guide)  # answered, but no longer commanding
            assert np.abs(m.q - stopped).max() < 0.02  # held: no float, no jump to q0
            assert np.abs(m.q - q0).max() > 0.04
        finally:
            backend.close()


def _cell_at(mode: str, period: float):
    port = quiet_fri_port()
    config = FriConfig(port=port, send_period=period, command_mode=mode, activate_timeout=60.0,
                       receive_timeout=10.0)
    return config, FriBackend(config, transport=NativeTransport(port=port, probe=0.05))


def test_an_implausible_message_is_refused_never_fed_to_the_law_and_faults():
    """A message that decodes but cannot be (a joint 40 rad away, 1e308, a jump faster than
    the drives allow) must not turn into a torque: the last torque goes out again, the
    velocity estimate and the published measurement stay, the driver faults."""
    config, backend = _cell("TORQUE")
    with LockstepFake(config.fake_cell(), config.port):
        try:
            q0 = backend.open().q.copy()
            hold = Setpoint(q0, AUTO, ZETA)
            _run(backend, 0.3, hold)
            good, qd, meas = backend.last, backend._qd.copy(), backend._measured
            tau = backend._tau_last.copy()
            for n, dq in enumerate(([0, 0, 0, 0, 0, 0, 40.0], [0, 0, 0, 1e308, 0, 0, 0],
                                    [0, 0.2, 0, 0, 0, 0, 0]), start=1):
                bad = dataclasses.replace(good, seq=good.seq + n, time=good.time + 0.002 * n,
                                          q=good.q + np.array(dq))
                sent = backend.client.seq
                # as pyfri does: the callback gets a copy, the measurement the original
                cmd = backend._decide(dataclasses.replace(bad, receive_multiplier=1))
                assert cmd is not None and np.array_equal(cmd.tau, tau)
                np.testing.assert_array_equal(cmd.q, good.q)
                assert cmd.seq == sent + 1  # an answer of the client's own counter
                assert "implausible FRI message" in backend.fault()
                backend._update(bad)
                assert backend._measured is meas and np.array_equal(backend._qd, qd)
                assert backend.counters["fri_implausible"] == n
            m = _run_until_clear(backend, hold)
            assert np.abs(m.q - q0).max() < 2e-3 and np.all(np.isfinite(backend._qd))
        finally:
            backend.close()


def _run_until_clear(backend, setpoint: Setpoint):
    for _ in range(200):
        m = backend.cycle(setpoint)
        if backend.fault() == "":
            return m
    raise AssertionError(f"still faulted: {backend.fault()}")


def test_a_stiff_setpoint_at_5_ms_is_capped_to_what_the_loop_can_hold(monkeypatch):
    """At a 5 ms answer period the law's loop (a measurement one period old, a 4 ms velocity
    filter) oscillates on the light wrist joints from K ~ 2000 N m/rad: the driver caps K
    there. Without the cap the same step rings on."""
    q_step = np.array([0, 0, 0, 0, 0, 0, 0.02])

    def ring(bound: float | None) -> tuple[float, int]:
        if bound is not None:
            monkeypatch.setattr(fri_driver, "STIFFNESS_BOUND", bound)
        config, backend = _cell_at("TORQUE", 0.005)
        with LockstepFake(config.fake_cell(), config.port):
            try:
                q0 = backend.open().q.copy()
                _run(backend, 0.2, Setpoint(q0, AUTO, ZETA))  # synchronised on q0 first
                stiff = Setpoint(q0 + q_step, np.full(7, 3000.0), ZETA)
                _run(backend, 0.6, stiff)
                tail = []
                for _ in range(60):  # 0.3 s
                    tail.append(backend.cycle(stiff).q[6])
                return float(np.ptp(tail)), backend.counters["fri_stiffness_capped"]
            finally:
                backend.close()

    amplitude, capped = ring(None)
    assert capped > 100 and amplitude < 1e-3, (amplitude, capped)
    amplitude, capped = ring(1e9)  # no cap
    assert capped == 0 and amplitude > 3e-3, amplitude


def test_near_a_range_end_a_wall_brakes_the_joint_before_the_axis_limit():
    """A feed-forward torque driving A7 out of its range: within LIMIT_BAND of the end a
    damped wall brakes it, so the arm stops short of Sunrise's axis limit (a stop 1)."""
    config, backend = _cell("TORQUE")
    with LockstepFake(config.fake_cell(), config.port) as fake:
        try:
            q0 = backend.open().q.copy()
            hold = Setpoint(q0, AUTO, ZETA)
            _run(backend, 0.2, hold)
            target = q0.copy()
            target[6] = iiwa14.Q_MAX[6] - fri_driver.LIMIT_BAND - 0.01
            ramp = np.linspace(q0[6], target[6], 1500)
            for q7 in ramp:  # 3 s: at 1.3 rad/s at most
                q = q0.copy()
                q[6] = q7
                backend.cycle(Setpoint(q, AUTO, ZETA))
            push = Setpoint(target, AUTO, ZETA, np.array([0, 0, 0, 0, 0, 0, 8.0]))
            m = _run(backend, 1.0, push)
            assert backend.counters["fri_limit_band"] > 0
            assert m.q[6] < iiwa14.Q_MAX[6] - 0.5 * fri_driver.LIMIT_BAND
            assert backend.last.safety.name == "NORMAL_OPERATION", fake
        finally:
            backend.close()


def test_the_limit_wall_blends_in_without_a_step_and_stays_within_the_torque_limits():
    """Entering the band fast (2 rad/s on every joint) the wall's torque grows from the law's
    at the band's edge (no step) and never exceeds the torque limits."""
    backend = FriBackend(FriConfig(command_mode="TORQUE", send_period=0.001))
    backend._m_diag[:] = [3.5, 4.6, 1.2, 1.3, 0.14, 0.09, 0.05]
    backend._k_cap[:] = backend._m_diag * (fri_driver.STIFFNESS_BOUND / 0.005) ** 2
    backend._qd[:] = 2.0
    law = np.full(7, 5.0)  # the law pushes outwards
    edge = np.asarray(iiwa14.Q_MAX) - fri_driver.LIMIT_BAND
    out = []
    for depth in np.linspace(-1e-3, fri_driver.LIMIT_BAND, 400):
        tau = law.copy()
        backend._limit_wall(edge + depth, tau)
        out.append(tau)
    out = np.array(out)
    assert np.all(np.abs(out) <= np.asarray(iiwa14.TAU_MAX) + 1e-9)
    np.testing.assert_array_equal(out[0], law)  # outside the band: the law's own
    assert np.abs(np.diff(out, axis=0)).max() < 0.05 * np.asarray(iiwa14.TAU_MAX).max()
    assert np.all(out[-1] < 0.0)  # deep in the band: braking inwards

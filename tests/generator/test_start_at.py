"""A RUN's ``start_at`` (generator.machine): the motion starts at a set robot time, whenever
the RUN came before it, on the real MuJoCo iiwa and the real generator machine in lockstep
(tests/_lib/contact_cell.py); a late RUN starts at once and says so; a bad one is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from contact_cell import ContactCell, reach

from cdmp.errors import GeneratorError
from cdmp.protocol import GeneratorControl, GeneratorOp
from cdmp.protocol.checks import START_AHEAD_MAX
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from drivers.mujoco.sim import IiwaSim


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def prim(kin):
    q0 = IiwaSim.load().q.copy()
    return reach(kin, q0, np.array([0.3, 0.25, -0.2, 0.3, 0.0, -0.2, 0.1]), 1.2)[0]


def _start_softer(cell: ContactCell) -> None:
    """The cell's RUN at 60 % of the policy's stiffness: its impedance blends from the idle
    hold's (over the machine's blend time) as the motion starts."""
    p = cell.policy
    cell.machine.handle(GeneratorControl(
        op=GeneratorOp.RUN, name="reach", space=cell.space, stiffness=0.6 * p.stiffness(),
        damping_ratio=p.damping(), coupling=p.autonomous_coupling(cell.space),
        options=cell.options), cell.time)


def _ticks(cell: ContactCell, n: int) -> np.ndarray:
    """``n`` cycles: the setpoint and the measured TCP [m] of each, (n, 10)."""
    out = np.zeros((n, 10))
    for k in range(n):
        out[k, 7:] = cell.step()
        out[k, :7] = cell.q_cmd
    return out


@pytest.mark.parametrize("space", ["joint", "task"])
def test_a_run_starts_at_its_start_at_the_same_motion_however_early_it_came(kin, prim, space):
    """Two cells with sensor noise of one seed: one gets its RUN at robot time 0, the other
    at 0.15 s, both with start_at 0.3 s and a stiffness other than the hold's; the setpoint
    holds still until 0.3 s and the two send the same setpoints to the end (the impedance's
    blend starts with the motion: begun at each RUN, the two motions differ)."""
    opts = {"start_at": 0.3, "retreat": "phase"}
    early = ContactCell(kin, prim, space=space, options=opts, sensing_seed=3)
    late = ContactCell(kin, prim, space=space, options=opts, sensing_seed=3)
    _start_softer(early)
    a = _ticks(early, 1500)
    b0 = _ticks(late, 150)
    _start_softer(late)
    b = np.vstack([b0, _ticks(late, 1350)])
    np.testing.assert_array_equal(a, b)  # the setpoints and where the arm went
    a = a[:, :7]
    before, after = a[:299], a[300:]
    assert np.abs(before - before[0]).max() == 0.0  # held until robot time 0.3 s
    assert np.abs(after[-1] - a[0]).max() > 0.1  # ...then it moved
    assert early.machine.counters.get("late_starts", 0) == 0
    assert any("from robot time 0.300 s" in m for _, m, _ in early.machine.events)


def test_a_run_that_comes_after_its_start_at_starts_at_once_and_says_how_late(kin, prim):
    cell = ContactCell(kin, prim, space="joint", options={"start_at": 0.1})
    _ticks(cell, 250)
    cell.start()
    q = _ticks(cell, 50)[:, :7]
    assert np.abs(q[-1] - q[0]).max() > 0.0  # moving at once
    assert cell.machine.counters["late_starts"] == 1
    late = [m for k, m, _ in cell.machine.events if k == "start_late"]
    assert late and "0.150 s after its start_at" in late[0]


def test_a_stop_before_the_start_goes_idle_without_moving(kin, prim):
    cell = ContactCell(kin, prim, space="joint", options={"start_at": 0.5})
    cell.start()
    q = _ticks(cell, 100)[:, :7]
    cell.machine.handle(GeneratorControl(op=GeneratorOp.STOP), cell.time)
    q = np.vstack([q, _ticks(cell, 700)[:, :7]])  # past the start_at: nothing starts
    assert np.abs(q - q[0]).max() == 0.0
    assert cell.machine.state.value == "IDLE"


@pytest.mark.parametrize("bad", [math.nan, -0.1, True, "1.0", START_AHEAD_MAX + 1.0])
def test_a_bad_start_at_is_refused_and_nothing_runs(kin, prim, bad):
    cell = ContactCell(kin, prim, space="joint", options={"start_at": bad})
    with pytest.raises(GeneratorError, match="start_at"):
        cell.start()
    assert cell.machine.state.value == "IDLE"
    q = _ticks(cell, 50)[:, :7]
    assert np.abs(q - q[0]).max() == 0.0


def test_a_run_with_start_at_right_after_a_stop_still_starts(kin, prim):
    """A STOP ramps the running motion's speed down; a RUN that comes while it does, with a
    start_at, is a motion of its own: it starts then (it used to be taken for stopped before
    it began, and idled)."""
    cell = ContactCell(kin, prim, space="joint", options={})
    cell.start()
    _ticks(cell, 300)
    cell.machine.handle(GeneratorControl(op=GeneratorOp.STOP), cell.time)
    _ticks(cell, 20)  # (the stop's ramp is still going)
    cell.options = {"start_at": cell.time + 0.2}
    cell.start()
    q = _ticks(cell, 600)[:, :7]
    assert cell.machine.state.value == "RUNNING"
    assert np.abs(q[150] - q[0]).max() < 0.02  # (the old motion's ramp only)
    assert np.abs(q[-1] - q[250]).max() > 0.01  # it moved after its start (onwards to its goal)


def test_a_contact_while_waiting_for_the_start_stops_it_unstarted_and_the_arm_gives_way(
        kin, prim):
    """A push on the arm while its RUN waits: the RUN never starts (STOPPED, a
    ``runner_stopped`` event), and the arm holds as a stopped motion does, giving way to the
    push, without a setpoint step the drivers refuse."""
    cell = ContactCell(kin, prim, space="joint", options={"start_at": 1.0})
    cell.start()
    _ticks(cell, 100)
    wrench = np.array([0.0, 25.0, 0.0, 0.0, 0.0, 0.0])
    cell.sim.apply_wrench("link7", wrench, duration=0.3)
    q = _ticks(cell, 1500)[:, :7]
    assert cell.machine.state.value == "STOPPED"
    assert cell.machine.counters.get("start_contacts") == 1
    assert any(k == "runner_stopped" and "contact before its start" in m
               for k, m, _ in cell.machine.events)
    assert cell.machine.counters.get("hold_yields", 0) >= 1  # it gave way
    steps = np.abs(np.diff(q, axis=0))
    assert np.all(steps <= 1.5 * np.asarray(iiwa14.QD_MAX) * 1e-3 + 1e-9)
    assert np.abs(q[-1] - q[0]).max() < 0.3  # no motion of the primitive's (a yield only)

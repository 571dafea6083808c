"""The supervisor's story over FRI, on KUKA's real wire protocol and both client transports:
``cdmp fri fake-controller --client-command-mode torque`` started on its own, then
``cdmp launch --driver fri --transport {native,pyfri} --command-mode torque``, as a newcomer
types them.

1. **Hand guidance**: the operator's hand is a push on the fake's arm through
   ``<ns>/sim/wrench`` (the driver forwards it to the fake controller); the arm follows
   under the hand-guidance stiffness the driver's TORQUE-mode impedance law applies (the
   Sunrise side at stiffness 0: only gravity compensation), and stays where it was left.
2. **Teach** (recorded while guided) and **learn** a primitive.
3. **Run** it to a new goal (back to where the demonstration started).
4. **Collide and retreat**: an obstacle in the fake's MuJoCo cell (its ``obstacle``
   event: a real contact, not a driver operation) on the taught path; run the primitive
   along it: the supervisor detects the collision, retreats and holds, as in the sim demo.
5. The operator removes the obstacle and **resumes**: the primitive ends at its goal.

Judged in robot time and on the robot's own figures. 5 ms send period and a 200 Hz
generator (the robot's rate): 1 ms is too heavy for the shared 2-core machines here; a
250 ms driver watchdog rides out their usual stalls (20 ms is the default). A
watchdog hold or a supervisor staleness fault from a stall of this machine (not from the
story) is resumed the way an operator would, and warned about.
"""

from __future__ import annotations

import contextlib
import time
import warnings

import numpy as np
import pytest
from fri_cell import fri_cell

from cdmp.errors import BusError, SupervisorError
from cdmp.protocol import DriverStatus, Mode, Space

pytestmark = pytest.mark.scenario

PERIOD = 0.005  # [s] FRI send period
PUSH = 3.0  # [N] the operator's hand along +y (world), on the TCP
PUSH_TIME = 0.8  # [s]
REACHED = 0.01  # [m] a run's threshold on the TCP position
CRATE = [0.04, 0.04, 0.04]  # [m] the obstacle's half sizes


def _tcp(cell) -> np.ndarray:
    return np.array(cell.state().tcp_pose[:3])


def _recover(fc, what: str) -> None:
    notes = fc.recover()
    if notes:
        warnings.warn(f"{what}: the overlay was restarted after {notes}", stacklevel=1)


def _resume(fc, what: str) -> float:
    """Resume the held task (acknowledging first a fault a stall caused meanwhile); returns
    the wall time before the request (for :func:`_follow`)."""
    cell = fc.cell
    for _ in range(5):
        if cell.status().mode is Mode.FAULT:
            warnings.warn(f"{what}: a stall faulted the cell: {cell.status().message}",
                          stacklevel=1)
            _recover(fc, what)
        since = time.time()
        try:
            cell.resume()
            return since
        except BusError as e:  # a stall cut the bus link for a moment: ask again
            warnings.warn(f"{what}: {e}", stacklevel=1)
            time.sleep(0.5)
        except SupervisorError:
            if cell.status().mode is not Mode.FAULT:
                raise
    pytest.fail(f"{what}: could not resume")


def _follow(fc, what: str, since: float, timeout: float = 180.0) -> tuple[str, list[Mode]]:
    """Follow a run started at ``since`` (wall clock, the statuses' stamps) to its end:
    ``("done", modes)`` (IDLE again) or ``("collision", modes)`` (HOLD after a retreat). A
    hold or fault a stall of this machine caused is resumed (ack first), with a warning."""
    cell = fc.cell
    seen: list[Mode] = []
    resumes = faults = 0
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = cell.status()
        if st.stamp <= since:  # published before the run began
            time.sleep(0.02)
            continue
        if not seen or seen[-1] is not st.mode:
            seen.append(st.mode)
        if st.mode is Mode.IDLE and Mode.AUTONOMOUS in seen:
            return "done", seen
        if st.mode is Mode.HOLD and (Mode.RETREAT in seen or "retreat" in st.message):
            return "collision", seen  # (a short retreat may pass between two polls)
        if st.mode is Mode.FAULT:
            warnings.warn(f"{what}: a stall faulted the cell: {st.message}", stacklevel=1)
            faults += 1
            assert faults <= 3, f"{what}: faulted again and again: {st.message}"
            _recover(fc, what)  # acknowledged: the task is held at its step
            since = time.time()
        elif st.mode is Mode.HOLD:
            assert st.message.startswith(("driver held the arm", "fault acknowledged")), (
                st.message)
            warnings.warn(f"{what}: resumed after {st.message}", stacklevel=1)
            since = time.time()
            resumes += 1
            assert resumes <= 10, f"{what}: held again and again: {st.message}"
            with contextlib.suppress(SupervisorError, BusError):  # the mode moved on
                cell.resume()
        time.sleep(0.02)
    pytest.fail(f"{what}: no end after {timeout} s; modes {[m.value for m in seen]}")


def _teach(fc, name: str):
    """Guide the arm by hand (a push through ``<ns>/sim/wrench``) while recording demo
    ``name``; return ``(start, end, demo, states)``, or ``None`` when a stall of this machine
    faulted the cell or made the driver hold meanwhile (recovered, to be tried again)."""
    cell = fc.cell
    try:
        cell.mode(Mode.HAND_GUIDANCE)
        cell.wait_robot(0.3)
        start = _tcp(cell)
        cell.teach_start(name, label="taught by hand over FRI")
        mark = cell.mark()
        cell.sim.wrench("tcp", [0.0, PUSH, 0.0, 0.0, 0.0, 0.0], duration=PUSH_TIME)
        cell.wait_robot(PUSH_TIME)
        # let go: the damping of the law slows it down (in robot time)
        cell.wait(lambda: np.max(np.abs(cell.state().qd)) < 0.05, timeout=60.0,
                  robot_timeout=10.0, what="the guided arm slowed down")
        left = _tcp(cell)
        cell.wait_robot(0.5)
        demo = cell.teach_stop()
    except (SupervisorError, BusError) as e:
        st = cell.status()
        if isinstance(e, SupervisorError) and st.mode is Mode.HAND_GUIDANCE:
            raise  # refused for a reason of its own: not a stall
        # a stall faulted the cell, or the driver held (HOLD: the recording stopped), or
        # the bus link dropped for a moment
        warnings.warn(f"a stall broke the demonstration ({e}): {st.mode.value} "
                      f"{st.message}", stacklevel=1)
        _recover(fc, "teaching")
        with contextlib.suppress(SupervisorError, BusError):
            cell.mode(Mode.IDLE)
        return None
    states = cell.recorded(mark).states
    held = [s.reason for s in states if s.status is not DriverStatus.COMMANDING]
    if held:  # the driver held the arm stiffly meanwhile (its watchdog, or a fault when the
        # stall cost the FRI session): not guided; recovered as the operator would, then again
        warnings.warn(f"a stall made the driver hold while teaching: {held[0]}", stacklevel=1)
        _recover(fc, "teaching")
        with contextlib.suppress(SupervisorError, BusError):
            cell.mode(Mode.IDLE)
        return None
    end = _tcp(cell)
    # no spring back: once let go it settles near where it was left (the follow law's
    # setpoint trails the measured pose a little), keeping at least 90 % of the way
    moved = end - start
    back = -float(np.dot(end - left, moved / max(np.linalg.norm(moved), 1e-9)))
    assert back < 0.1 * np.linalg.norm(moved), (back, moved)
    return start, end, demo, states


@pytest.mark.parametrize("transport", ["native", "pyfri"])
def test_teach_learn_run_collide_retreat_resume_over_fri(procs, tmp_path, transport):
    with fri_cell(procs, tmp_path, transport=transport, command_mode="torque",
                  send_period=PERIOD, launch_args=("--rate", "200",
                                                   "--command-timeout", "0.25")) as fc:
        c = fc.cell
        # 1-2. hand guidance: the arm follows the hand; the demonstration is recorded
        for attempt in range(5):
            name = f"reach-{attempt}"
            taught = _teach(fc, name)
            if taught is not None:
                break
        assert taught is not None, "stalls of this machine broke every demonstration"
        start, goal, demo, guided = taught
        moved = goal - start
        assert moved[1] > 0.10 and np.linalg.norm(moved) > 0.10, moved  # followed the hand
        assert demo["samples"] > 100
        assert demo["max_tcp_force"] == pytest.approx(PUSH, rel=0.2)  # the hand, as sensed
        assert max(np.linalg.norm(s.wrench_tcp[:3]) for s in guided) == pytest.approx(
            PUSH, rel=0.2)
        learned = c.learn(name, name="reach")
        assert max(learned["rmse"]) < 1e-3
        c.mode(Mode.IDLE)

        # 3. run the learned primitive to a new goal: back to where the hand started
        since = time.time()
        c.run(primitive="reach", space=Space.TASK, goal=start.tolist(), threshold=REACHED,
              timeout=40.0)
        assert _follow(fc, "run back", since)[0] == "done"
        assert np.linalg.norm(_tcp(c) - start) < 2 * REACHED

        # 4. an obstacle on the taught path; the primitive runs into it
        path = np.array([s.tcp_pose[:3] for s in guided])
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0),
                                                             axis=1))])
        crate = path[int(np.searchsorted(arc, 0.6 * arc[-1]))]
        placed = fc.fake("obstacle", name="crate", shape="box", size=CRATE,
                         pos=crate.tolist(), clearance=0.01)
        assert placed["clearance"] >= 0.01
        c.events()
        mark = c.mark()
        since = time.time()
        c.run(primitive="reach", space=Space.TASK, goal=goal.tolist(), threshold=REACHED,
              timeout=40.0)
        outcome, modes = _follow(fc, "run into the obstacle", since)
        assert outcome == "collision", modes
        events = c.events()
        states = c.recorded(mark).states
        kinds = [e.kind for e in events]
        assert "collision" in kinds, kinds
        force = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in states])
        hit = int(np.argmax(force))
        assert force[hit] > 5.0  # a real contact, sensed through FRI's external torques
        to_crate = np.array([np.linalg.norm(np.array(s.tcp_pose[:3]) - crate) for s in states])
        held = c.state()
        # it retreated: at the HOLD the hand is farther from the crate than at the hit, and
        # it never got to the goal
        assert np.linalg.norm(np.array(held.tcp_pose[:3]) - crate) > to_crate[hit] + 0.005
        assert np.linalg.norm(np.array(held.tcp_pose[:3]) - goal) > 0.05

        # 5. the operator takes the obstacle away and resumes: the primitive completes
        fc.fake("obstacle", action="remove", name="crate")
        since = _resume(fc, "resume")
        assert _follow(fc, "resume", since)[0] == "done"
        assert np.linalg.norm(_tcp(c) - goal) < 2 * REACHED
        assert procs.procs["launch"].poll() is None
        # whatever stalls were recovered from, none was the robot refusing the client:
        # no unusable command, no refused synchronisation, no axis-limit stop
        info = fc.fake("info")
        assert (info["bad_commands"], info["wait_refused"]) == (0, 0), info
        assert not [e for e in info["events"] if "joint limit" in e[1]], info["events"]

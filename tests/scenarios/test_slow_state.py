"""The driver's decimated state (``<ns>/driver/state/slow``), the supervisor's feed, on a
launched lockstep cell: it keeps coming across a simulation reset, which sets the robot clock
back to 0 (it once stayed silent until the clock caught up, and the supervisor faulted on a
stale driver)."""

from __future__ import annotations

import threading

import pytest
from support import wait_for

from cdmp.apps.cell import Cell
from cdmp.protocol import DriverState, Mode, decode

pytestmark = pytest.mark.scenario


def test_the_decimated_state_goes_on_through_a_reset_of_the_robot_clock():
    with Cell.launch() as cell:  # lockstep: the slow copy is timed by robot time
        got: list[DriverState] = []
        lock = threading.Lock()

        def on_slow(sample) -> None:
            with lock:
                got.append(decode(sample.payload.to_bytes(), DriverState))

        cell.bus.subscribe(cell.keys.driver_state_slow, on_slow)
        wait_for(lambda: got and got[-1].robot_time > 3.0, 120, "3 s of robot time")
        with lock:
            before = got[-1].robot_time
            n = len(got)
        cell.sim.reset()
        # judged in robot time: the first copies after the reset carry the new clock's time,
        # and they come every 20 ms of it (not only once it passed the time before the reset)
        wait_for(lambda: any(s.robot_time < 0.5 for s in got[n:]) and len(got) > n + 10, 60,
                 "slow states from the reset robot clock")
        with lock:
            after = [s.robot_time for s in got[n:] if s.robot_time < before]
        assert after and after[0] < 0.5, (before, after[:5])
        steps = [b - a for a, b in zip(after, after[1:], strict=False) if b > a]
        assert steps and max(steps) < 0.05, steps[:20]
        assert cell.status().mode is not Mode.FAULT

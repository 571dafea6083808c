"""The driver's decimated state (``<ns>/driver/state/slow``), the supervisor's feed, on a
launched lockstep cell: it keeps coming across a simulation reset, which sets the robot clock
back to 0 (it once stayed silent until the clock caught up, and the supervisor faulted on a
stale driver)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from support import wait_for

from cdmp.apps.cell import Cell
from cdmp.errors import ConfigError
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


def test_a_cell_reads_the_decimated_state_unless_it_records_every_one():
    """A cell that does not record every state reads (and with ``record="decimated"`` keeps)
    the decimated feed, one state per 20 ms of robot time, so the driver does not send it a
    thousand per second; ``record=True`` keeps every state, 1 ms apart. Without recording,
    what :meth:`Cell.state` reads moves on 20 ms of robot time at a time. A bad ``record`` is
    refused before anything starts."""
    with pytest.raises(ConfigError, match="record must be"):
        Cell.launch(record="every")
    with pytest.raises(ConfigError, match="record must be"):
        Cell(None, record=1)  # type: ignore[arg-type]
    for record, step in (("decimated", 0.02), (True, 0.001)):
        with Cell.launch(record=record) as cell:
            cell.wait_robot(0.2)
            mark = cell.mark()
            cell.wait_robot(1.0)
            states = cell.recorded(mark).states
            times = np.array([s.robot_time for s in states])
            gaps = np.diff(times)
            assert times[-1] - times[0] >= 0.9, times
            assert np.median(gaps) == pytest.approx(step, abs=1e-4), (record, gaps[:20])
    with Cell.launch() as cell:  # no recording: the decimated feed
        seen = [cell.state().robot_time]
        while seen[-1] < seen[0] + 1.0:  # polled far more often than every 20 ms of robot time
            t = cell.state().robot_time
            if t != seen[-1]:
                seen.append(t)
            time.sleep(0.001)
        gaps = np.diff(seen)
        assert len(gaps) >= 20 and gaps.min() >= 0.019, gaps

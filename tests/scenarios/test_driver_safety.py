"""Driver safety over a real bus: watchdog hold on generator death, bad commands refused."""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from fuzzcases import repack
from support import latest_state, wait_for

from cdmp.protocol import DriverStatus, JointCommand, encode

pytestmark = pytest.mark.scenario


def test_sigkill_of_generator_makes_driver_hold_within_timeout(procs, client):
    states = client.latest(client.keys.driver_state)
    procs.start("driver", "driver", "sim")
    procs.start("generator", "generator")
    wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
             and s.counters.get("accepted", 0) > 500, 30, "the driver to follow the generator",
             show=lambda: latest_state(states))
    trips_before = latest_state(states).counters.get("watchdog_trips", 0)
    procs.kill("generator", signal.SIGKILL)
    held = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.HOLD
                    and s.counters.get("watchdog_trips", 0) > trips_before and s, 5,
                    "HOLD after the generator died")
    # the watchdog measured its own silence: just past the 20 ms timeout (cycle granularity)
    silence_ms = float(held.reason.split("for ")[1].split(" ms")[0])
    assert 20.0 <= silence_ms <= 35.0, held.reason
    q_hold = np.array(held.q)
    # the simulation keeps running while it holds: judged in robot time (a loaded machine
    # slows the real-time clock's progress per wall second, not what the hold does)
    later = wait_for(lambda: (s := latest_state(states)) and s.robot_time - held.robot_time
                     > 1.0 and s, 30, "1 s of robot time holding")
    assert later.status is DriverStatus.HOLD
    drift = np.max(np.abs(np.array(later.q) - q_hold))
    assert drift < 1e-3, f"joint drift {drift * 1e3:.3f} mrad while holding"


def _raw_command(seq, q, **over):
    payload = encode(JointCommand(
        seq=seq, stamp=time.time(), q_des=np.asarray(q, float), stiffness=np.full(7, 300.0),
        damping_ratio=np.full(7, 0.9)))
    return repack(payload, JointCommand, **over)  # arrays into the block, the rest in the map


def test_stream_of_bad_commands_is_rejected_counted_and_robot_holds(procs, client):
    states = client.latest(client.keys.driver_state)
    procs.start("driver", "driver", "sim")
    s0 = wait_for(lambda: latest_state(states), 30, "driver state")
    q0 = np.array(s0.q)
    pub = client.event_publisher(client.keys.driver_command)
    time.sleep(0.3)
    rng = np.random.default_rng(7)
    bad = []
    for i in range(400):
        kind = i % 5
        if kind == 0:
            bad.append(rng.bytes(int(rng.integers(0, 200))))  # malformed
        elif kind == 1:
            q = q0.copy()
            q[rng.integers(7)] = math.nan
            bad.append(_raw_command(1000 + i, q0, q_des=q))  # NaN
        elif kind == 2:
            q = q0.copy()
            q[0] = 2.99  # beyond A1's 170 deg minus margin
            bad.append(_raw_command(1000 + i, q))  # out of limit
        elif kind == 3:
            bad.append(_raw_command(1000 + i, q0 + 0.3))  # a jump
        else:
            bad.append(_raw_command(1000 + i, q0, _v=99))  # wrong version
    def counted() -> int:
        c = latest_state(states).counters
        return c.get("rejected", 0) + c.get("superseded", 0)

    # one command per driver cycle that took it (sample and hold keeps only the newest
    # command of a cycle: sending on the driver's clock, not ours, makes every one reach the
    # guard however loaded the machine is)
    for i, payload in enumerate(bad):
        before = counted()
        pub.put(payload)
        wait_for(lambda b=before: counted() > b, 10, f"bad command {i} counted", every=0.0005)
    total = latest_state(states)
    c = total.counters
    assert c.get("accepted", 0) == 0
    assert c["rejected"] == len(bad) and c.get("superseded", 0) == 0, c
    for reason in ("bad_payload", "joint_limit", "step"):
        assert c.get(f"rejected_{reason}", 0) > 0, reason
    assert total.status is DriverStatus.IDLE
    assert np.max(np.abs(np.array(total.q) - q0)) < 1e-3

    # out-of-order after a good command: the older seq is refused
    pub.put(_raw_command(5000, q0))
    wait_for(lambda: latest_state(states).counters.get("accepted", 0) == 1, 5, "good command")
    before = latest_state(states).counters.get("rejected_stale", 0)
    pub.put(_raw_command(4999, q0))
    wait_for(lambda: latest_state(states).counters.get("rejected_stale", 0) == before + 1, 5,
             "out-of-order command refused")
    assert procs.procs["driver"].poll() is None

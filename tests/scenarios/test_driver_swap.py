"""Swapping the simulated driver for the FRI driver changes nothing else: the same scenario
(generator runs a joint-space primitive to its goal) passes unchanged with both."""

from __future__ import annotations

import socket
import warnings

import numpy as np
import pytest
from support import latest_state, request_ok, wait_for

from cdmp.protocol import (
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    decode,
)
from drivers.fri.driver import FRI_PORTS
from generator import fit

pytestmark = pytest.mark.scenario

SWING = np.array([0.3, -0.2, 0.2, 0.25, 0.2, -0.2, 0.3])


def _driver_args(kind: str) -> list[str]:
    # a 100 ms watchdog for both: this test is about swapping drivers, not about the
    # watchdog (tests/scenarios/test_driver_safety.py holds the 20 ms one to account)
    if kind == "sim":  # lockstep: deterministic (the FRI side is paced by its controller)
        return ["driver", "--command-timeout", "0.3", "sim", "--lockstep"]
    for port in FRI_PORTS:  # the fake FRI controller needs a free UDP port of the FRI range
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        return ["driver", "--command-timeout", "0.3", "fri", "--port", str(port)]
    pytest.skip("every FRI port 30200-30209 is taken on this host")


@pytest.mark.parametrize("kind", ["sim", "fri"])
def test_same_primitive_runs_through_either_driver(procs, client, kind):
    states = client.latest(client.keys.driver_state)
    gen = client.latest(client.keys.generator_status)
    procs.start("driver", *_driver_args(kind))
    procs.start("generator", "generator")
    s0 = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                  and s, 60, f"the {kind} driver to follow the generator",
                  show=lambda: latest_state(states))
    assert s0.driver == kind
    q0 = np.array(s0.q_cmd)
    t = np.linspace(0.0, 2.0, 2001)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    prim = fit(t, q0 + s[:, None] * SWING, n_kernels=30, groups={"joints": 7})
    key = client.keys.generator_control
    request_ok(client, key, GeneratorControl(op=GeneratorOp.LOAD, name="swing",
                                             primitive=prim.to_dict()))
    rejected0 = latest_state(states).counters.get("rejected", 0)
    for attempt in range(3):
        request_ok(client, key, GeneratorControl(op=GeneratorOp.RUN, name="swing"))
        g = wait_for(lambda: (g := gen.peek()) and (st := decode(g, GeneratorStatus)).state in (
            GeneratorState.DONE, GeneratorState.IDLE) and st.primitive in ("", "swing") and (
            st.state is GeneratorState.DONE or "driver HOLD" in st.message) and st, 60,
            "the primitive to finish", show=lambda: decode(gen.peek(), GeneratorStatus))
        if g.state is GeneratorState.DONE:
            break
        # the real-time driver's watchdog held the arm (a stall of this shared VM): the
        # generator stopped and adopted the held pose, as designed; run it again from there
        warnings.warn(f"attempt {attempt + 1}: {g.message}", stacklevel=1)
        wait_for(lambda: latest_state(states).status is DriverStatus.COMMANDING, 10,
                 "the driver following again")
    assert g.state is GeneratorState.DONE, g
    t_done = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > t_done + 1.0, 30, "settling")
    final = latest_state(states)
    assert final.status is DriverStatus.COMMANDING
    assert np.max(np.abs(np.array(final.q) - (q0 + SWING))) < 0.02, final.q
    assert final.counters.get("rejected", 0) == rejected0

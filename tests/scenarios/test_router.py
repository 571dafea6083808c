"""The router profile end to end: a real ``cdmp router`` child process, and a sim driver and
the generator connected to it as clients (``--zenoh-config`` = a copy of
``cdmp/profiles/client.json5``): every byte between them goes through the router. A client bus,
through the router too, sees DriverState at the robot's rate and the generator's hold commands
reach the driver (COMMANDING)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from support import latest_state, wait_for

from cdmp.bus import ROLE_PORT_OFFSET, Bus, profile_path
from cdmp.protocol import DriverStatus

pytestmark = pytest.mark.scenario


def client_config(tmp_path: Path, endpoint: str, *, name: str = "client",
                  timeout_ms: int | None = None) -> Path:
    """A copy of the client profile connecting to ``endpoint`` (what a cell installs)."""
    cfg = zenoh.Config.from_file(str(profile_path("client")))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if timeout_ms is not None:  # the test's own sessions never wait forever
        cfg.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms}))
    path = tmp_path / f"{name}.json5"
    path.write_text(str(cfg))
    return path


def start_router(procs, *args: str, verbose: bool = False) -> None:
    procs.start("router", *(["-v"] if verbose else []), "router", *args)
    wait_for(lambda: "ready" in procs.log("router") or procs.procs["router"].poll() is not None,
             15, "cdmp router to listen", show=lambda: procs.log("router"))
    assert procs.procs["router"].poll() is None, procs.log("router")


def test_driver_and_generator_run_through_cdmp_router(procs, tmp_path):
    endpoint = f"tcp/127.0.0.1:{procs.port + ROLE_PORT_OFFSET['router']}"
    start_router(procs, "--config", str(profile_path("router")), "--listen", endpoint)
    cfg = client_config(tmp_path, endpoint)
    procs.start("driver", "driver", "--zenoh-config", str(cfg), "sim")
    procs.start("generator", "generator", "--zenoh-config", str(cfg), "--rate", "500")

    mine = client_config(tmp_path, endpoint, name="test-client", timeout_ms=10_000)
    with Bus(None, config=mine) as bus:
        # a client session: its only link is the router
        assert bus.session is not None
        wait_for(lambda: list(bus.session.info.routers_zid()), 10, "a link to the router")
        assert not list(bus.session.info.peers_zid())
        states = bus.latest(bus.keys.driver_state)
        s = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                     and s, 35, "the driver to follow the generator through the router",
                     show=lambda: (latest_state(states), procs.log("driver")[-2000:],
                                   procs.log("generator")[-2000:]))
        # DriverState flows at the robot's rate (1 kHz real time), through the router
        n0, t0, seq0 = states.received, time.monotonic(), s.seq
        time.sleep(2.0)
        n1, t1 = states.received, time.monotonic()
        s1 = latest_state(states)
        rate = (n1 - n0) / (t1 - t0)
        assert 250.0 < rate < 1500.0, f"DriverState at {rate:.0f} Hz through the router"
        assert n1 - n0 >= 0.9 * (s1.seq - seq0), "more than 10 % of the states lost"
        # the generator's hold commands keep arriving: the driver keeps commanding
        # (under load a single 20 ms gap can trip the watchdog; it must recover at once)
        wait_for(lambda: (x := latest_state(states)).status is DriverStatus.COMMANDING
                 and x.last_command_seq > s.last_command_seq, 2.0,
                 "the driver commanding through the router", show=lambda: latest_state(states))
        wait_for(lambda: {"driver", "generator", "router"} <= bus.alive_processes(), 10,
                 "the liveliness tokens through the router", show=bus.alive_processes)
    assert procs.procs["router"].poll() is None, procs.log("router")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cdmp_router_stops_cleanly_on_a_signal_with_clients_connected(procs, tmp_path, sig):
    endpoint = f"tcp/127.0.0.1:{procs.port + ROLE_PORT_OFFSET['router']}"
    start_router(procs, "--listen", endpoint, verbose=True)
    with Bus(None, config=client_config(tmp_path, endpoint, timeout_ms=10_000)) as bus:
        wait_for(lambda: "connected (client)" in procs.log("router"), 10,
                 "the router to log the client", show=lambda: procs.log("router"))
        router = procs.procs["router"]
        t0 = time.monotonic()
        router.send_signal(sig)
        assert router.wait(10) == 0
        assert time.monotonic() - t0 < 5.0
        assert "cdmp router: stopped" in procs.log("router")
        assert bus.session is not None


def test_cdmp_router_says_why_it_cannot_listen(procs):
    endpoint = f"tcp/127.0.0.1:{procs.port + ROLE_PORT_OFFSET['router']}"
    start_router(procs, "--listen", endpoint)
    second = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", "router", "--listen", endpoint],
                            capture_output=True, text=True, timeout=30)
    assert second.returncode == 1
    assert "cdmp router: error: cannot open the router session" in second.stderr

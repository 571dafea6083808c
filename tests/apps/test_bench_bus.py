"""``cdmp bench bus`` runs its three paths (bare Zenoh API, raw through the Bus, DriverState)
against a real echo process on loopback and reports each."""

from __future__ import annotations

import json
import threading

from cdmp.apps import bench_bus


def test_json_reports_the_bare_path_beside_the_bus_paths(capsys):
    assert bench_bus.main(["-n", "20", "--rate", "200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("bare_rtt_us", "raw_rtt_us", "state_rtt_us"):
        assert set(out[key]) == {"p50", "p99", "p999", "max"}
        assert 0.0 < out[key]["p50"] <= out[key]["max"]
    assert out["n"] == 20


def test_bare_echo_returns_the_payload_untouched():
    port = bench_bus._free_port()
    stop = threading.Event()
    echo = threading.Thread(target=bench_bus._bare_echo, args=(port, stop), daemon=True)
    echo.start()
    got: list[bytes] = []
    arrived = threading.Event()

    def on_pong(sample) -> None:
        got.append(sample.payload.to_bytes())
        arrived.set()

    session = bench_bus._bare_open(None, port)
    try:
        session.declare_subscriber(bench_bus._BARE_PONG, on_pong)
        ping = session.declare_publisher(bench_bus._BARE_PING)
        payload = bytes(range(200))
        for _ in range(100):  # until the sessions have connected
            ping.put(payload)
            if arrived.wait(0.1):
                break
        assert got and got[0] == payload
    finally:
        stop.set()
        ping.put(payload)  # the echo blocks in recv: one more ping lets it see the stop
        echo.join(5.0)
        session.close()
    assert not echo.is_alive(), "the bare echo did not end (its session stays open)"

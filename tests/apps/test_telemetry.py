"""``cdmp telemetry`` as a real child process watching a real sim driver + generator."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from support import Procs, free_base_port, wait_for

from cdmp.apps import cli
from cdmp.apps.telemetry import TelemetryView, render_line, render_screen
from cdmp.bus import Bus
from cdmp.errors import BusError
from cdmp.protocol import (
    DriverStatus,
    GeneratorState,
    Keys,
    Mode,
    SupervisorRequest,
    SupervisorStatus,
    decode,
)
from cdmp.record import read_mcap

pytestmark = pytest.mark.scenario

K = Keys("iiwa")


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """Driver (sim), generator and supervisor on a private bus port; yields their env."""
    with pytest.MonkeyPatch.context() as mp:
        port = free_base_port()
        mp.setenv("CDMP_BUS_PORT", str(port))
        procs = Procs(port, tmp_path_factory.mktemp("system"))
        try:
            procs.start("driver", "driver", "sim")
            procs.start("generator", "generator")
            with Bus(None) as bus:
                commands = bus.latest(K.driver_command)
                status = bus.latest(K.supervisor_status)
                wait_for(lambda: commands.received > 200, 30, "the generator commanding")
                procs.start("supervisor", "supervisor")
                wait_for(lambda: status.received > 2, 30, "the supervisor up")
                wait_for(lambda: _supervisor_idle(bus, status), 10, "the supervisor IDLE",
                         show=lambda: decode(status.peek(), SupervisorStatus))
            yield procs.env
        finally:
            _stop(procs)


def _supervisor_idle(bus: Bus, status) -> bool:
    """True once the supervisor is IDLE. It can start in FAULT ("process lost: generator")
    when the driver's state reaches it before the generator's liveliness token does: then
    acknowledge the fault, as an operator would."""
    mode = decode(status.peek(), SupervisorStatus).mode
    if mode is Mode.FAULT:
        with contextlib.suppress(BusError):
            bus.request(K.supervisor("ack"), SupervisorRequest(op="ack"), timeout=2.0)
    return mode is Mode.IDLE


def _set_mode(bus: Bus, mode: str, timeout: float = 10.0) -> None:
    """Request a supervisor mode; acknowledge a fault first if a stall caused one."""
    deadline = time.monotonic() + timeout
    while True:
        reply = bus.request(K.supervisor("mode"), SupervisorRequest(op="mode",
                                                                    args={"mode": mode}))
        if reply.ok:
            return
        if time.monotonic() > deadline:
            pytest.fail(f"the supervisor refused {mode}: {reply.error}")
        if "FAULT" in reply.error:
            bus.request(K.supervisor("ack"), SupervisorRequest(op="ack"))
        time.sleep(0.1)


def _stop(procs: Procs, grace: float = 2.0) -> None:
    """Stop the children: SIGKILL what has not exited ``grace`` seconds after SIGTERM."""
    procs.stop_all(grace=grace)


def _telemetry(env, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cdmp.apps.cli", "telemetry", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def _json_lines(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.strip()]


def test_json_run_reports_rates_states_and_processes(system):
    t0 = time.monotonic()
    r = _telemetry(system, "--duration", "1.5", "--json")
    took = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    snaps = _json_lines(r.stdout)
    assert len(snaps) >= 2 and snaps[-1]["final"] and not any(s.get("final")
                                                                for s in snaps[:-1])
    assert took < 15, f"a 1.5 s run took {took:.1f} s"
    final = snaps[-1]
    assert 1.4 <= final["elapsed_s"] <= 2.5
    state = final["topics"][K.driver_state]
    assert state["type"] == "DriverState"
    # wide bounds: a loaded 2-core machine runs the 1 kHz sim well below real time
    assert 100 <= state["mean_rate_hz"] <= 1500, state
    assert state["count"] >= 0.9 * state["mean_rate_hz"] * 1.4
    assert state["lost"] <= 0.25 * state["count"] + 2 and state["bad"] == 0
    assert 100 <= final["topics"][K.driver_command]["mean_rate_hz"] <= 1500
    assert 4 <= final["topics"][K.generator_status]["mean_rate_hz"] <= 15
    assert final["bad"] == 0 and final["dropped"] == 0 and final["recording"] is None
    d, g = final["driver"], final["generator"]
    assert d["driver"] == "sim" and d["status"] in [s.value for s in DriverStatus]
    assert d["robot_time"] > 0 and len(d["tcp_position"]) == 3 and d["force_n"] >= 0
    assert g["state"] in [s.value for s in GeneratorState]
    assert {"phase", "alpha_s", "jitter_us_p99", "rate_hz"} <= set(g)
    assert {"driver", "generator", "supervisor"} <= set(final["alive"])
    assert {"driver", "generator"} <= set(final["processes"])
    assert final["supervisor"]["mode"] in [m.value for m in Mode]


def test_once_prints_one_plain_report_when_stdout_is_not_a_terminal(system):
    r = _telemetry(system, "--once")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "\x1b[" not in out  # no ANSI codes into a pipe
    assert out.startswith("cdmp telemetry  ns iiwa")
    assert K.driver_state in out and "DriverState" in out
    assert "DRIVER     sim " in out and "GENERATOR  " in out and "phase" in out
    assert "ALIVE      driver, generator, supervisor" in out
    assert any(line.startswith(f"SUPERVISOR {m.value}") for m in Mode
               for line in out.splitlines()), out


def test_record_writes_everything_it_counted(system, tmp_path):
    path = tmp_path / "tele.mcap"
    r = _telemetry(system, "--duration", "1.5", "--json", "--record", str(path))
    assert r.returncode == 0, r.stderr
    final = _json_lines(r.stdout)[-1]
    rec = final["recording"]
    assert rec["path"] == str(path) and not rec["error"]
    data = read_mcap(path)
    assert sum(len(v) for v in data.values()) == rec["written"] > 1000
    assert rec["bytes"] == path.stat().st_size
    assert len(data[K.driver_state]) == final["topics"][K.driver_state]["count"]
    # an existing file is not overwritten without --force
    r2 = _telemetry(system, "--once", "--record", str(path))
    assert r2.returncode == 1 and "exists" in r2.stderr
    assert read_mcap(path).keys() == data.keys()


def test_plain_lines_while_running_and_ctrl_c_stops_cleanly(system, tmp_path):
    path = tmp_path / "interrupted.mcap"
    p = subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", "telemetry", "--interval", "0.5",
                          "--record", str(path)], env=system, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline()  # the first periodic line: it is running
        assert first.startswith("[") and "state" in first and "alive" in first, first
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert "cdmp telemetry  ns iiwa" in out  # the final report
    assert K.driver_state in read_mcap(path)  # the file was finished and is readable


def test_a_mode_change_shows_as_mode_generator_state_and_event(system):
    p = subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", "telemetry", "--json",
                          "--duration", "2.5", "--interval", "0.5"], env=system,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert json.loads(p.stdout.readline())["supervisor"]  # running, supervisor seen
        with Bus(None) as bus:
            _set_mode(bus, "HAND_GUIDANCE")
            try:
                out, err = p.communicate(timeout=20)
            finally:  # back to IDLE for the next tests (ack first if a stall faulted it)
                for op, args in (("mode", {"mode": "IDLE"}), ("ack", None)):
                    with contextlib.suppress(BusError):
                        bus.request(K.supervisor(op), SupervisorRequest(op=op, args=args))
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    snaps = _json_lines(out)
    final = snaps[-1]
    # a loaded machine can stall the sim long enough for the supervisor to fault right
    # after: what matters is that telemetry showed the change
    assert "HAND_GUIDANCE" in [s["supervisor"]["mode"] for s in snaps], \
        [s["supervisor"] for s in snaps]
    # each snapshot lists the latest events only: a stall's driver and generator events can
    # push the change out of the last one, so look in all of them (each event once, by seq)
    changes = {(e["source"], e["seq"]) for s in snaps for e in s["events"]
               if e["source"] == "supervisor" and e["kind"] == "mode_change"
               and "-> HAND_GUIDANCE" in e["message"]}
    assert len(changes) == 1, final["events"]
    assert all(t["duplicates"] == 0 for t in final["topics"].values()), final["topics"]


def test_nothing_running_exits_1_and_says_so(tmp_path):
    env = {**os.environ, "CDMP_BUS_PORT": str(free_base_port())}
    r = _telemetry(env, "--once", "--duration", "0.5")
    assert r.returncode == 1
    assert "nothing received" in r.stderr
    assert "(nothing received yet)" in r.stdout


@pytest.mark.parametrize("args, message", [
    (["--duration", "0"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--interval", "0"], "--interval"),
    (["--record", "/no/such/folder/x.mcap"], "does not exist"),
    (["--ns", "bad ns!"], "namespace"),
])
def test_bad_options_are_refused_with_one_line(args, message, capsys):
    assert cli.main(["telemetry", *args]) == 1  # refused before any session is opened
    err = capsys.readouterr().err
    assert err.startswith("cdmp telemetry: error:") and message in err, err
    assert err.count("\n") == 1, err


def test_renderers_cope_with_an_empty_snapshot():
    from cdmp.record import RecorderStats

    view = TelemetryView(K)
    stats = RecorderStats(received=0, processed=0, decoded=0, bad=0, dropped=0, queued=0,
                          written=0, file_bytes=0, write_error="", topics={})
    snap = view.snapshot(stats, elapsed=0.0)
    json.dumps(snap)
    assert "(nothing received yet)" in render_screen(snap)
    assert "driver -" in render_line(snap, K)

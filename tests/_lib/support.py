"""Helpers for multi-process tests: free bus ports, real child processes, waiting."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from cdmp.bus import Bus, free_base_port  # noqa: F401 - re-exported for the tests
from cdmp.errors import BusError
from cdmp.protocol import DriverState, Reply, decode


class Procs:
    """Start ``cdmp`` subcommands as real child processes on one bus port."""

    def __init__(self, port: int, tmp_path) -> None:
        self.port = port
        self.env = {**os.environ, "CDMP_BUS_PORT": str(port), "PYTHONUNBUFFERED": "1"}
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, object] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.tmp_path / f"{name}.log", "w")  # noqa: SIM115 - closed at teardown
        p = subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", *args], env=self.env,
                             stdout=log, stderr=subprocess.STDOUT)
        self.procs[name] = p
        self._logs[name] = log
        return p

    def log(self, name: str) -> str:
        return (self.tmp_path / f"{name}.log").read_text()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name]
        p.send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGINT):
            p.wait(10)

    def stop_all(self, grace: float = 10.0) -> dict[str, int]:
        """SIGTERM every child, SIGKILL what is left after ``grace`` seconds in all, then
        close the logs."""
        codes = {}
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait(5)
        for f in self._logs.values():
            f.close()
        return codes


def wait_for(predicate: Callable[[], object], timeout: float, what: str, every=0.01,
             show: Callable[[], object] | None = None):
    """Poll ``predicate`` until it returns a truthy value; fail the test with ``what`` (and
    what ``show()`` returns, to see the state it was stuck in)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    seen = f"; last seen: {show()!r}" if show is not None else ""
    pytest.fail(f"timed out after {timeout} s waiting for {what}{seen}")


def latest_state(sub) -> DriverState | None:
    payload = sub.peek()
    return None if payload is None else decode(payload, DriverState)


def request_ok(bus: Bus, key: str, message, timeout: float = 5.0) -> dict:
    """Send a request and return its data; fail the test with the error if refused."""
    reply: Reply = bus.request(key, message, timeout=timeout)
    assert reply.ok, f"{key} refused: {reply.error}"
    return reply.data or {}


def request_until_up(bus: Bus, key: str, message, timeout: float = 20.0) -> Reply:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return bus.request(key, message, timeout=1.0)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def next_generator_status(op):
    """The first generator status a :class:`~cdmp.apps.cell.Cell` receives after now. The
    generator puts one on a wall-clock period, so in a fast lockstep cell (``cdmp pair``) the
    newest one received may be from well before, in robot time, the moment the test waited
    for (e.g. a phase from within a pause's ramp)."""
    seq = op.generator().seq
    return op.wait(lambda: (g := op.generator()) is not None and g.seq > seq and g,
                   timeout=30, what="a new generator status")

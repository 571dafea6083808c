"""Shared fixtures: free bus ports, real child processes, an in-process client bus.

Every multi-process test runs on its own base port (``CDMP_BUS_PORT``) so tests never see each
other's robots, and every child process is bounded by a timeout and killed at teardown.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from support import Procs, free_base_port

import cdmp.robot  # noqa: F401 - before any test module imports MuJoCo: its headless default
from cdmp.bus import Bus


@pytest.fixture
def bus_port(monkeypatch) -> int:
    port = free_base_port()
    monkeypatch.setenv("CDMP_BUS_PORT", str(port))
    return port


@pytest.fixture
def procs(bus_port, tmp_path) -> Iterator[Procs]:
    p = Procs(bus_port, tmp_path)
    try:
        yield p
    finally:
        p.stop_all()


@pytest.fixture
def client(bus_port) -> Iterator[Bus]:
    """An in-process tool session (connects to every role's port)."""
    with Bus(None) as bus:
        yield bus



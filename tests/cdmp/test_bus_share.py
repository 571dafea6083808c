"""Two roles on one Zenoh session (:meth:`cdmp.bus.Bus.share`, what ``cdmp pair`` runs on): a
put reaches the other role's :class:`~cdmp.bus.Polled` subscription inside the call, samples
from another session arrive too, and closing each bus closes what it should."""

from __future__ import annotations

import time

import pytest

from cdmp.bus import Bus, BusError, Polled, free_base_port


@pytest.fixture
def pair_bus(monkeypatch):
    monkeypatch.setenv("CDMP_BUS_PORT", str(free_base_port()))
    owner = Bus("driver").open()
    shared = owner.share("generator")
    try:
        yield owner, shared
    finally:
        owner.close()
        shared.close()


def test_a_put_is_in_the_other_roles_subscription_when_the_call_returns(pair_bus):
    owner, shared = pair_bus
    states = shared.latest(shared.keys.driver_state)
    commands = owner.latest(owner.keys.driver_command)
    assert isinstance(states, Polled) and isinstance(commands, Polled)
    state_pub = owner.control_publisher(owner.keys.driver_state)
    cmd_pub = shared.control_publisher(shared.keys.driver_command)
    time.sleep(0.1)  # the declarations are local: no discovery to wait for
    for i in range(200):
        state_pub.put(b"s%d" % i)
        assert states.fresh  # no wait, no thread: already there
        assert states.take() == b"s%d" % i
        assert states.take() is None
        cmd_pub.put(b"c%d" % i)
        got, stamp = commands.take_stamped()
        assert got == b"c%d" % i and stamp > 0.0
    assert states.received == 200 and commands.received == 200
    # three puts before a read: the newest is taken, all three counted
    for i in range(3):
        state_pub.put(b"x%d" % i)
    assert states.take() == b"x2" and states.received == 203


def test_a_polled_wait_times_out_and_finds_another_sessions_sample(pair_bus):
    owner, shared = pair_bus
    states = shared.latest(shared.keys.driver_state)
    t0 = time.monotonic()
    assert states.wait(0.05) is False
    waited = time.monotonic() - t0
    assert 0.05 <= waited < 0.5
    with Bus(None) as tool:  # another session: over loopback, from Zenoh's receive thread
        pub = tool.control_publisher(tool.keys.driver_state)
        deadline = time.monotonic() + 10.0
        while not states.fresh and time.monotonic() < deadline:
            pub.put(b"remote")
            states.wait(0.05)
        assert states.take() == b"remote"


def test_closing_the_shared_bus_leaves_the_session_to_its_owner(monkeypatch):
    monkeypatch.setenv("CDMP_BUS_PORT", str(free_base_port()))
    owner = Bus("driver").open()
    shared = owner.share("generator")
    got = owner.latest(owner.keys.driver_command)
    shared.declare_alive("generator")
    shared.close()
    assert owner.session is not None
    owner.control_publisher(owner.keys.driver_command).put(b"still open")
    assert got.take() == b"still open"
    owner.close()
    assert owner.session is None
    with pytest.raises(BusError, match="unknown role"):
        Bus("driver").share("tool")
    with pytest.raises(BusError, match="not open"):
        Bus("driver").share("generator")


def test_free_base_ports_asked_from_threads_at_once_are_all_different():
    """Two cells launched at once from one process (5.8's runs beside each other) each ask
    for a port range before either listens: the ranges handed out never repeat."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(8) as pool:
        bases = list(pool.map(lambda _: free_base_port(), range(100)))
    assert len(set(bases)) == len(bases)
    assert all(20000 <= b < 32760 and b % 8 == 0 for b in bases)

"""Rate: absolute deadlines, and the phase-locked wait on an input (``sleep(wake=latest)``).

The input is a real :class:`~cdmp.bus.Latest` fed by a real Zenoh publisher on loopback. Every
assertion is an ordering or a bound that load can only make easier to meet (a loaded VM makes
the loop later, never earlier), with periods long enough that a VM stall does not decide them.
"""

from __future__ import annotations

import threading
import time

import pytest

from cdmp.bus import Bus
from cdmp.errors import ConfigError
from cdmp.rate import Rate


@pytest.fixture
def wire(client: Bus):
    """A publisher and a latest-value subscription on one key, connected."""
    pub = client.control_publisher("test/rate/input")
    latest = client.latest("test/rate/input")
    deadline = time.monotonic() + 10.0
    while latest.received == 0 and time.monotonic() < deadline:
        pub.put(b"hello")
        time.sleep(0.02)
    assert latest.received > 0, "the subscription never saw its own publisher"
    latest.take()
    return pub, latest


def test_refuses_bad_rates_and_lock_settings():
    with pytest.raises(ConfigError, match="out of range"):
        Rate(0.5)
    with pytest.raises(ConfigError, match="lock_phase"):
        Rate(100.0, lock_phase=1.5)
    with pytest.raises(ConfigError, match="lock_phase"):
        Rate(100.0, lock_gain=-0.1)


def test_without_an_input_the_tick_waits_for_its_deadline(wire):
    _, latest = wire
    rate = Rate(5.0)  # 200 ms slots
    deadline = rate.next_tick
    rate.sleep(wake=latest)
    assert time.monotonic() >= deadline
    assert rate.stats().woken == 0


def test_an_input_within_the_slot_starts_the_tick_before_the_deadline(wire):
    pub, latest = wire
    rate = Rate(2.0)  # 500 ms slots: a stall of several hundred ms still leaves room
    deadline = rate.next_tick
    sent = []

    def publish() -> None:
        time.sleep(0.05)
        sent.append(time.monotonic())
        pub.put(b"state")

    t = threading.Thread(target=publish)
    t.start()
    on_time = rate.sleep(wake=latest)
    woke = time.monotonic()
    t.join()
    assert on_time
    assert sent and woke >= sent[0]
    assert woke < deadline, "the tick waited for the deadline although the input had arrived"
    assert latest.take() == b"state"  # the tick gets the sample that woke it
    st = rate.stats()
    assert st.woken == 1 and st.ticks == 1
    # the grid stays absolute: the next deadline is one period on (pulled by at most 1 %)
    assert abs(rate.next_tick - (deadline + rate.period)) <= 0.01 * rate.period + 1e-9


def test_an_early_tick_never_starts_the_next_slot_before_it_opens(wire):
    pub, latest = wire
    rate = Rate(4.0)  # 250 ms slots
    first_deadline = rate.next_tick
    pub.put(b"one")
    time.sleep(0.02)
    rate.sleep(wake=latest)  # woken at once by the waiting sample
    latest.take()
    pub.put(b"two")  # arrives before the next slot opens (at first_deadline, +/- 1 % pull)
    time.sleep(0.02)
    rate.sleep(wake=latest)
    assert time.monotonic() >= first_deadline - 0.01 * rate.period
    assert latest.take() == b"two"


def test_a_faster_input_never_speeds_the_loop_up(wire):
    pub, latest = wire
    stop = threading.Event()

    def flood() -> None:  # five inputs per tick
        while not stop.is_set():
            pub.put(b"x")
            time.sleep(0.01)

    t = threading.Thread(target=flood)
    t.start()
    rate = Rate(20.0)  # 50 ms slots
    try:
        start = time.monotonic()
        n = 12
        for _ in range(n):
            rate.sleep(wake=latest)
            latest.take()
        elapsed = time.monotonic() - start
    finally:
        stop.set()
        t.join()
    # one tick per slot: n ticks span at least n - 1 periods (less the bounded pull per tick)
    assert elapsed >= (n - 1) * rate.period - n * 0.01 * rate.period
    assert rate.stats().woken > 0


def test_take_stamped_gives_the_arrival_time(wire):
    pub, latest = wire
    before = time.monotonic()
    pub.put(b"stamped")
    deadline = time.monotonic() + 5.0
    while not latest.fresh and time.monotonic() < deadline:
        time.sleep(0.005)
    payload, stamp = latest.take_stamped()
    assert payload == b"stamped"
    assert before <= stamp <= time.monotonic()
    assert latest.take_stamped() == (None, 0.0)  # consumed
    assert not latest.fresh


def test_realtime_priority_is_opt_in_and_bounded():
    import os

    from cdmp.errors import CdmpError
    from cdmp.rt import realtime_priority

    before = os.sched_getscheduler(0)
    assert realtime_priority(0) is False
    assert os.sched_getscheduler(0) == before
    with pytest.raises(CdmpError, match="outside"):
        realtime_priority(100)
    seen = {}

    def in_a_thread() -> None:  # only this thread changes policy (and it ends)
        seen["ok"] = realtime_priority(1)
        seen["policy"] = os.sched_getscheduler(0)

    t = threading.Thread(target=in_a_thread)
    t.start()
    t.join()
    assert seen["policy"] == (os.SCHED_FIFO if seen["ok"] else before)
    assert os.sched_getscheduler(0) == before

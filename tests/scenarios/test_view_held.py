"""``cdmp view`` draws the arm every tick by default, held or not; with a held rate below its
own (``--held-rate 1``) it does not redraw a held arm every tick, yet draws a moved one at the
next tick: a real Zenoh bus on loopback (this test's session plays the driver and puts
DriverStates on ``<ns>/driver/state/slow``), a real :class:`~cdmp.apps.view.Viewer` ticked
by the test (lockstep: one state, one tick) and a client of Foxglove's protocol subscribed to
``/tf``, ``/wrench`` and ``/joints``. Every tick sends ``/joints`` (the plots) after the 3D
channels, so the ``/joints`` of a state marks the end of what that tick sent; ``/tf`` is
counted up to it. The wrench arrow (a noisy measurement) is drawn every tick, held or not.
"""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_client import FoxgloveClient
from support import wait_for

from cdmp import protocol as P
from cdmp.apps.view import HELD_Q_RAD, HELD_RESEND_S, Viewer
from cdmp.bus import Bus
from cdmp.errors import ConfigError
from cdmp.record.scene import TOPICS, stamp_ns
from cdmp.robot import iiwa14

pytestmark = pytest.mark.scenario

RATE_HZ = 30.0
RESEND_TICKS = round(HELD_RESEND_S * RATE_HZ)
STAMP0 = 1_797_000_000.0


class Driver:
    """This test's session as the driver: puts one DriverState per step on the slow key."""

    def __init__(self, bus: Bus, viewer: Viewer) -> None:
        self.pub = bus.telemetry_publisher(bus.keys.driver_state_slow)
        self.viewer = viewer
        self.seq = 0

    def put(self, q, *, q_cmd=None, force=0.0) -> P.DriverState:
        self.seq += 1
        z = np.zeros(7)
        state = P.DriverState(
            seq=self.seq, stamp=STAMP0 + 0.02 * self.seq, robot_time=0.02 * self.seq,
            q=np.asarray(q, dtype=float), qd=z, tau_measured=z, tau_ext=z,
            wrench_tcp=np.array([force, 0.0, 0.0, 0.0, 0.0, 0.0]),
            tcp_pose=np.array([0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]),
            q_cmd=np.asarray(q if q_cmd is None else q_cmd, dtype=float),
            last_command_seq=self.seq, status=P.DriverStatus.COMMANDING,
            clock=P.ClockMode.LOCKSTEP, driver="sim", gripper=0.5)
        ring = self.viewer._state  # the view's ring of one: wait until the state is in it
        self.pub.put(P.encode(state))
        wait_for(ring.poll, 30, f"the view to receive state {self.seq}")
        return state


def step(driver: Driver, viewer: Viewer, fox: FoxgloveClient, q, *, force=0.0,
         **kw) -> bool:
    """One state, one tick; whether that tick sent /tf of that state (and it sent the
    wrench arrow of that state, if there is a force)."""
    state = driver.put(q, force=force, **kw)
    start = len(fox.received)
    viewer.tick()
    ns = stamp_ns(state.stamp)
    got = fox.collect(lambda r: any(m.topic == TOPICS.joints and m.log_time_ns == ns
                                    for m in r[start:]), 30)[start:]
    tf = [m for m in got if m.topic == TOPICS.tf]
    assert all(m.log_time_ns == ns for m in tf) and len(tf) <= 1
    if force:
        assert [m.log_time_ns for m in got if m.topic == TOPICS.wrench] == [ns]
    return bool(tf)


def test_by_default_a_held_arm_is_drawn_every_tick(bus_port):
    rng = np.random.default_rng(9)
    q0 = np.array(iiwa14.Q_HOME)
    with Bus("driver") as bus, Viewer(host="127.0.0.1", port=0, rate_hz=RATE_HZ) as viewer, \
            FoxgloveClient(f"ws://127.0.0.1:{viewer.port}") as fox:
        driver = Driver(bus, viewer)
        fox.subscribe(TOPICS.tf, TOPICS.wrench, TOPICS.joints)
        wait_for(lambda: viewer._listener.subscriptions >= 3, 30, "the client's subscriptions")
        sent = [step(driver, viewer, fox, q0 + rng.uniform(-0.3, 0.3, 7) * HELD_Q_RAD)
                for _ in range(RESEND_TICKS)]
        assert sent == [True] * RESEND_TICKS, sent
        assert viewer.counters["held"] == 0


@pytest.mark.parametrize(("held_hz", "every"), [(30.0, 1), (20.0, 1), (15.0, 2), (1.0, 30),
                                               (0.7, 42)])
def test_a_held_arm_is_sent_again_at_least_as_often_as_asked(held_hz, every):
    with Viewer(host="127.0.0.1", port=0, rate_hz=RATE_HZ, held_rate_hz=held_hz) as viewer:
        assert viewer._held.resend_ticks == every  # whole ticks, never below the asked rate
        assert RATE_HZ / every >= held_hz


def test_a_held_rate_out_of_range_is_refused_by_name():
    for bad in (0.0, -1.0, 31.0):
        with pytest.raises(ConfigError, match="--held-rate"):
            Viewer(host="127.0.0.1", port=0, rate_hz=RATE_HZ, held_rate_hz=bad)


def test_a_held_arm_is_not_redrawn_every_tick_but_a_moved_one_is_drawn_at_the_next_tick(
        bus_port):
    rng = np.random.default_rng(8)
    q0 = np.array(iiwa14.Q_HOME)
    with Bus("driver") as bus, Viewer(host="127.0.0.1", port=0, rate_hz=RATE_HZ,
                                      held_rate_hz=1.0 / HELD_RESEND_S) as viewer, \
            FoxgloveClient(f"ws://127.0.0.1:{viewer.port}") as fox:
        driver = Driver(bus, viewer)
        fox.subscribe(TOPICS.tf, TOPICS.wrench, TOPICS.joints)
        wait_for(lambda: viewer._listener.subscriptions >= 3, 30, "the client's subscriptions")

        def noise():  # what a held arm's encoders do: well under the bound
            return rng.uniform(-0.3, 0.3, 7) * HELD_Q_RAD

        assert step(driver, viewer, fox, q0)  # the first state is drawn
        held = [step(driver, viewer, fox, q0 + noise()) for _ in range(RESEND_TICKS - 2)]
        assert not any(held)  # held: plots only (each tick's /joints did come)

        q1 = q0.copy()
        q1[3] += 3 * HELD_Q_RAD  # 30 um at the TCP: a real move
        assert step(driver, viewer, fox, q1)
        assert step(driver, viewer, fox, q1, q_cmd=q1 + 0.01)  # the setpoint moved
        assert not step(driver, viewer, fox, q1 + noise(), q_cmd=q1 + 0.01, force=2.0)
        assert not step(driver, viewer, fox, q1, q_cmd=q1 + 0.01, force=2.5)  # arrow only

        # held for a second of ticks: drawn again once, at the resend tick, and only then
        sent = [step(driver, viewer, fox, q1 + noise(), q_cmd=q1 + 0.01,
                     force=float(rng.uniform(1, 3))) for _ in range(RESEND_TICKS)]
        assert sent == [False] * (RESEND_TICKS - 3) + [True, False, False], sent

        # a client that subscribes now gets the held arm at the next tick
        with FoxgloveClient(f"ws://127.0.0.1:{viewer.port}") as late:
            late.subscribe(TOPICS.tf)
            wait_for(lambda: viewer._listener.subscriptions >= 3, 30, "the late subscription")
            assert step(driver, viewer, fox, q1, q_cmd=q1 + 0.01, force=2.0)
            late.collect(lambda r: any(m.topic == TOPICS.tf for m in r), 30)
        c = viewer.counters
        assert c["states"] == driver.seq and c["held"] == c["states"] - 5  # 5 drawn

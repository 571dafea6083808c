"""The supervisor process: modes, teaching, tasks, collisions, health (thesis chapter 4).

The decisions are :class:`controller.core.SupervisorCore`'s (stepped on typed inputs, no
I/O); this module is its node: it wires the core to Zenoh and steps it at ``rate_hz``
(default 100 Hz), and at once when a reply arrives. Operator requests arrive on
``<ns>/supervisor/<op>`` queryables (``OPS``; see :mod:`controller.operations`) and are
answered with the core's result. The supervisor never commands the robot directly: it drives
the generator (``GeneratorControl``) and the driver's gripper, reads the library over the bus
— each request sent from a worker thread per target, so the loop never waits — records
demonstrations from the DriverState stream, and publishes SupervisorStatus and Events.

What the driver can do (its DriverInfo on ``<ns>/driver/info``) is taken from the driver's
announcement when it starts and asked for (a ``get``, from a reader thread) when the
supervisor starts and whenever the driver's liveliness token appears, so a supervisor started
after the driver, or a restarted driver, is read too.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable

from cdmp.bus import Bus
from cdmp.errors import BusError, CdmpError, ConfigError, ProtocolError, SupervisorError
from cdmp.protocol import (
    DriverInfo,
    DriverState,
    GeneratorStatus,
    Mode,
    SupervisorRequest,
    decode,
    encode,
)
from cdmp.protocol import Reply as WireReply
from cdmp.rt import install_stop_signals, tune_gil
from controller.core import SupervisorCore
from controller.operations import OPS
from controller.policy import (
    AUTONOMOUS_STIFFNESS,
    DAMPING,
    SupervisorPolicy,
    autonomous_coupling,
    guidance_coupling,
    primitive_dict,
)
from controller.ports import Alive, Inputs, OperatorReply, OperatorRequest, Reply, Request, Target

__all__ = [
    "AUTONOMOUS_STIFFNESS",
    "DAMPING",
    "OPS",
    "Requester",
    "Send",
    "SupervisorNode",
    "autonomous_coupling",
    "guidance_coupling",
    "main",
    "primitive_dict",
    "run",
]

log = logging.getLogger(__name__)

_OPERATOR_TIMEOUT = 28.0  # an operator request not started by then is refused [s]
_ANSWER_GRACE = 1.0  # how much longer a queryable waits for that refusal [s]
# (both under the CLI's 30 s, controller.client.request, so the operator reads the answer)
_STATUS_PERIOD = 0.1  # SupervisorStatus publication period [s]


class _OperatorInbox:
    """Operator requests from the queryables' threads to the loop, and the answers back."""

    def __init__(self, wake: threading.Event) -> None:
        self._wake = wake
        self._ids = itertools.count(1)
        self._incoming: queue.SimpleQueue[OperatorRequest] = queue.SimpleQueue()
        self._waiting: dict[int, tuple[threading.Event, list]] = {}
        self._lock = threading.Lock()

    def submit(self, req: SupervisorRequest, *, timeout: float = _OPERATOR_TIMEOUT,
               grace: float = _ANSWER_GRACE) -> dict:
        """(a queryable's thread) Hand ``req`` to the loop; its answer, or raise its error.

        The loop refuses ``req`` if it could not start it within ``timeout`` [s] (on
        ``time.monotonic``, the loop's clock); this waits ``grace`` [s] longer for that
        answer.

        Raises:
            BusError: no answer at all (the loop is stuck).
        """
        rid = next(self._ids)
        done, box = threading.Event(), []
        with self._lock:
            self._waiting[rid] = (done, box)
        self._incoming.put(OperatorRequest(rid, req.op, dict(req.args or {}), timeout,
                                           time.monotonic() + timeout))
        self._wake.set()
        if not done.wait(timeout + grace):
            with self._lock:
                self._waiting.pop(rid, None)
            raise BusError(f"the supervisor did not answer {req.op} within {timeout} s",
                           value=req.op)
        reply: OperatorReply = box[0]
        if reply.error is not None:
            raise reply.error
        return reply.data or {}

    def take(self) -> list[OperatorRequest]:
        out = []
        while True:
            try:
                out.append(self._incoming.get_nowait())
            except queue.Empty:
                return out

    def answer(self, reply: OperatorReply) -> None:
        with self._lock:
            waiting = self._waiting.pop(reply.id, None)
        if waiting is not None:  # (else its queryable gave up waiting)
            done, box = waiting
            box.append(reply)
            done.set()


Send = Callable[[Request, float], WireReply]
"""Sends a request and returns its answer within a time-out [s] (the node's: over the bus).
Raises BusError for no (readable) answer, another CdmpError for a request it cannot send."""


class Requester:
    """Sends the core's requests, one worker thread per target (each in order), and
    collects the replies. A request nobody answered comes back ``timed_out``.

    A request still queued once its deadline (``time.monotonic``, the core's clock) has
    passed, or once the core cancelled it, is dropped unsent (the core has given up on it
    already) and counted (``counters``). A request that goes out gets what is left until its
    deadline. A failure of ``send`` itself is logged and answered as an error reply.
    """

    def __init__(self, send: Send, wake: threading.Event) -> None:
        self._send = send
        self._wake = wake
        self._replies: queue.SimpleQueue[Reply] = queue.SimpleQueue()
        self._queues: dict[Target, queue.SimpleQueue[Request | None]] = {}
        self._cancelled: dict[Target, set[int]] = {t: set() for t in Target}
        self._lock = threading.Lock()
        self.counters = {"requests_expired_unsent": 0, "requests_cancelled_unsent": 0,
                         "request_send_errors": 0}
        self._threads: list[threading.Thread] = []
        for target in Target:
            q: queue.SimpleQueue[Request | None] = queue.SimpleQueue()
            self._queues[target] = q
            t = threading.Thread(target=self._work, args=(q, target), daemon=True,
                                 name=f"supervisor-{target.value}")
            t.start()
            self._threads.append(t)

    def _count(self, key: str) -> None:
        with self._lock:
            self.counters[key] += 1

    def _dropped(self, req: Request) -> bool:
        """``req`` is not to be sent (cancelled, or past its deadline)."""
        with self._lock:
            cancelled = self._cancelled[req.target]
            hit = req.id in cancelled
            # the queue is in id order: no earlier request of this target is still to come
            cancelled.difference_update([i for i in cancelled if i <= req.id])
        if hit:
            self._count("requests_cancelled_unsent")
            return True
        if time.monotonic() >= req.deadline:
            self._count("requests_expired_unsent")
            return True
        return False

    def _work(self, q: queue.SimpleQueue, target: Target) -> None:
        while (req := q.get()) is not None:
            if self._dropped(req):
                continue
            try:
                r = self._send(req, max(req.deadline - time.monotonic(), 1e-3))
                reply = Reply(req.id, r.ok, r.data or {}, r.error)
            except BusError as e:  # no (readable) answer
                reply = Reply(req.id, False, error=str(e), timed_out=True)
            except CdmpError as e:  # the request itself could not be encoded
                reply = Reply(req.id, False, error=str(e))
            except Exception as e:  # noqa: BLE001 - a bug here must not end the worker
                log.exception("sending request %d to the %s failed", req.id, target.value)
                self._count("request_send_errors")
                reply = Reply(req.id, False, error=f"internal error sending to the "
                                                   f"{target.value}: {type(e).__name__}: {e}")
            self._replies.put(reply)
            self._wake.set()

    def send(self, req: Request) -> None:
        self._queues[req.target].put(req)

    def counted(self) -> dict[str, int]:
        """A copy of ``counters``."""
        with self._lock:
            return dict(self.counters)

    def cancel(self, req: Request) -> None:
        """Do not send ``req`` if it has not gone out yet."""
        with self._lock:
            self._cancelled[req.target].add(req.id)

    def take(self) -> list[Reply]:
        out = []
        while True:
            try:
                out.append(self._replies.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        for q in self._queues.values():
            q.put(None)
        for t in self._threads:
            t.join(timeout=1.0)


def _key(keys, req: Request) -> str:
    """The key expression ``req`` goes to."""
    if req.target is Target.GENERATOR:
        return keys.generator_control
    if req.target is Target.LIBRARY:
        return keys.library(req.message.op)
    return keys.driver("gripper")


class SupervisorNode:
    """The core on the bus: subscriptions in, requests, answers, status and events out."""

    def __init__(self, bus: Bus, *, policy: SupervisorPolicy | None = None) -> None:
        self.bus = bus
        self.keys = bus.keys
        self.core = SupervisorCore(policy=policy)
        self.wake = threading.Event()
        self.svc_counters: dict[str, int] = {}
        self._alive: collections.deque = collections.deque()
        self._states: collections.deque = collections.deque(maxlen=200_000)
        self._gen_statuses: collections.deque = collections.deque(maxlen=10_000)
        self._state_sub = None  # the full-rate driver state, in hand guidance
        self._recording = False
        self._examined = 0
        self._seq = 0
        self._inbox = _OperatorInbox(self.wake)
        self._requester: Requester | None = None
        self._infos: collections.deque[bytes] = collections.deque(maxlen=4)  # answers
        self._infos_examined = 0
        self._info_wanted = threading.Event()
        self._closing = False
        self._info_thread: threading.Thread | None = None

    def open(self) -> None:
        bus, keys = self.bus, self.keys
        # the decimated copy (a state every 20 ms, every state of a slower driver, the lockstep
        # heartbeats and the driver's last state): the supervisor judges the driver's status
        # and silence (stale after 0.3 s), which needs no 1 kHz stream; the generator and the
        # driver's watchdog keep the per-cycle safety. Receiving the 1 kHz stream took ~10 %
        # of one core (scripts/measure/cell_cpu.py); every state is taken only in hand
        # guidance, where demonstrations record (_follow_recording)
        self._state_latest = bus.latest(keys.driver_state_slow)
        bus.subscribe(keys.generator_status, self._on_gen_status)
        self._info_latest = bus.latest(keys.driver_info)  # the driver's announcements
        bus.watch_alive(self._on_alive)
        self._info_wanted.set()  # a driver already running announced before we listened
        self._info_thread = threading.Thread(target=self._read_info, daemon=True,
                                             name="supervisor-driver-info")
        self._info_thread.start()
        self._requester = Requester(
            lambda req, timeout: bus.request(_key(keys, req), req.message, timeout=timeout),
            self.wake)
        for op in OPS:
            bus.serve(keys.supervisor(op), SupervisorRequest,
                      lambda req, op=op: self._inbox.submit(_for_op(req, op)),
                      self.svc_counters)
        self._status_pub = bus.event_publisher(keys.supervisor_status)
        self._events_pub = bus.event_publisher(keys.supervisor_events)
        bus.declare_alive("supervisor")

    def close(self) -> None:
        self._closing = True
        self._info_wanted.set()
        if self._info_thread is not None:
            self._info_thread.join(timeout=3.0)  # a get under way ends within its 2 s
        if self._requester is not None:
            self._requester.close()

    def _read_info(self) -> None:
        """(reader thread) Ask for the driver's DriverInfo each time it is wanted."""
        while True:
            self._info_wanted.wait()
            self._info_wanted.clear()
            if self._closing:
                return
            try:
                for r in self.bus.session.get(self.keys.driver_info, timeout=2.0):
                    if r.ok is not None:
                        self._infos.append(r.ok.payload.to_bytes())
                        self.wake.set()
            except Exception as e:  # noqa: BLE001 - the session is closing, or a bus error
                if self._closing:
                    return
                log.warning("reading the driver's capabilities failed: %s", e)

    # Zenoh callbacks: store only
    def _on_alive(self, name: str, up: bool) -> None:
        self._alive.append(Alive(name, up))
        if name == "driver":  # a (re)started driver: read what it can do (asked on a loss
            self._info_wanted.set()  # too, in case the new token's arrival came first)

    def _on_gen_status(self, sample) -> None:  # every status: no transition may be missed
        self._gen_statuses.append(sample.payload.to_bytes())

    def _on_state(self, sample) -> None:  # subscribed in hand guidance: kept while recording
        if self._recording:
            self._states.append(sample.payload.to_bytes())

    def _follow_recording(self) -> None:
        """Take every driver state while a demonstration can record (hand guidance, where
        teaching starts, so the subscription is up before a recording begins) and keep those
        of a recording; none otherwise."""
        core = self.core
        self._recording = core.recording
        wanted = self._recording or core.mode is Mode.HAND_GUIDANCE
        if wanted and self._state_sub is None:
            self._state_sub = self.bus.subscribe(self.keys.driver_state, self._on_state)
        elif not wanted and self._state_sub is not None:
            self.bus.unsubscribe(self._state_sub)
            self._state_sub = None
        if not self._recording:
            self._states.clear()

    def _decoded(self, payloads: collections.deque, cls, counter: str) -> list:
        out = []
        while payloads:
            try:
                out.append(decode(payloads.popleft(), cls))
            except ProtocolError:
                self.core.bad_input(counter)
        return out

    def step(self) -> None:
        core = self.core
        alive = []
        while self._alive:
            alive.append(self._alive.popleft())
        recorded = self._decoded(self._states, DriverState, "bad_driver_state")
        state = None
        payload = self._state_latest.take()
        if payload is not None:
            self._examined += 1  # the others were overwritten unread: count them too
            core.counters["superseded_driver_state"] = (self._state_latest.received
                                                        - self._examined)
            try:
                state = decode(payload, DriverState)
            except ProtocolError as e:
                core.bad_input("bad_driver_state", f"bad driver state dropped: {e}")
        statuses = self._decoded(self._gen_statuses, GeneratorStatus, "bad_generator_status")
        payload = self._info_latest.take()
        if payload is not None:  # announced (once a second): counted as the states are
            self._infos_examined += 1
            core.counters["superseded_driver_info"] = (self._info_latest.received
                                                       - self._infos_examined)
            self._infos.append(payload)
        infos = self._decoded(self._infos, DriverInfo, "bad_driver_info")
        out = core.step(Inputs(
            now=time.monotonic(), wall=time.time(), alive=alive,
            driver_info=infos[-1] if infos else None, driver_state=state,
            # freshness from the arrival time, so a busy supervisor never calls it stale
            driver_state_age=self._state_latest.age, recorded=recorded, generator=statuses,
            replies=self._requester.take(), operator=self._inbox.take()))
        for req in out.cancelled:
            self._requester.cancel(req)
        for req in out.requests:
            self._requester.send(req)
        for reply in out.replies:
            self._inbox.answer(reply)
        for ev in out.events:
            self._events_pub.put(encode(ev))
        self._follow_recording()

    def publish_status(self) -> None:
        self._seq += 1
        core = self.core
        core.counters.update({f"svc_{k}": v for k, v in dict(self.svc_counters).items()})
        if self._requester is not None:
            core.counters.update(self._requester.counted())
        self._status_pub.put(encode(core.status(self._seq)))


def _for_op(req: SupervisorRequest, op: str) -> SupervisorRequest:
    """The request, if its ``op`` is the operation of the key it arrived on."""
    if req.op != op:
        raise SupervisorError(f"a {req.op!r} request sent to the supervisor {op!r} queryable",
                              value=req.op, allowed=[op])
    return req


def run(bus: Bus, stop: threading.Event, *, rate_hz: float = 100.0,
        policy: SupervisorPolicy | None = None) -> None:
    """Step the supervisor at ``rate_hz`` [Hz] (and on every reply) until ``stop``."""
    node = SupervisorNode(bus, policy=policy)
    node.open()
    period = 1.0 / rate_hz
    last_status = -float("inf")
    next_t = time.monotonic()
    try:
        while not stop.is_set():
            node.wake.clear()
            node.step()
            now = time.monotonic()
            if now - last_status >= _STATUS_PERIOD:
                last_status = now
                node.publish_status()
            if now >= next_t:
                next_t += period
                if next_t <= now:  # late: the schedule restarts from now
                    next_t = now + period
            delay = next_t - time.monotonic()
            if delay > 0:
                node.wake.wait(delay)
    finally:
        node.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp supervisor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ns", default="iiwa")
    ap.add_argument("--zenoh-config", default=None)
    ap.add_argument("--rate", type=float, default=100.0, help="loop rate [Hz]")
    ap.add_argument("--config", default=None, metavar="CELL_TOML",
                    help="take the gains, thresholds and retreat time from this cell file "
                         "(default: the built-in ones, deploy/cell.toml's defaults)")
    args = ap.parse_args(argv)
    try:
        policy = SupervisorPolicy.from_cell(args.config)
    except ConfigError as e:
        log.error("supervisor: %s", e)
        return 2
    tune_gil(0.001)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        with Bus("supervisor", ns=args.ns, config=args.zenoh_config) as bus:
            run(bus, stop, rate_hz=args.rate, policy=policy)
    except BusError as e:
        log.error("supervisor stopped: %s", e)
        return 1
    return 0

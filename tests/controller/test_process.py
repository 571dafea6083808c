"""controller.process: the node's request workers and operator inbox, on in-memory ports.

The :class:`~controller.process.Requester` is given a ``send`` function standing for the bus
(it records what went out and can hold a request, fail, or answer); the clock is the real
``time.monotonic``, as in the node.
"""

from __future__ import annotations

import threading
import time

import pytest

from cdmp.errors import BusError, ProtocolError, SupervisorError
from cdmp.protocol import GeneratorControl, GeneratorOp, SimRequest, SupervisorRequest
from cdmp.protocol import Reply as WireReply
from controller.ports import OperatorReply, Reply, Request, Target
from controller.process import Requester, _OperatorInbox


class _Port:
    """Records each request sent (with its time-out); holds the first until ``release``."""

    def __init__(self, fail: dict[int, Exception] | None = None) -> None:
        self.sent: list[tuple[int, float]] = []
        self.started = threading.Event()
        self.release = threading.Event()
        self.fail = fail or {}

    def __call__(self, req: Request, timeout: float) -> WireReply:
        self.sent.append((req.id, timeout))
        if len(self.sent) == 1:
            self.started.set()
            assert self.release.wait(5.0)
        if req.id in self.fail:
            raise self.fail[req.id]
        return WireReply(ok=True, data={"id": req.id})


def _req(rid: int, timeout: float, target: Target = Target.GENERATOR) -> Request:
    msg = (GeneratorControl(op=GeneratorOp.STATUS) if target is Target.GENERATOR
           else SimRequest(op="gripper"))
    return Request(rid, target, msg, timeout, time.monotonic() + timeout)


def _replies(requester: Requester, wake: threading.Event, n: int) -> dict[int, Reply]:
    out: dict[int, Reply] = {}
    end = time.monotonic() + 5.0
    while len(out) < n and time.monotonic() < end:
        wake.wait(0.05)
        wake.clear()
        out.update({r.id: r for r in requester.take()})
    return out


@pytest.fixture
def wake():
    return threading.Event()


def test_a_request_whose_deadline_passed_in_the_queue_is_not_sent(wake):
    port = _Port()
    requester = Requester(port, wake)
    try:
        requester.send(_req(1, 5.0))
        assert port.started.wait(5.0)
        short, long = _req(2, 0.2), _req(3, 5.0)
        requester.send(short)
        requester.send(long)
        while time.monotonic() < short.deadline:  # the core gives up on it meanwhile
            time.sleep(0.01)
        port.release.set()
        got = _replies(requester, wake, 2)
        assert sorted(got) == [1, 3] and [rid for rid, _ in port.sent] == [1, 3]
        left = long.deadline - time.monotonic()
        assert left <= port.sent[1][1] < 5.0  # what was left until its deadline
        assert requester.counters["requests_expired_unsent"] == 1
    finally:
        port.release.set()
        requester.close()


def test_a_cancelled_request_is_not_sent_and_the_next_one_is(wake):
    port = _Port()
    requester = Requester(port, wake)
    try:
        requester.send(_req(1, 5.0))
        assert port.started.wait(5.0)
        cancelled = _req(2, 5.0)
        requester.send(cancelled)
        requester.send(_req(3, 5.0))
        requester.cancel(cancelled)  # its job was cancelled: it must not reach the target
        port.release.set()
        assert sorted(_replies(requester, wake, 2)) == [1, 3]
        assert [rid for rid, _ in port.sent] == [1, 3]
        assert requester.counters["requests_cancelled_unsent"] == 1
    finally:
        port.release.set()
        requester.close()


def test_a_failing_send_is_an_error_reply_and_the_worker_goes_on(wake):
    port = _Port(fail={1: RuntimeError("boom"), 2: BusError("no answer from x"),
                       3: ProtocolError("cannot encode")})
    port.release.set()
    requester = Requester(port, wake)
    try:
        for rid in (1, 2, 3, 4):
            requester.send(_req(rid, 5.0, Target.GRIPPER))
        got = _replies(requester, wake, 4)
        assert not got[1].ok and not got[1].timed_out
        assert got[1].error == "internal error sending to the gripper: RuntimeError: boom"
        assert not got[2].ok and got[2].timed_out  # nobody answered
        assert not got[3].ok and not got[3].timed_out and "cannot encode" in got[3].error
        assert got[4].ok and got[4].data == {"id": 4}  # the worker survived all three
        assert requester.counters["request_send_errors"] == 1
    finally:
        requester.close()


def test_the_inbox_stamps_the_submitters_deadline_and_waits_for_the_refusal(wake):
    inbox = _OperatorInbox(wake)
    errors: list[Exception] = []

    def submit() -> None:
        try:
            inbox.submit(SupervisorRequest(op="mode", args={"mode": "IDLE"}), timeout=0.2,
                         grace=30.0)
        except Exception as e:  # noqa: BLE001 - what the queryable would answer
            errors.append(e)

    asked = time.monotonic()
    t = threading.Thread(target=submit)
    t.start()
    assert wake.wait(5.0)
    (req,) = inbox.take()
    assert req.timeout == 0.2 and asked + 0.2 <= req.deadline <= time.monotonic() + 0.2
    while time.monotonic() < req.deadline:  # the loop refuses it at its deadline
        time.sleep(0.01)
    inbox.answer(OperatorReply(req.id, error=SupervisorError("mode expired after 0.2 s")))
    t.join(5.0)
    assert [str(e) for e in errors] == ["mode expired after 0.2 s"]

"""The fake FRI controller's UDP link: a :class:`~drivers.fri.fake_robot.FakeRobot` on real
UDP, speaking FRI's wire protocol (:mod:`drivers.fri.protocol`), run from its own thread on
absolute deadlines (the second of the fake's three layers; :mod:`drivers.fri.fake_controller`
runs it as a process).
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import struct
import sys
import threading
import time
from typing import Any

from cdmp.bus import RequestQueue
from cdmp.errors import DriverError, ProtocolError
from cdmp.rate import Rate
from drivers.fri import fake_script, protocol
from drivers.fri.fake_robot import FakeRobot
from drivers.fri.session import Command
from drivers.fri.sunrise import FakeRobotConfig

__all__ = ["FakeController", "MIN_CYCLE_GAP", "MIN_ANSWER_WINDOW"]

log = logging.getLogger(__name__)

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
"""Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not name it)."""
MIN_CYCLE_GAP = 0.75
"""The least time between the starts of two cycles of the fake, as a fraction of the send
period. A cycle starts by taking the answers that came in: the deadline of the last message's
answer, so the client's answer window is the time from the message to the next cycle's start
(on the grid, a period less the cycle's work: about 4.3 of 5 ms). After the loop woke late,
or was stalled between its start and its message, the next grid point could follow the
message within microseconds, and the fake charged the client with a missed answer for its own
lateness: at three session faults of the FRI story test's cell under load, 49-71 of the 101
deadlines missed in the last 200 had given the client under 1 ms
(``scripts/measure/fri_teach_stall.py``)."""
MIN_ANSWER_WINDOW = 0.25
"""The least answer window, from the message to the next cycle's start, as a fraction of the
send period (with :data:`MIN_CYCLE_GAP`: a cycle stalled before its message went out)."""
_TIMESPEC = struct.Struct("@qq")  # struct timespec on Linux (64-bit): sec, nsec
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


def _received_at(ancillary: list) -> float:
    """The kernel's receive time of a datagram (``SO_TIMESTAMPNS``), else now [s, epoch]."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(
                data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + 1e-9 * nsec
    return time.time()


class FakeController:
    """Run a :class:`FakeRobot` on real UDP from its own thread, paced on absolute deadlines.

    It sends each monitoring message to ``client`` (the FRI client's address: the robot
    knows where its client runs, as the Sunrise FRI configuration does) from its own socket
    bound to ``bind``, and takes the answers arriving on that socket from the client's
    address only (others are counted in ``foreign`` and dropped). A datagram from the client
    that does not decode is counted and aborts commanding (:meth:`FakeRobot.bad_datagram`).

    Paced as a real controller's cycle in its own protocol time: a message every period on
    the grid, and no cycle less than :data:`MIN_CYCLE_GAP` of a period after the last one's
    start nor :data:`MIN_ANSWER_WINDOW` after its message (after the loop woke late, the slot
    is left empty and counted in ``held_back``; its robot clock pauses a period, as for any
    stall of the fake), so the answer deadline it judges never falls before the client could
    answer.

    KUKA's client SDK answers to the address the monitoring message came from when it is
    opened without a controller address (``connect(port, None)``); opened with one, it only
    takes messages sent from that address and the FRI port, which a controller on the same
    host as its client cannot bind: on one host, connect the client without an address.

    Args:
        config: the fake cell.
        client: ``(host, port)`` the client listens on.
        bind: ``(host, port)`` of the controller's socket (port 0: any free one).
        spin: last part of each wait spent polling the clock [s]: better timing for CPU
            (0 by default: the development machines here are shared).
    """

    def __init__(self, config: FakeRobotConfig | None = None, *,
                 client: tuple[str, int] = ("127.0.0.1", 30200),
                 bind: tuple[str, int] = ("127.0.0.1", 0), spin: float = 0.0) -> None:
        self.config = config or FakeRobotConfig()
        self._client = client
        self._bind = bind
        self._spin = min(spin, self.config.send_period / 2)
        self.robot: FakeRobot | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._requests = RequestQueue()
        self._rate: Rate | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._client_addr: tuple[str, int] | None = None
        self.foreign = 0  # datagrams from elsewhere than the client
        self.held_back = 0  # grid slots left empty after a late cycle (MIN_CYCLE_GAP)

    @property
    def address(self) -> tuple[str, int]:
        """The controller socket's address (where answers go)."""
        if self._sock is None:
            raise DriverError("the fake FRI controller is not started")
        return self._sock.getsockname()

    @property
    def error(self) -> BaseException | None:
        """Why the loop stopped, if it failed (``None`` while it runs or after a clean stop)."""
        return self._error

    def start(self) -> FakeController:
        self.robot = FakeRobot(self.config)
        try:
            self._client_addr = (socket.gethostbyname(self._client[0]), int(self._client[1]))
        except OSError as e:
            raise DriverError(f"cannot resolve the FRI client host {self._client[0]!r}: {e}",
                              value=self._client[0]) from None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(self._bind)
        self._sock.setblocking(False)
        # the kernel's receive time of each answer (the loop only drains once per period)
        if _SO_TIMESTAMPNS is not None:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self._thread = threading.Thread(target=self._run, name="fake-fri", daemon=True)
        self._thread.start()
        self._ready.wait(5.0)
        return self

    def __enter__(self) -> FakeController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._sock is not None:
            self._sock.close()
        if self.robot is not None:
            self.robot.sim.close()

    def script(self, op: str, args: dict[str, Any] | None = None, *,
               timeout: float = 2.0) -> dict[str, Any]:
        """Apply a scripted event in the loop, between two cycles (thread-safe)."""
        if self._thread is None or not self._thread.is_alive():
            raise DriverError("the fake FRI controller is not running", value=op)
        return self._requests.submit((op, args or {}), timeout=timeout)

    def timing(self) -> dict[str, float]:
        """Cycle timing of the loop so far (from its rate object) [us]."""
        st = self._rate.stats() if self._rate is not None else None
        if st is None:
            return {}
        return {"ticks": st.ticks, "overruns": st.overruns, "missed": st.missed,
                "period_us_mean": st.period_us_mean, "jitter_us_p50": st.jitter_us_p50,
                "jitter_us_p99": st.jitter_us_p99, "jitter_us_max": st.jitter_us_max,
                "held_back": self.held_back}

    def _apply(self, item: tuple[str, dict]) -> dict:
        op, args = item
        out = self.robot.script(op, args)
        if op == "info":
            out["timing"] = self.timing()
            out["foreign"] = self.foreign
        return out

    def _drain(self) -> list[tuple[Command, float]]:
        out = []
        sock, client = self._sock, self._client_addr
        while True:
            try:
                data, anc, _flags, addr = sock.recvmsg(protocol.MAX_DATAGRAM + 1, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # ICMP errors from a client that went away
                return out
            if fake_script.is_request(data, addr):
                self._script_datagram(data, addr)
                continue
            if addr != client:
                self.foreign += 1
                continue
            try:
                cmd, _wrench = protocol.decode_command(data)
            except ProtocolError as e:
                self.robot.bad_datagram(str(e))
                continue
            out.append((cmd, _received_at(anc)))

    def _script_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        ident = 0
        try:
            ident, op, args = fake_script.decode_request(data)
            reply = fake_script.encode_reply(ident, self._apply((op, args)))
        except Exception as e:  # every request gets an answer, naming what was allowed
            allowed = getattr(e, "allowed", None)
            reply = fake_script.encode_reply(ident, error=f"{e}" + (
                f" (allowed: {allowed})" if allowed is not None else ""))
        with contextlib.suppress(OSError):
            self._sock.sendto(reply, addr)

    def _run(self) -> None:
        robot, sock = self.robot, self._sock
        period = self.config.send_period
        self._rate = rate = Rate(1.0 / period, spin=self._spin)
        self._ready.set()
        sent = -math.inf  # when the last message went out [s, monotonic]
        try:
            while not self._stop.is_set():
                started = time.monotonic()
                answers = self._drain()  # the deadline of the last message's answer
                self._requests.drain(self._apply)
                msg = robot.cycle(answers)
                if msg is not None:
                    data = protocol.encode_monitoring(msg, reflected_seq=robot.client_seq)
                    robot.note_sent(msg.seq, time.time())  # before: the answer may beat it
                    sent = time.monotonic()
                    with contextlib.suppress(OSError):
                        sock.sendto(data, self._client)
                rate.sleep()
                # this cycle started or sent late (a stall of this machine): the next grid
                # point may come moments after its message, before the client could answer
                # it; a real controller's next cycle is a period away. Leave that slot empty
                # (the robot clock pauses a period, as for any stall of the fake)
                while not self._stop.is_set() and (
                        time.monotonic() - started < MIN_CYCLE_GAP * period
                        or time.monotonic() - sent < MIN_ANSWER_WINDOW * period):
                    self.held_back += 1
                    rate.sleep()
        except BaseException as e:  # keep the reason for the owner, then stop sending
            self._error = e
            log.exception("fake FRI controller loop failed")



"""Bus helpers: Zenoh sessions, publishers, latest-value subscriptions, queryables, liveliness.

The rules (see ``shared/reference/zenoh.md`` for the measurements behind them):

- Sessions come from a JSON5 profile under ``cdmp/profiles/``; in the local profile each
  long-running process listens on ``base + ROLE_PORT_OFFSET[role]`` on loopback and connects to
  the others, multicast scouting off. The base port is the ``port`` argument, else
  ``CDMP_BUS_PORT``, else 7447.
- Subscription callbacks only store the latest payload; hot loops read it on their own clock
  (:class:`Latest`). No Zenoh call and no decoding happens inside a callback.
- Queryables are served from one thread each, never from the Zenoh callback thread
  (:class:`Service`); what mutates a hot loop's state is handed to that loop
  (:class:`RequestQueue`).
- Every session is closed in a ``finally``; SIGINT and SIGTERM set a stop event.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from cdmp.errors import BusError, CdmpError, ProtocolError
from cdmp.latest import Latest, Polled
from cdmp.protocol import Keys, Reply, decode, encode

__all__ = [
    "ROLE_PORT_OFFSET",
    "DEFAULT_PORT",
    "PROFILES",
    "profile_path",
    "make_config",
    "Bus",
    "Latest",
    "Polled",
    "Service",
    "RequestQueue",
    "free_base_port",
]

log = logging.getLogger(__name__)

DISCOVERY_S = 2.0
"""How long a new session may not yet know the others' queryables [s]: a request that no
queryable answers is asked again within this time after :meth:`Bus.open` (measured: about 1
command in 40 from a fresh ``cdmp pause`` went out before the supervisor's declaration had
arrived, at load 20 on 2 cores). Later, no answer means nobody serves the key."""
_RETRY_S = 0.05  # pause before asking again [s]
_DEFAULT_TIMEOUT = 10.0  # Zenoh's own default for a get [s]

DEFAULT_PORT = 7447
ROLE_PORT_OFFSET = {"driver": 0, "generator": 1, "supervisor": 2, "library": 3, "router": 4}
"""Listening port of each long-running role, relative to the base port."""
PROFILES = Path(__file__).resolve().parent / "profiles"
"""The packaged Zenoh profiles (package data: they ship in the wheel)."""


def profile_path(profile: str = "local") -> Path:
    """Path of a Zenoh profile (``local``, ``router-client``...) in :data:`PROFILES`."""
    path = PROFILES / f"{profile}.json5"
    if not path.is_file():
        have = sorted(p.stem for p in PROFILES.glob("*.json5"))
        raise BusError(f"no Zenoh profile {profile!r} in {PROFILES}", value=profile,
                       allowed=have)
    return path


def base_port(port: int | None = None) -> int:
    """The base port of the local profile: ``port`` if given, else ``CDMP_BUS_PORT``, else
    :data:`DEFAULT_PORT`.

    Raises:
        BusError: not a whole number in [1024, 65527] (the role ports sit above it).
    """
    if port is None:
        raw = os.environ.get("CDMP_BUS_PORT", str(DEFAULT_PORT))
        try:
            port = int(raw)
        except ValueError:
            raise BusError(f"CDMP_BUS_PORT={raw!r} is not a port number", value=raw) from None
        source = "CDMP_BUS_PORT"
    else:
        source = "port"
        if isinstance(port, bool) or not isinstance(port, int):
            raise BusError(f"port={port!r} is not a port number", value=port,
                           allowed=(1024, 65535 - 8))
    if not 1024 <= port <= 65535 - 8:
        raise BusError(f"{source}={port} out of range [1024, 65527]", value=port,
                       allowed=(1024, 65535 - 8))
    return port


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


_GIVEN: set[int] = set()  # base ports this process handed out (free_base_port)
_GIVEN_LOCK = threading.Lock()


def free_base_port() -> int:
    """A base port whose role ports are all free on loopback (tests, benchmarks), never one
    this process handed out before: two cells launched at once from one process (threads)
    each get their own range, although neither listens yet when the other asks."""
    span = max(ROLE_PORT_OFFSET.values()) + 1
    with _GIVEN_LOCK:
        for _ in range(200):
            # below the kernel's ephemeral range (32768-60999): a port an outgoing connection
            # holds cannot be listened on, and a restarted process must get its own port back
            base = random.randrange(20000, 32760, 8)
            if base not in _GIVEN and all(_port_free(base + i) for i in range(span)):
                _GIVEN.add(base)
                return base
    raise BusError("no free port range on loopback")


def make_config(role: str | None, *, config: str | Path | None = None,
                port: int | None = None) -> zenoh.Config:
    """A Zenoh config for one process.

    Args:
        role: ``driver``, ``generator``, ``supervisor``, ``library`` (these listen on their
            own port) or ``None`` for tools and tests (connect only).
        config: a JSON5 file to use instead of the local profile (``CDMP_ZENOH_CONFIG`` too).
            A file that sets its own endpoints (router, TLS profiles) is used as it is.
        port: base port of the local profile (role ports are ``port + ROLE_PORT_OFFSET``);
            ``None``: ``CDMP_BUS_PORT``, else :data:`DEFAULT_PORT`. Unused by a file that
            sets its own endpoints.

    Raises:
        BusError: the file cannot be loaded, the role is unknown or the port out of range.
    """
    path = config or os.environ.get("CDMP_ZENOH_CONFIG") or profile_path("local")
    try:
        cfg = zenoh.Config.from_file(str(path))
    except Exception as e:
        raise BusError(f"cannot load Zenoh config {str(path)!r}: {e}", value=str(path)) from None
    if _empty(cfg, "listen/endpoints") and _empty(cfg, "connect/endpoints"):
        # the local profile leaves endpoints empty: fill them in for this role
        port = base_port(port)
        all_eps = [f"tcp/127.0.0.1:{port + off}" for r, off in ROLE_PORT_OFFSET.items()
                   if r != "router"]
        if role is not None and role not in ROLE_PORT_OFFSET:
            raise BusError(f"unknown role {role!r}", value=role, allowed=sorted(ROLE_PORT_OFFSET))
        mine = f"tcp/127.0.0.1:{port + ROLE_PORT_OFFSET[role]}" if role else None
        cfg.insert_json5("listen/endpoints", json.dumps([mine] if mine else []))
        cfg.insert_json5("connect/endpoints", json.dumps([e for e in all_eps if e != mine]))
    return cfg


def _empty(cfg: zenoh.Config, key: str) -> bool:
    try:
        value = json.loads(cfg.get_json(key))
    except Exception:
        return False
    return value in ([], {}, None) or (isinstance(value, dict) and not any(value.values()))


class RequestQueue:
    """Hands requests from a service thread to a hot loop and their results back.

    The service thread calls :meth:`submit` (blocks until the loop answered, or timeout);
    the loop calls :meth:`drain` once a tick with a handler.
    """

    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()

    def submit(self, request: Any, timeout: float = 2.0) -> Any:
        done = threading.Event()
        box: list[Any] = []
        self._q.put((request, done, box))
        if not done.wait(timeout):
            raise BusError(f"the loop did not answer within {timeout} s", value=request)
        result = box[0]
        if isinstance(result, BaseException):
            raise result
        return result

    def drain(self, handler: Callable[[Any], Any], limit: int = 4) -> int:
        if self._q.empty():  # the usual tick: no exception raised and caught
            return 0
        n = 0
        while n < limit:
            try:
                request, done, box = self._q.get_nowait()
            except queue.Empty:
                break
            try:
                box.append(handler(request))
            except Exception as e:  # the error goes back to the requester
                box.append(e)
            done.set()
            n += 1
        return n


class Service:
    """A queryable served from its own thread (never from the Zenoh callback thread).

    The handler gets the decoded request and returns the ``data`` dict of a successful
    :class:`~cdmp.protocol.Reply`; a :class:`CdmpError` becomes a failed Reply with its
    message; anything else is logged and answered as an internal error. Bad requests are
    counted in ``counters``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_type: type,
        handler: Callable[[Any], dict | None],
        counters: dict[str, int],
        *,
        name: str | None = None,
    ) -> None:
        self.key = key
        self._type = request_type
        self._handler = handler
        self._counters = counters
        self._queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(64))
        self._thread = threading.Thread(target=self._serve, name=name or f"svc:{key}",
                                        daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                query = self._queryable.recv()
            except Exception:  # channel closed: the session is going away
                return
            try:
                self._answer(query)
            except Exception:  # never let one query kill the service
                log.exception("serving %s failed", self.key)
            finally:
                query.drop()  # finalises the query: the requester stops waiting now
                del query

    def _answer(self, query: zenoh.Query) -> None:
        payload = query.payload
        try:
            if payload is None:
                raise ProtocolError(f"request to {self.key} has no payload")
            request = decode(payload, self._type)
        except ProtocolError as e:
            _bump(self._counters, "bad_requests")
            query.reply(query.key_expr, encode(Reply(ok=False, error=_error_text(str(e)),
                                                     stamp=time.time())))
            return
        try:
            data = self._handler(request)
            reply = Reply(ok=True, stamp=time.time(), data=data)
        except CdmpError as e:
            _bump(self._counters, "refused_requests")
            reply = Reply(ok=False, error=_error_text(str(e)), stamp=time.time())
        except Exception as e:
            log.exception("handler for %s failed", self.key)
            _bump(self._counters, "internal_errors")
            reply = Reply(ok=False, error=_error_text(f"internal error: {type(e).__name__}: {e}"),
                          stamp=time.time())
        try:
            body = encode(reply)
        except ProtocolError as e:  # the handler returned data that cannot go on the bus
            body = encode(Reply(ok=False, error=f"reply not encodable: {e}", stamp=time.time()))
        query.reply(query.key_expr, body)

    def close(self) -> None:
        """Undeclare; the serving thread ends when the session closes (see Bus.close)."""
        with contextlib.suppress(Exception):
            self._queryable.undeclare()

    def join(self, timeout: float) -> None:
        self._thread.join(timeout=max(timeout, 0.0))


_COUNTERS_LOCK = threading.Lock()


def _bump(counters: dict[str, int], key: str) -> None:
    """Count one request. The services of a process share one dict from their own threads,
    so the read-modify-write is locked (unlocked, concurrent bumps were lost)."""
    with _COUNTERS_LOCK:
        counters[key] = counters.get(key, 0) + 1


def _error_text(text: str, limit: int = 2000) -> str:
    """An error message short enough for a Reply (a bad request quoting a huge value must
    still get its answer, not a timeout)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} chars)"


@dataclass
class _Pub:
    publisher: Any
    key: str
    sent: int = 0


class Bus:
    """One process's Zenoh session with the project's publishing and subscribing rules.

    Use as a context manager; ``close()`` undeclares everything and closes the session.

    Args:
        role: the process role (see :data:`ROLE_PORT_OFFSET`), or ``None`` for a tool.
        ns: robot namespace.
        config: optional Zenoh JSON5 file (overrides the local profile).
        port: base port of the local profile; ``None``: ``CDMP_BUS_PORT`` or the default
            (see :func:`make_config`).
        ingress_hz: ``{key expression: rate [Hz]}``: Zenoh's ingress downsampling, so a
            watcher of a fast topic gets at most that rate of it (the rest is dropped in
            Zenoh before any callback; a viewer of the 1 kHz state). Replaces the config's
            own ``downsampling``.

    Raises:
        BusError: an ingress rate that is not a positive number.
    """

    def __init__(self, role: str | None, *, ns: str = "iiwa", config: str | Path | None = None,
                 port: int | None = None, ingress_hz: dict[str, float] | None = None):
        self.role = role
        self.keys = Keys(ns)
        self._config = config
        self._port = port
        self._ingress = dict(ingress_hz or {})
        for key, hz in self._ingress.items():
            if not (isinstance(hz, int | float) and 0 < hz < 1e6):
                raise BusError(f"ingress rate of {key!r} must be a positive number of Hz, "
                               f"got {hz!r}", value=hz)
        self.session: zenoh.Session | None = None
        self._closers: list[Callable[[], None]] = []
        self._services: list[Service] = []
        self._opened = 0.0
        self._owner: Bus | None = None  # the bus whose session this one shares
        self._shared = False  # another role's bus shares this one's session

    def share(self, role: str) -> Bus:
        """Another role's bus on this open bus's session (one process running two roles:
        :mod:`cdmp.apps.pair`). Whatever is put on one is delivered to the other's
        subscribers inside the ``put``, with no network and no thread in between. Closing the
        shared bus undeclares what it declared and leaves the session open; this bus closes
        the session.

        Raises:
            BusError: this bus is not open, or ``role`` is unknown.
        """
        if role not in ROLE_PORT_OFFSET:
            raise BusError(f"unknown role {role!r}", value=role, allowed=sorted(ROLE_PORT_OFFSET))
        other = Bus(role, ns=self.keys.ns)
        other.session = self._s()
        other._opened = self._opened
        other._owner = self
        self._shared = True
        return other

    def open(self) -> Bus:
        cfg = make_config(self.role, config=self._config, port=self._port)
        if self._ingress:
            cfg.insert_json5("downsampling", json.dumps([{
                "flows": ["ingress"], "messages": ["put"],
                "rules": [{"key_expr": k, "freq": float(hz)} for k, hz in self._ingress.items()],
            }]))
        try:
            self.session = zenoh.open(cfg)
        except Exception as e:
            raise BusError(f"cannot open Zenoh session: {e}") from None
        self._opened = time.monotonic()
        return self

    def __enter__(self) -> Bus:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for closer in reversed(self._closers):
            with contextlib.suppress(Exception):
                closer()
        self._closers.clear()
        if self.session is not None and self._owner is None:
            with contextlib.suppress(Exception):
                self.session.close()
        self.session = None
        deadline = time.monotonic() + 1.0  # one shared bound for every serving thread
        for svc in self._services:
            svc.join(deadline - time.monotonic())
        self._services.clear()

    def _s(self) -> zenoh.Session:
        if self.session is None:
            raise BusError("bus is not open")
        return self.session

    # publishing
    def control_publisher(self, key: str, *, block: bool = False):
        """Low-latency publisher for the control path: express, real-time priority.

        Congestion control is DROP: a hot loop must never block on a stalled peer (a frozen
        subscriber would otherwise stop the driver's cycle until the link lease expires).
        Losses are counted by the receiver through ``seq``. ``block``: BLOCK instead, for a
        lockstep loop, whose clock is robot time: a watcher that falls behind (a recording of
        every state, at several times real time) slows the loop instead of missing samples.
        """
        pub = self._s().declare_publisher(
            key,
            express=True,
            priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.BLOCK if block
            else zenoh.CongestionControl.DROP,
        )
        self._closers.append(pub.undeclare)
        return pub

    def telemetry_publisher(self, key: str, *, block: bool = False):
        """Publisher that may drop under congestion, at data priority (``block``: that
        blocks instead, as :meth:`control_publisher`'s)."""
        pub = self._s().declare_publisher(
            key,
            express=False,
            priority=zenoh.Priority.DATA_LOW,
            congestion_control=zenoh.CongestionControl.BLOCK if block
            else zenoh.CongestionControl.DROP,
        )
        self._closers.append(pub.undeclare)
        return pub

    def event_publisher(self, key: str, *, hot_loop: bool = False):
        """Publisher for events and status, at interactive priority.

        Off the hot loops it blocks under congestion (nothing is lost); from a hot loop
        (``hot_loop=True``) it drops instead, so a congested peer never stalls the loop.
        """
        pub = self._s().declare_publisher(
            key,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.DROP if hot_loop
            else zenoh.CongestionControl.BLOCK,
        )
        self._closers.append(pub.undeclare)
        return pub

    # subscribing
    def latest(self, key: str) -> Latest | Polled:
        """Subscribe to ``key`` keeping only the newest payload (on a bus that shares its
        session with another role's, :meth:`share`, a :class:`Polled` one)."""
        if self._owner is not None or self._shared:
            sub = self._s().declare_subscriber(key, zenoh.handlers.RingChannel(Polled.RING))
            self._closers.append(sub.undeclare)
            return Polled(sub)
        latest = Latest()
        sub = self._s().declare_subscriber(key, latest._on_sample)
        latest._sub = sub
        self._closers.append(sub.undeclare)
        return latest

    def subscribe(self, key: str, callback: Callable[[zenoh.Sample], None]):
        """Plain callback subscription; the callback must only store or enqueue."""
        sub = self._s().declare_subscriber(key, callback)
        self._closers.append(sub.undeclare)
        return sub

    def unsubscribe(self, sub) -> None:
        """Undeclare a :meth:`subscribe` subscription before the bus closes."""
        with contextlib.suppress(ValueError):
            self._closers.remove(sub.undeclare)
        sub.undeclare()

    # queryables and queries
    def serve(self, key: str, request_type: type, handler, counters: dict[str, int]) -> Service:
        svc = Service(self._s(), key, request_type, handler, counters)
        self._closers.append(svc.close)
        self._services.append(svc)
        return svc

    def serve_fixed(self, key: str, payload: bytes):
        """Answer every ``get`` on ``key`` (any payload or none) with ``payload``, for as
        long as the bus is open: a static announcement a raw Zenoh client reads with one
        ``get``. Replied from the Zenoh callback (a constant: nothing is decoded or run)."""
        body = bytes(payload)

        def answer(query: zenoh.Query) -> None:
            with contextlib.suppress(Exception):  # the requester went away
                query.reply(key, body)

        q = self._s().declare_queryable(key, answer)
        self._closers.append(q.undeclare)
        return q

    def request(self, key: str, message: Any, *, timeout: float | None = 3.0) -> Reply:
        """Send a request to a queryable and return its decoded Reply.

        Raises:
            BusError: nobody answers ``key`` within ``timeout`` or the reply is unreadable.
        """
        payload = encode(message)
        timeout = _DEFAULT_TIMEOUT if timeout is None else timeout
        start = time.monotonic()
        deadline = start + timeout
        while True:
            left = deadline - time.monotonic()
            for r in self._s().get(key, payload=payload, timeout=max(left, 1e-3)):
                if r.ok is not None:
                    try:
                        return decode(r.ok.payload, Reply)
                    except ProtocolError as e:
                        raise BusError(f"unreadable reply from {key}: {e}") from None
                err = r.err.payload.to_string() if r.err is not None else "?"
                raise BusError(f"{key} answered with an error: {err}", value=err)
            now = time.monotonic()
            # no reply at all: in a session's first DISCOVERY_S no queryable may have been
            # declared to it yet; ask again. Later, nobody serves the key.
            if now + _RETRY_S > deadline or now - self._opened > DISCOVERY_S:
                waited = "at once" if now - start < 0.5 * timeout else f"within {timeout} s"
                raise BusError(f"no answer from {key} {waited} (is the process running?)",
                               value=key)
            time.sleep(_RETRY_S)

    # liveliness
    def declare_alive(self, process: str):
        """Declare this process's liveliness token ``<ns>/alive/<process>``."""
        token = self._s().liveliness().declare_token(self.keys.alive(process))
        self._closers.append(token.undeclare)
        return token

    def alive_processes(self, timeout: float = 1.0) -> set[str]:
        """Names of the processes whose liveliness token is present now."""
        names = set()
        for r in self._s().liveliness().get(self.keys.alive_all, timeout=timeout):
            if r.ok is not None:
                names.add(self.keys.process_of_alive_key(str(r.ok.key_expr)))
        return names

    def watch_alive(self, callback: Callable[[str, bool], None]):
        """Call ``callback(process, alive)`` on every token change (history included)."""

        def on_sample(sample: zenoh.Sample) -> None:
            name = self.keys.process_of_alive_key(str(sample.key_expr))
            callback(name, sample.kind == zenoh.SampleKind.PUT)

        sub = self._s().liveliness().declare_subscriber(
            self.keys.alive_all, on_sample, history=True
        )
        self._closers.append(sub.undeclare)
        return sub


@contextlib.contextmanager
def running(role: str | None, *, ns: str = "iiwa", config=None,
            port: int | None = None) -> Iterator[Bus]:
    """``with running("driver") as bus:`` — a Bus that is closed on every way out."""
    bus = Bus(role, ns=ns, config=config, port=port)
    try:
        bus.open()
        yield bus
    finally:
        bus.close()

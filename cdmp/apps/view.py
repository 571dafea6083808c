"""``cdmp view``: a live 3D view of the robot in Foxglove, fed only from the bus.

Serves Foxglove's WebSocket protocol (``foxglove-sdk``'s server) with the channels of
:mod:`cdmp.record.scene`: the URDF (``/robot_description``), every link's transform (``/tf``,
``foxglove.FrameTransforms``), the measured and commanded TCP poses, the TCP wrench as an arrow,
the sim's obstacles, the running primitive's planned TCP path and goal (``/plan``), plots of
the joints, the phase and its rate factor and the contact force, and the supervisor's mode,
task step and events as a log (``/log``). It subscribes to the bus only (the driver's state,
the generator's telemetry and plans, the supervisor's status, every event), so it works the
same for the sim and the FRI driver and from another host.

The view never receives the 1 kHz streams: it subscribes to the decimated copies the driver
and the generator put for watchers (``<ns>/driver/state/slow``,
``<ns>/telemetry/generator/slow``, :data:`~cdmp.protocol.SLOW_HZ` = 50 Hz), each subscription
keeps only the newest (a Zenoh ring of one: no Python runs per sample), and the view's own
fixed-rate loop (``--rate``, default 30 Hz) decodes it, computes the forward kinematics and
sends one set of channels per tick. Each transform is
stamped with the DriverState's ``stamp``, so a client pairs it with the state it came from.
The 3D channels of a state (``/tf``, the TCP poses, the wrench arrow) are protobuf in
Foxglove's schemas (:mod:`cdmp.apps.view_native`: each written by one ``struct.pack`` of
plain floats; the wrench arrow's deletion is the SDK's message); the plots, the plan, the
obstacles and the log are JSON, as in recordings. A tick runs every 33 ms on a machine with
other processes, so it finds the CPU caches cold, where a numpy, Pinocchio or SDK-object
call costs 10-30x its tight-loop time (``scripts/measure/view_cold.py``): the moving arm's
tick is plain Python floats (forward kinematics of the links and of the commanded TCP by
:meth:`~cdmp.robot.frames.LinkFrames.rows`, the held check) but for the state's decoding.
Every link's transform goes out every tick (``--rate``, 30 Hz), the arm moving or held: a
client that judges the stream's rate sees 30 Hz whatever the robot does. ``--held-rate HZ``
below the view's rate sends a held arm's channels (``/tf``, the TCP poses) less often: they
go out when ``q`` or ``q_cmd`` moved by more than :data:`HELD_Q_RAD` or the gripper moved, a
client subscribed, or at least ``HZ`` times a second (every ``floor(rate / HZ)`` ticks); the
wrench arrow (a noisy measurement: 0.2-0.5 N
from one state to the next in the sim) and the plots go out every tick.
The newest plan (``<ns>/generator/plan``) is drawn when it comes, sent again to a client that
subscribes later, and deleted when the generator's telemetry says the motion ended.
The obstacles are asked of the sim (``<ns>/sim/obstacle`` ``list``) once a second from a side
thread; with the FRI driver nobody answers and the view asks every 10 s.

``--replay FILE.mcap`` serves a recording (``cdmp telemetry --record``: its 3D channels too)
instead, every channel as recorded, paced by its log times (``--speed`` times real time). Its
clock starts once a client has subscribed (``--no-wait``: at once), so the client that opens
the connection a while after the server started still gets the recording from its beginning
(the robot description first); the server closes a second after the recording's end. A
recording cut short (the recorder killed: no summary) is served up to where it ends.

Open Foxglove, connect to ``ws://HOST:PORT`` and import ``deploy/foxglove/cdmp.layout.json``
(3D panel with the URDF, plots, log). The URDF is also served as the asset
``package://cdmp/iiwa14.urdf`` (the 3D panel's URDF layer, source URL). Clients can only read:
the server offers no publishing, parameters or services.

Examples::

    cdmp view                                    # ws://0.0.0.0:8765, 30 Hz
    cdmp view --host 127.0.0.1 --port 9000 --rate 60
    cdmp view --replay run.mcap --speed 0.5
    cdmp view --layout > cdmp.layout.json        # the layout, as in deploy/foxglove/

Exit status: 0; 1 on a bad option or a file that is not a recording.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import signal
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Any

import foxglove  # optional: the ``view`` extra (``cdmp`` says so when it is missing)
import msgspec
import zenoh
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from cdmp.apps.view_layout import layout
from cdmp.apps.view_native import NATIVE_TOPICS, NativeSpelling, native_channel
from cdmp.bus import Bus
from cdmp.errors import BusError, CdmpError, ConfigError, ProtocolError
from cdmp.protocol import (
    DriverState,
    Event,
    GeneratorPlan,
    GeneratorTelemetry,
    Keys,
    SimRequest,
    SupervisorStatus,
    decode,
)
from cdmp.rate import Rate
from cdmp.record.scene import ARM_TOPICS, SCHEMAS, TOPICS, Scene, stamp_ns
from cdmp.rt import install_stop_signals, lower_priority

__all__ = ["URDF_URI", "HELD_Q_RAD", "HELD_RESEND_S", "Viewer", "replay", "main"]

log = logging.getLogger(__name__)

URDF_URI = "package://cdmp/iiwa14.urdf"
"""The asset URI the URDF is served at (Foxglove's URDF layer, source URL)."""
_OBSTACLE_POLL_S = 1.0  # ask the sim for its obstacles this often [s]
_OBSTACLE_BACKOFF_S = 10.0  # ... and this often while nobody answers (no sim) [s]
_MAX_EVENTS = 256  # events kept between two ticks (more are counted as dropped)
_STATE_TOPICS = (TOPICS.tf, TOPICS.tcp_measured, TOPICS.tcp_commanded, TOPICS.wrench,
                 TOPICS.joints, TOPICS.contact)  # what Scene.state() makes
HELD_Q_RAD = 1e-5
"""A state whose ``q`` and ``q_cmd`` are within this of the last drawn one's [rad] (8 um
at the TCP of the stretched arm), with the same gripper opening (1e-4), leaves the arm on
screen as it is."""
HELD_RESEND_S = 1.0
"""... but a held arm's channels are sent again this often [s of the view's ticks] with
``--held-rate 1`` (the default held rate is the view's own: every tick)."""
_HELD_GRIPPER = 1e-4  # [0..1]


_PLOTS = frozenset({TOPICS.joints, TOPICS.contact, TOPICS.generator})  # numbers, every tick
_PLOT_JSON = msgspec.json.Encoder()  # 1 us for /joints, against 19 us for json.dumps


def _dumps(topic: str, body: dict) -> bytes:
    """The JSON of a message. Raises ValueError for a NaN or an infinity: ``json``'s check,
    and for the plots (encoded by msgspec, which writes them as ``null``; a plot holds
    numbers and no text, so a ``null`` is one of them)."""
    if topic in _PLOTS:
        data = _PLOT_JSON.encode(body)
        if b"null" in data:
            raise ValueError(f"{topic}: a non-finite number")
        return data
    return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()


class _Listener:
    """Marks the channels a client just subscribed to (called on the server's thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._new: set[str] = set()
        self.subscriptions = 0
        self._last = 0.0  # monotonic time of the newest subscription [s]

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._new.add(channel.topic)
            self.subscriptions += 1
            self._last = time.monotonic()

    def subscribed(self) -> tuple[int, float]:
        """The subscriptions now, and the monotonic time [s] of the newest one."""
        with self._lock:
            return self.subscriptions, self._last

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.subscriptions = max(0, self.subscriptions - 1)

    def take(self) -> set[str]:
        with self._lock:
            new, self._new = self._new, set()
        return new


class _Ring:
    """The newest sample of a key, kept by Zenoh in a ring of one: no Python runs when a
    sample arrives (a callback subscription runs one per sample, 100 a second here, on
    Zenoh's threads and under the GIL); the loop takes it on its own clock."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self._payload: bytes | None = None

    def poll(self) -> bool:
        """Move a newer sample out of the ring, if one came; whether one is waiting."""
        sample = self._sub.try_recv()
        if sample is not None:
            self._payload = sample.payload.to_bytes()
        return self._payload is not None

    def take(self) -> bytes | None:
        """The newest payload not taken yet (None if none came since)."""
        self.poll()
        payload, self._payload = self._payload, None
        return payload

    def close(self) -> None:
        self._sub.undeclare()


class _Held:
    """Tells whether a state would move the arm on screen: its arm, commanded arm or gripper
    moved past the ``HELD_*`` bounds since the last drawn state, or ``resend_ticks`` ticks
    passed since (counted by the caller's ``tick``)."""

    def __init__(self, resend_ticks: int) -> None:
        self.resend_ticks = resend_ticks
        self._last: tuple[list[float], list[float], float] | None = None  # q, q_cmd, gripper
        self._tick = 0

    def moved(self, q: list[float], q_cmd: list[float], gripper: float, tick: int) -> bool:
        """Whether to draw this state (``q``, ``q_cmd`` [rad] as lists: plain Python floats,
        no numpy call on a cold tick); if so it becomes the last drawn one."""
        last = self._last
        if (last is not None and tick - self._tick < self.resend_ticks
                and abs(gripper - last[2]) <= _HELD_GRIPPER
                and all(abs(a - b) <= HELD_Q_RAD for a, b in zip(q, last[0], strict=True))
                and all(abs(a - b) <= HELD_Q_RAD for a, b in zip(q_cmd, last[1], strict=True))):
            return False
        self._last = (q, q_cmd, gripper)
        self._tick = tick
        return True

    def forget(self) -> None:
        """Draw the next state whatever it is (a client just subscribed)."""
        self._last = None


class Viewer:
    """The live view: a Foxglove WebSocket server fed from one robot's bus.

    Use as a context manager (or :meth:`open` / :meth:`close`), then :meth:`run` until a
    stop event is set. :attr:`counters` says what it did.

    Args:
        ns: robot namespace.
        host: address to serve on (``0.0.0.0``: every interface).
        port: TCP port (0: any free port; :attr:`port` tells which).
        rate_hz: the view's update rate [Hz] (1 .. 240).
        held_rate_hz: how often a held arm's channels are sent again [Hz] (0 < .. <= rate_hz;
            ``None``: ``rate_hz``, every tick).
        zenoh_config: optional Zenoh JSON5 file.
        bus_port: base port of the local bus profile (default ``CDMP_BUS_PORT``).

    Raises:
        ConfigError: a rate or port out of range.
    """

    def __init__(self, *, ns: str = "iiwa", host: str = "0.0.0.0", port: int = 8765,
                 rate_hz: float = 30.0, held_rate_hz: float | None = None,
                 zenoh_config: str | None = None, bus_port: int | None = None) -> None:
        if not (isinstance(rate_hz, int | float) and 1.0 <= rate_hz <= 240.0):
            raise ConfigError(f"--rate {rate_hz!r} Hz out of range [1, 240]", value=rate_hz,
                              allowed=(1, 240))
        held_rate_hz = rate_hz if held_rate_hz is None else held_rate_hz
        if not (isinstance(held_rate_hz, int | float) and 0.0 < held_rate_hz <= rate_hz):
            raise ConfigError(f"--held-rate {held_rate_hz!r} Hz out of range (0, --rate = "
                              f"{rate_hz:g}]", value=held_rate_hz, allowed=(0, rate_hz))
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ConfigError(f"--port {port!r} out of range [0, 65535]", value=port,
                              allowed=(0, 65535))
        self.keys = Keys(ns)
        self.host, self.rate_hz = host, float(rate_hz)
        self._port = port
        self._bus = Bus(None, ns=ns, config=zenoh_config, port=bus_port)
        self._listener = _Listener()
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}  # topic -> foxglove.Channel or a typed channel
        self.held_rate_hz = float(held_rate_hz)
        # whole ticks, never fewer resends than asked (20 Hz at 30: every tick)
        self._held = _Held(max(1, math.floor(self.rate_hz / self.held_rate_hz + 1e-9)))
        self._scene: Scene | None = None
        self._urdf = b""
        self._events: collections.deque[bytes] = collections.deque()
        self._obstacles: tuple[int, dict, float] = (0, {}, 0.0)  # version, obstacles, stamp
        self._obstacles_sent = 0
        self._plan_shown: tuple[dict, int] | None = None  # the plan on screen, its log time
        self._obstacle_lock = threading.Lock()
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._rings: list[_Ring] = []
        self.counters: dict[str, int] = collections.Counter()

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Viewer:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def port(self) -> int:
        """The port the server listens on (after :meth:`open`)."""
        return self._server.port if self._server is not None else self._port

    def open(self) -> Viewer:
        """Build the model, start the server and subscribe to the bus.

        Raises:
            BusError: the Zenoh session did not open.
            ConfigError: the port is taken.
        """
        self._scene = Scene(spelling=NativeSpelling())
        self._urdf = self._scene.frames.urdf.encode()
        self._context = context = foxglove.Context()  # kept: dropped, it closes the channels
        for topic, (name, schema) in SCHEMAS.items():
            self._channels[topic] = native_channel(topic, context) if topic in NATIVE_TOPICS \
                else foxglove.Channel(topic, schema=foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
                    message_encoding="json", context=context)
        try:
            self._server = foxglove.start_server(
                name=f"cdmp view {self.keys.ns}", host=self.host, port=self._port,
                server_listener=self._listener, asset_handler=self._asset, context=context)
        except RuntimeError as e:  # the SDK's error for an address in use or not ours
            raise ConfigError(f"cannot serve on {self.host}:{self._port}: {e}",
                              value=f"{self.host}:{self._port}") from None
        try:
            self._bus.open()
            session = self._bus.session
            self._state, self._generator, self._plan, self._supervisor = self._rings = [
                _Ring(session, key) for key in (
                    self.keys.driver_state_slow, self.keys.telemetry_slow("generator"),
                    self.keys.generator_plan, self.keys.supervisor_status)]
            self._bus.subscribe(self.keys.events, self._on_event)  # every one, and rare
        except BaseException:
            self.close()
            raise
        self._poller = threading.Thread(target=self._poll_obstacles, name="cdmp-view-obstacles",
                                        daemon=True)
        self._poller.start()
        return self

    def close(self) -> None:
        """Stop the obstacle poller, close the bus and stop the server (idempotent)."""
        self._stop.set()
        if self._poller is not None:
            self._poller.join(2.0)
            self._poller = None
        for ring in self._rings:
            ring.close()
        self._rings = []
        self._bus.close()
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ------------------------------------------------------------------ callbacks
    def _asset(self, uri: str) -> bytes | None:
        return self._urdf if uri == URDF_URI else None

    def _on_event(self, sample) -> None:
        # Zenoh callback thread: store and return.
        if len(self._events) >= _MAX_EVENTS:
            self.counters["events_dropped"] += 1
            return
        self._events.append(sample.payload.to_bytes())

    def _poll_obstacles(self) -> None:
        request = SimRequest(op="obstacle", args={"action": "list"})
        wait = 0.0
        while not self._stop.wait(wait):
            try:
                reply = self._bus.request(self.keys.sim("obstacle"), request, timeout=0.5)
            except (BusError, ProtocolError):
                self.counters["obstacle_unanswered"] += 1
                wait = _OBSTACLE_BACKOFF_S
                continue
            if not reply.ok or not isinstance((reply.data or {}).get("obstacles"), dict):
                self.counters["obstacle_refused"] += 1
                wait = _OBSTACLE_BACKOFF_S
                continue
            wait = _OBSTACLE_POLL_S
            obstacles = {}
            for name, o in reply.data["obstacles"].items():
                if isinstance(name, str) and _obstacle_ok(o):
                    obstacles[name] = o
                else:  # a peer's malformed answer: never drawn, never the view's end
                    self.counters["bad_obstacles"] += 1
            with self._obstacle_lock:
                version, known, _ = self._obstacles
                if obstacles != known or version == 0:
                    self._obstacles = (version + 1, obstacles, time.time())

    # ------------------------------------------------------------------ the loop
    def _send(self, topic: str, body: Any, log_ns: int) -> None:
        """Log one message: a dict as JSON, a ``foxglove.messages`` object on its typed
        channel (the SDK encodes it)."""
        channel = self._channels[topic]
        if not channel.has_sinks():  # nobody subscribed: no JSON
            return
        if isinstance(body, dict):
            try:
                body = _dumps(topic, body)
            except ValueError:  # a NaN: never shown, counted
                self.counters["unsendable"] += 1
                return
        channel.log(body, log_time=log_ns)
        self.counters["sent"] += 1

    def tick(self) -> None:
        """One update: the newest state, telemetry and status, the events since the last
        tick, the obstacles when they changed, and what a new subscriber needs again."""
        scene = self._scene
        new_subs = self._listener.take()
        now_ns = time.time_ns()
        if TOPICS.description in new_subs or not self.counters["ticks"]:
            self._send(TOPICS.description, scene.description(), now_ns)
        if not new_subs.isdisjoint(ARM_TOPICS):
            self._held.forget()
        payload = self._state.take()
        if payload is not None and any(self._channels[t].has_sinks() for t in _STATE_TOPICS):
            try:
                state = decode(payload, DriverState)
                arm = self._held.moved(state.q.tolist(), state.q_cmd.tolist(),
                                       float(state.gripper), self.counters["ticks"])
                out = scene.state(state, arm=arm)
            except CdmpError as e:
                self.counters["bad_states"] += 1
                log.debug("view: bad driver state: %s", e)
            else:
                self.counters["states"] += 1
                self.counters["held"] += not arm
                log_ns = stamp_ns(state.stamp)
                for topic, body in out:
                    self._send(topic, body, log_ns)
        payload = self._plan.take()
        if payload is not None:
            try:
                plan = decode(payload, GeneratorPlan)
            except CdmpError:
                self.counters["bad_plans"] += 1
            else:
                topic, body = scene.plan(plan)
                self._plan_shown = (body, now_ns)
                self._send(topic, body, now_ns)
                self.counters["plans"] += 1
        elif TOPICS.plan in new_subs and self._plan_shown is not None:
            self._send(TOPICS.plan, *self._plan_shown)
        payload = self._generator.take()
        if payload is not None:
            try:
                telemetry = decode(payload, GeneratorTelemetry)
            except CdmpError:
                self.counters["bad_telemetry"] += 1
            else:
                self._send(*scene.generator(telemetry), now_ns)
                over = scene.plan_over(telemetry)
                if over is not None:
                    self._plan_shown = None
                    self._send(*over, now_ns)
        payload = self._supervisor.take()
        if payload is not None:
            try:
                out = scene.supervisor(decode(payload, SupervisorStatus))
                if out is not None:
                    self._send(*out, now_ns)
            except CdmpError:
                self.counters["bad_status"] += 1
        while self._events:
            try:
                topic, body = scene.event(decode(self._events.popleft(), Event))
                self._send(topic, body, now_ns)
                self.counters["events"] += 1
            except CdmpError:
                self.counters["bad_events"] += 1
        with self._obstacle_lock:
            version, obstacles, stamp = self._obstacles
        if version and (version != self._obstacles_sent or TOPICS.obstacles in new_subs):
            self._send(*scene.obstacles(obstacles, stamp), now_ns)
            self._obstacles_sent = version
        self.counters["ticks"] += 1

    def run(self, stop: threading.Event, *, duration: float | None = None) -> Rate:
        """Tick at :attr:`rate_hz` until ``stop`` is set (or ``duration`` [s] passed);
        returns the loop's rate object (ticks, overruns)."""
        rate = Rate(self.rate_hz)
        end = math.inf if duration is None else time.monotonic() + duration
        while not stop.is_set() and time.monotonic() < end:
            self.tick()
            rate.sleep()
        return rate


# --------------------------------------------------------------------------------------------
# Replay


def _numbers(v, sizes: tuple[int, ...]) -> bool:
    return (isinstance(v, list | tuple) and len(v) in sizes and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
        for x in v))


def _obstacle_ok(o) -> bool:
    """An obstacle as the sim reports it: ``shape`` box (3 finite half sizes > 0 [m]) or
    cylinder (radius and half height), ``pos`` 3 finite [m], ``quat`` (optional) 4 finite."""
    if not isinstance(o, dict) or o.get("shape", "box") not in ("box", "cylinder"):
        return False
    size = o.get("size")
    return (_numbers(size, (2,) if o.get("shape") == "cylinder" else (3,))
            and all(x > 0 for x in size)
            and _numbers(o.get("pos"), (3,))
            and ("quat" not in o or _numbers(o["quat"], (4,))))


_UNREADABLE = (McapError, EOFError, ValueError, OSError, struct.error)  # what a bad file raises

SUBSCRIBE_SETTLE = 0.25
"""A replay's clock starts once a client's subscriptions have settled: this long [s] without a
new one after the first (a client subscribes channel by channel as its panels open)."""


END_LINGER = 1.0
"""A replay serves this long [s] after its last message (queued messages still go out), then
its server closes."""


def _recorded_channels(path: Path) -> tuple[dict[int, tuple[Any, Any]], bool]:
    """A recording's channels and their schemas, ``{channel id: (schema, channel)}``, and
    whether they came from its summary; without one (a recording cut short, its footer
    missing), from a pass over its records up to where it ends.

    Raises:
        ConfigError: not an MCAP file, or not a channel in it.
    """
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except _UNREADABLE:
            summary = None
        if summary is not None and summary.channels:
            return {cid: (summary.schemas.get(channel.schema_id), channel)
                    for cid, channel in summary.channels.items()}, True
        f.seek(0)
        found: dict[int, tuple[Any, Any]] = {}
        try:
            for schema, channel, _ in NonSeekingReader(f, record_size_limit=1 << 30
                                                       ).iter_messages(log_time_order=False):
                found.setdefault(channel.id, (schema, channel))
        except _UNREADABLE as e:
            if not found:
                raise ConfigError(f"{str(path)!r} is not a readable MCAP file ({e})",
                                  value=str(path)) from None
    return found, False


def replay(path: Path, *, host: str, port: int, speed: float, stop: threading.Event,
           ready=None, wait: bool = True, settle: float = SUBSCRIBE_SETTLE) -> dict[str, int]:
    """Serve a recording to Foxglove at ``speed`` times real time, every channel as recorded
    (schema, encoding, bytes, log time); returns counters.

    The recording's channels are offered at once; its clock starts once a client has
    subscribed (``wait``: ``settle`` after its newest subscription so far), so a
    client that connects a while after the server started still gets the recording from its
    start (its one-off messages, the robot description first, included), at its pace. A
    recording cut short (no summary) is replayed in the order it was written, up to its end.

    Args:
        ready: called as ``ready(port)`` once the server listens.
        wait: wait for a client's subscriptions before starting (False: start at once).
        settle: how long [s] after its newest subscription the clock starts.

    Raises:
        ConfigError: the file is missing, not an MCAP file or holds no channel, or the port
            is taken.
    """
    if not path.is_file():
        raise ConfigError(f"no such recording: {str(path)!r}", value=str(path))
    recorded, summarized = _recorded_channels(path)
    if not recorded:
        raise ConfigError(f"{str(path)!r} holds no channel to replay", value=str(path))
    context = foxglove.Context()
    listener = _Listener()
    try:
        server = foxglove.start_server(name=f"cdmp view {path.name}", host=host, port=port,
                                       server_listener=listener, context=context)
    except RuntimeError as e:
        raise ConfigError(f"cannot serve on {host}:{port}: {e}", value=f"{host}:{port}") \
            from None
    counters: dict[str, int] = collections.Counter()
    channels = {cid: foxglove.Channel(
        channel.topic, schema=None if schema is None else foxglove.Schema(
            name=schema.name, encoding=schema.encoding, data=schema.data),
        message_encoding=channel.message_encoding, context=context)
        for cid, (schema, channel) in recorded.items()}
    try:
        if ready is not None:
            ready(server.port)
        while wait and not stop.wait(0.02):
            subscribed, last = listener.subscribed()
            if subscribed and time.monotonic() - last >= settle:
                break
        with open(path, "rb") as f:
            # (without a summary, in the order written: the recorder writes in log time)
            messages = make_reader(f).iter_messages(log_time_order=True) if summarized else \
                NonSeekingReader(f, record_size_limit=1 << 30).iter_messages(
                    log_time_order=False)
            t0_wall = None
            t0_log = 0
            for _, channel, message in messages:
                if stop.is_set():
                    break
                out = channels.get(channel.id)
                if out is None:  # not in the summary: a recording that is not ours
                    continue
                if t0_wall is None:
                    t0_wall, t0_log = time.monotonic(), message.log_time
                due = t0_wall + (message.log_time - t0_log) * 1e-9 / speed
                wait_s = due - time.monotonic()
                if wait_s > 0 and stop.wait(wait_s):
                    break
                out.log(message.data, log_time=message.log_time)
                counters["sent"] += 1
    except _UNREADABLE as e:
        if not counters["sent"]:
            raise ConfigError(f"{str(path)!r} is not a readable MCAP file ({e})",
                              value=str(path)) from None
        log.warning("%s is cut short (%s): replayed up to there", path, e)
    finally:
        if counters["sent"]:  # the last messages reach the clients before the server closes
            stop.wait(END_LINGER)
        server.stop()
    return {"sent": counters["sent"], "channels": len(channels)}


# --------------------------------------------------------------------------------------------
# Command line


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="cdmp view", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    ap.add_argument("--ns", default="iiwa", help="robot namespace (default iiwa)")
    ap.add_argument("--host", default="0.0.0.0",
                    help="address to serve on (default 0.0.0.0: every interface)")
    ap.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0: any)")
    ap.add_argument("--rate", type=float, default=30.0, help="update rate [Hz] (default 30)")
    ap.add_argument("--held-rate", metavar="HZ", type=float, default=None,
                    help="send a held arm's transforms and TCP poses only this often [Hz] "
                         "(default: the update rate, every tick)")
    ap.add_argument("--duration", metavar="S", type=float, default=None,
                    help="stop after S seconds (default: until Ctrl-C)")
    ap.add_argument("--replay", metavar="FILE", type=Path, default=None,
                    help="serve this MCAP recording instead of the bus")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="replay speed, times real time (default 1)")
    ap.add_argument("--no-wait", action="store_true",
                    help="start the replay at once (default: once a client has subscribed)")
    ap.add_argument("--layout", action="store_true",
                    help="print the Foxglove layout (deploy/foxglove/cdmp.layout.json) and exit")
    ap.add_argument("--nice", type=int, default=NICE, metavar="N",
                    help=f"CPU niceness of the view, 0-19 (default {NICE}: below the cell's "
                         "control loop on a shared host; never lowered)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    return ap


NICE = 10
"""The view's default CPU niceness: a client's view is never in the control loop, and on the
cell's own host its ticks (about 1.4 ms of CPU every 33 ms, in bursts) compete with the 1 kHz
driver and generator for the cores; the library is niced the same way (``library.nice``)."""


def _announce(host: str, port: int, what: str) -> None:
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    print(f"cdmp view: serving {what} on ws://{shown}:{port} (Foxglove: open connection, "
          f"Foxglove WebSocket; layout deploy/foxglove/cdmp.layout.json)", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.layout:
        sys.stdout.write(layout())
        return 0
    if not 0 <= args.nice <= 19:
        raise ConfigError(f"--nice {args.nice!r} out of range [0, 19]", value=args.nice,
                          allowed=(0, 19))
    lower_priority(args.nice)  # (before any thread: Zenoh's and the server's take it)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be a positive number of seconds, got "
                          f"{args.duration!r}", value=args.duration)
    if not (0.01 <= args.speed <= 100.0):
        raise ConfigError(f"--speed {args.speed!r} out of range [0.01, 100]", value=args.speed,
                          allowed=(0.01, 100.0))
    stop = threading.Event()
    previous = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    install_stop_signals(stop)
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        if args.replay is not None:
            counters = replay(args.replay, host=args.host, port=args.port, speed=args.speed,
                              stop=stop, wait=not args.no_wait,
                              ready=lambda p: _announce(args.host, p, str(args.replay)))
            print(f"cdmp view: replayed {counters['sent']} messages on "
                  f"{counters['channels']} channels", flush=True)
            return 0
        with Viewer(ns=args.ns, host=args.host, port=args.port, rate_hz=args.rate,
                    held_rate_hz=args.held_rate, zenoh_config=args.zenoh_config) as viewer:
            _announce(args.host, viewer.port, f"robot {args.ns!r}")
            rate = viewer.run(stop)
            c = viewer.counters
            print(f"cdmp view: {c['ticks']} ticks ({rate.overruns} overran), "
                  f"{c['states']} states shown ({c['held']} of a held arm: no /tf), "
                  f"{c['plans']} plans, {c['events']} events, "
                  f"bad {c['bad_states'] + c['bad_telemetry'] + c['bad_status']}"
                  f" + {c['bad_plans']} plans"
                  f" + {c['bad_events']} events", flush=True)
        return 0
    finally:
        stop.set()
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])


if __name__ == "__main__":
    sys.exit(main())

"""Record a robot's bus traffic to MCAP (JSON-schema channels: Foxglove opens it); read it back.

The Zenoh callbacks only append ``(payload, key, receive time)`` to a bounded queue; a writer
thread decodes each payload with :func:`~cdmp.protocol.decode_any`, keeps per-topic counters
(messages, seq gaps, bad payloads) and writes the message as JSON on one channel per key
expression. A payload that does not decode is counted and written on the ``_bad`` channel with
the error text; a message that finds the queue full is counted as dropped. Neither stops the
recording.

Each message is written as :func:`~cdmp.protocol.to_jsonable` JSON (arrays as lists, enums by
name; optional fields that are ``None`` left out), and each channel's schema is a JSON schema
generated from the protocol dataclass (:func:`json_schema`); ``log_time`` is the receive time
and ``publish_time`` the message's ``stamp`` (both wall clock, ns since the epoch).
Liveliness changes are written on ``<ns>/alive/<process>`` as ``{process, alive}``.

Example::

    rec = Recorder("run.mcap", ns="iiwa")
    with Bus(None, ns="iiwa") as bus:
        rec.start(bus)
        time.sleep(5.0)
    stats = rec.close()  # after the bus: no callback runs once the writer is done
    data = read_mcap("run.mcap")  # {topic: [(log_time [s], message dict), ...]}
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import logging
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any, NamedTuple

import zenoh
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cdmp.errors import ConfigError, ProtocolError
from cdmp.protocol import MESSAGE_TYPES, Keys, decode_any, to_jsonable

__all__ = [
    "BAD_TOPIC",
    "Liveliness",
    "TopicStats",
    "RecorderStats",
    "Recorder",
    "Progress",
    "default_keys",
    "json_schema",
    "read_mcap",
]

log = logging.getLogger(__name__)

BAD_TOPIC = "_bad"
"""Channel of the payloads that did not decode: ``{key, error, size, head}``."""
_QUEUE_SIZE = 50_000  # ~25 s of a 1 kHz system's whole traffic, ~40 MB at worst
_POLL_S = 0.005  # writer wake-up period when the queue is empty [s]
_HEAD_BYTES = 32  # bytes of a bad payload kept (hex) on the _bad channel


class Liveliness(NamedTuple):
    """A liveliness change, as the recorder hands it to listeners and writes it."""

    process: str
    alive: bool


def default_keys(keys: Keys) -> list[str]:
    """The key expressions telemetry watches: state, commands, generator and supervisor
    topics, every process's telemetry and stats, and every process's events."""
    return _without_covered([keys.driver_state, keys.driver_command, keys.generator_status,
                             keys.telemetry_all, keys.supervisor_status, keys.supervisor_events,
                             keys.events])


def _without_covered(exprs: Iterable[str]) -> list[str]:
    """Drop the key expressions another one in the list includes: two subscriptions that
    match one key deliver every message twice."""
    unique = list(dict.fromkeys(exprs))
    parsed = [zenoh.KeyExpr(k) for k in unique]
    return [k for i, k in enumerate(unique)
            if not any(j != i and parsed[j].includes(parsed[i]) for j in range(len(unique)))]


# --------------------------------------------------------------------------------------------
# JSON schemas


_BAD_SCHEMA = {
    "title": "BadMessage",
    "description": "A payload that did not decode as a protocol message.",
    "type": "object",
    "properties": {
        "key": {"type": "string", "description": "key expression it arrived on"},
        "error": {"type": "string", "description": "why it did not decode"},
        "size": {"type": "integer", "minimum": 0, "description": "payload size [bytes]"},
        "head": {"type": "string", "description": f"first {_HEAD_BYTES} bytes, hex"},
    },
    "required": ["key", "error", "size", "head"],
}
_LIVELINESS_SCHEMA = {
    "title": "Liveliness",
    "description": "A process's liveliness token appeared (alive) or went away.",
    "type": "object",
    "properties": {"process": {"type": "string"}, "alive": {"type": "boolean"}},
    "required": ["process", "alive"],
}


def json_schema(message_type: type) -> dict:
    """A JSON schema of the JSON the recorder writes for ``message_type``: field names, types,
    array lengths, enum names, ranges.

    The recorder writes :func:`~cdmp.protocol.to_jsonable` minus the optional fields that are
    ``None`` (so they are simply not ``required``). The schema keeps to what Foxglove's
    JSON-schema parser accepts: one ``type`` string per field, ``properties`` on every object,
    arrays of scalars; no ``null`` types, no ``anyOf``.

    Raises:
        ProtocolError: ``message_type`` is not a protocol message type, or has a field of a
            kind this function does not know.
    """
    tag = getattr(message_type, "TAG", None)
    if MESSAGE_TYPES.get(tag) is not message_type:
        raise ProtocolError(f"not a protocol message type: {message_type!r}",
                            value=message_type, allowed=sorted(MESSAGE_TYPES))
    props: dict[str, Any] = {"_t": {"type": "string", "const": tag}}
    required = ["_t"]
    for f in dataclasses.fields(message_type):
        spec = f.metadata["spec"]
        props[f.name] = _field_schema(tag, f.name, spec)
        if not spec.optional:
            required.append(f.name)
    doc = (message_type.__doc__ or "").strip().split("\n\n")[0]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": tag,
        "description": " ".join(doc.split()),
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": False,
    }


def _field_schema(tag: str, name: str, spec: Any) -> dict:
    kind = spec.kind
    if kind in ("float", "int"):
        out: dict[str, Any] = {"type": "number" if kind == "float" else "integer"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "str":
        return {"type": "string", "maxLength": spec.max_len}
    if kind == "enum":
        return {"type": "string", "enum": [m.value for m in spec.enum_type]}
    if kind == "counters":
        return {"type": "object", "properties": {}, "additionalProperties": {"type": "integer"}}
    if kind == "map":  # free-form data (a primitive, task arguments)
        return {"type": "object", "properties": {}}
    if kind == "array" and spec.shape is not None and len(spec.shape) == 1:
        out = {"type": "array", "items": {"type": "number"}}
        if spec.shape[0] is not None:
            out["minItems"] = out["maxItems"] = spec.shape[0]
        return out
    raise ProtocolError(f"{tag}.{name}: no JSON schema for a {kind!r} field of shape "
                        f"{spec.shape}", value=kind)


def _jsonable(msg: Any) -> dict:
    """What the recorder writes: to_jsonable() without the optional fields that are None."""
    return {k: v for k, v in to_jsonable(msg).items() if v is not None}


# --------------------------------------------------------------------------------------------
# Progress


class Progress:
    """Progress of a long operation on a stream (stderr by default).

    Silent for operations shorter than ``after`` seconds, then at most one update every
    ``every`` seconds: a line rewritten in place on a terminal, plain lines otherwise. Call it
    as ``progress(done, total)``; ``finish()`` ends the line.
    """

    def __init__(self, what: str, *, unit: str = "", stream: IO[str] | None = None,
                 after: float = 1.0, every: float = 0.5) -> None:
        self.what = what
        self.unit = unit
        self._stream = stream if stream is not None else sys.stderr
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._t0 = time.monotonic()
        self._after = after
        self._every = every
        self._last = 0.0
        self._shown = False
        self._state: tuple[float, float | None] | None = None

    def __call__(self, done: float, total: float | None = None) -> None:
        now = time.monotonic()
        if now - self._t0 < self._after or now - self._last < self._every:
            return
        self._last = now
        self._write(done, total)

    def _write(self, done: float, total: float | None) -> None:
        unit = f" {self.unit}" if self.unit else ""
        if total:
            pct = 100.0 * min(done / total, 1.0)
            text = f"{self.what}: {_human(done)}/{_human(total)}{unit} ({pct:.0f} %)"
        else:
            text = f"{self.what}: {_human(done)}{unit}"
        text += f" [{time.monotonic() - self._t0:.1f} s]"
        self._stream.write(f"\r{text}\x1b[K" if self._tty else text + "\n")
        self._stream.flush()
        self._shown = True
        self._state = (done, total)

    def finish(self, done: float | None = None, total: float | None = None) -> None:
        """Final state (only if progress was shown at all)."""
        if not self._shown:
            return
        if done is not None and self._state != (done, total):
            self._write(done, total)
        if self._tty:
            self._stream.write("\n")
            self._stream.flush()


def _human(n: float) -> str:
    n = float(n)
    for suffix, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.1f}{suffix}"
    return f"{n:.0f}"


# --------------------------------------------------------------------------------------------
# Recording


@dataclasses.dataclass
class TopicStats:
    """Counters of one key expression, as the writer thread saw it.

    ``lost`` counts seq gaps (bus losses and recorder drops both show up here);
    ``duplicates`` a seq equal to the previous one (the same message delivered twice);
    ``restarts`` a seq lower than the previous one (a publisher restarted, or reordering).
    """

    key: str
    type: str = ""
    count: int = 0  # decoded messages
    bad: int = 0  # payloads that did not decode
    lost: int = 0  # missing seq numbers
    duplicates: int = 0
    restarts: int = 0
    dropped: int = 0  # the recorder's queue was full when it arrived
    bytes: int = 0  # payload bytes received
    first_rx: float = 0.0  # receive time of the first message [s since epoch]
    last_rx: float = 0.0
    last_seq: int = -1
    last_error: str = ""

    @property
    def mean_rate_hz(self) -> float:
        """Mean receive rate between the first and the last message [Hz]."""
        span = self.last_rx - self.first_rx
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclasses.dataclass(frozen=True)
class RecorderStats:
    """A consistent snapshot of a recorder's counters.

    ``received == processed + dropped + queued``; ``processed == decoded + bad``.
    """

    received: int  # payloads the callbacks saw (liveliness changes included)
    processed: int  # taken from the queue by the writer
    decoded: int
    bad: int
    dropped: int  # the queue was full
    queued: int
    written: int  # messages written to the file (bad and liveliness records included)
    file_bytes: int
    write_error: str
    topics: dict[str, TopicStats]


class Recorder:
    """Subscribes to a robot's topics and writes what arrives to an MCAP file.

    Args:
        path: the MCAP file to write, or ``None`` to only decode and count (a live view
            without a file).
        ns: robot namespace.
        keys: key expressions to subscribe to (default :func:`default_keys`).
        liveliness: also record liveliness changes of ``<ns>/alive/*``.
        on_message: called from the writer thread as ``on_message(key, log_time, message)``
            for every decoded message and every :class:`Liveliness` change (``log_time`` [s]
            since the epoch); it must be quick and must not raise (errors are logged).
        queue_size: bound of the receive queue [messages]; beyond it messages are dropped
            and counted.
        compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
        overwrite: replace an existing file (else :class:`ConfigError`).

    Raises:
        ConfigError: bad path, existing file without ``overwrite``, bad options.
    """

    def __init__(
        self,
        path: str | os.PathLike | None,
        *,
        ns: str = "iiwa",
        keys: Iterable[str] | None = None,
        liveliness: bool = True,
        on_message: Callable[[str, float, Any], None] | None = None,
        queue_size: int = _QUEUE_SIZE,
        compression: str = "zstd",
        overwrite: bool = False,
    ) -> None:
        self.keys = Keys(ns)
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            if self.path.is_dir():
                raise ConfigError(f"{str(self.path)!r} is a directory, not a file",
                                  value=str(self.path))
            if not self.path.parent.is_dir():
                raise ConfigError(f"folder {str(self.path.parent)!r} does not exist",
                                  value=str(self.path.parent))
            if self.path.exists() and not overwrite:
                raise ConfigError(f"{str(self.path)!r} exists (overwrite it explicitly)",
                                  value=str(self.path))
        if not isinstance(queue_size, int) or queue_size < 1:
            raise ConfigError(f"queue_size must be a positive int, got {queue_size!r}",
                              value=queue_size)
        modes = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
        if compression not in modes:
            raise ConfigError(f"unknown compression {compression!r}", value=compression,
                              allowed=sorted(modes))
        self._compression = modes[compression]
        try:
            self.watched = default_keys(self.keys) if keys is None else _without_covered(keys)
        except (zenoh.ZError, ValueError, TypeError) as e:
            raise ConfigError(f"invalid key expression in {keys!r}: {e}", value=keys) from None
        self._liveliness = liveliness
        self._on_message = on_message
        self._queue_size = queue_size
        self._queue: collections.deque = collections.deque()
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._dropped_by_key: dict[str, int] = {}
        self._stop = threading.Event()
        self._accepting = True  # False from close() on: later samples are not recorded
        self._thread: threading.Thread | None = None
        self._stats_lock = threading.Lock()
        self._topics: dict[str, TopicStats] = {}
        self._processed = self._decoded = self._bad = self._written = 0
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._write_error = ""
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[str, int] = {}
        self._listener_errors = 0
        self._started_at = 0.0

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, bus) -> None:
        """Open the file, start the writer thread and subscribe on ``bus`` (an open
        :class:`~cdmp.bus.Bus`). Close the bus before :meth:`close` so no callback runs
        after the writer stopped.
        """
        if self._thread is not None:
            raise ConfigError("recorder already started")
        if bus.keys.ns != self.keys.ns:
            raise ConfigError(f"the bus is for robot {bus.keys.ns!r}, the recorder for "
                              f"{self.keys.ns!r}", value=bus.keys.ns, allowed=self.keys.ns)
        self._started_at = time.time()
        if self.path is not None:
            try:
                self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            except OSError as e:
                raise ConfigError(f"cannot write {str(self.path)!r}: {e.strerror}",
                                  value=str(self.path)) from None
            self._writer = Writer(self._file, compression=self._compression)
            self._writer.start(profile="", library="cdmp")
            self._writer.add_metadata("cdmp.recording", {
                "ns": self.keys.ns,
                "keys": json.dumps(self.watched),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z",
                                         time.localtime(self._started_at)),
                "host": socket.gethostname(),
            })
        self._thread = threading.Thread(target=self._run, name="cdmp-recorder", daemon=True)
        self._thread.start()
        for key in self.watched:
            bus.subscribe(key, self._on_sample)
        if self._liveliness:
            bus.watch_alive(self._on_alive)

    def close(self, progress: Callable[[int, int], None] | None = None) -> RecorderStats:
        """End the recording: stop taking samples (those still arriving, e.g. while the bus
        closes, are not counted), drain the queue, finish the file and return the final
        counters (idempotent).

        Args:
            progress: called as ``progress(done, total)`` while a backlog is written.
        """
        self._accepting = False  # the recording ends here: samples still arriving are not in it
        if self._thread is not None:
            total = len(self._queue)
            self._stop.set()
            while self._thread.is_alive():
                self._thread.join(0.2)
                if progress is not None:
                    progress(total - len(self._queue), total)
            self._thread = None
            # a callback that was past its check when close() began may have queued one more
            while self._queue:
                payload, key, t_ns = self._queue.popleft()
                try:
                    self._handle(payload, key, t_ns)
                except Exception:  # as in the writer thread
                    log.exception("recorder: handling a message on %s failed", key)
        if self._writer is not None:
            try:
                st = self.stats()
                self._writer.add_metadata("cdmp.recorder", {
                    k: str(getattr(st, k))
                    for k in ("received", "decoded", "bad", "dropped", "written")
                })
                self._writer.finish()
            except OSError as e:
                self._write_error = self._write_error or f"{type(e).__name__}: {e}"
            self._writer = None
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
        return self.stats()

    # ------------------------------------------------------------------ callbacks
    def _on_sample(self, sample) -> None:
        # Zenoh callback thread: store and return; no decoding, no Zenoh calls.
        if not self._accepting:
            return
        if len(self._queue) >= self._queue_size:
            self._drop(str(sample.key_expr))
            return
        self._queue.append((sample.payload.to_bytes(), str(sample.key_expr), time.time_ns()))

    def _on_alive(self, process: str, alive: bool) -> None:
        if not self._accepting:
            return
        if len(self._queue) >= self._queue_size:
            self._drop(self.keys.alive(process))
            return
        self._queue.append((Liveliness(process, alive), self.keys.alive(process),
                            time.time_ns()))

    def _drop(self, key: str) -> None:
        with self._drop_lock:
            self._dropped += 1
            self._dropped_by_key[key] = self._dropped_by_key.get(key, 0) + 1

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        q = self._queue
        while True:
            if not q:
                if self._stop.is_set():
                    return
                self._stop.wait(_POLL_S)
                continue
            payload, key, t_ns = q.popleft()
            try:
                self._handle(payload, key, t_ns)
            except Exception:  # a bug here must not end the recording
                log.exception("recorder: handling a message on %s failed", key)

    def _handle(self, payload: Any, key: str, t_ns: int) -> None:
        t = t_ns * 1e-9
        if isinstance(payload, Liveliness):
            with self._stats_lock:
                self._processed += 1
                self._decoded += 1
            self._write(key, "Liveliness", _LIVELINESS_SCHEMA, payload._asdict(), t_ns, t_ns, 0)
            self._notify(key, t, payload)
            return
        try:
            msg = decode_any(payload)
            body = _dumps(_jsonable(msg)) if self._writer is not None else None
        except (ProtocolError, ValueError, TypeError) as e:
            self._on_bad(key, payload, t, t_ns, f"{type(e).__name__}: {e}")
            return
        seq = msg.seq
        with self._stats_lock:
            self._processed += 1
            self._decoded += 1
            ts = self._topics.get(key)
            if ts is None:
                ts = self._topics[key] = TopicStats(key, type=msg.TAG, first_rx=t)
            ts.type = msg.TAG
            ts.count += 1
            ts.bytes += len(payload)
            ts.last_rx = t
            if ts.last_seq >= 0:
                if seq > ts.last_seq + 1:
                    ts.lost += seq - ts.last_seq - 1
                elif seq == ts.last_seq:
                    ts.duplicates += 1
                elif seq < ts.last_seq:
                    ts.restarts += 1
            ts.last_seq = seq
        if body is not None:
            stamp_ns = int(msg.stamp * 1e9) if msg.stamp > 0 else t_ns
            self._write(key, msg.TAG, type(msg), body, t_ns, stamp_ns, seq)
        self._notify(key, t, msg)

    def _on_bad(self, key: str, payload: bytes, t: float, t_ns: int, error: str) -> None:
        with self._stats_lock:
            self._processed += 1
            self._bad += 1
            ts = self._topics.get(key)
            if ts is None:
                ts = self._topics[key] = TopicStats(key, first_rx=t)
            ts.bad += 1
            ts.bytes += len(payload)
            ts.last_error = error
        log.debug("recorder: bad payload on %s: %s", key, error)
        record = {"key": key, "error": error[:4000], "size": len(payload),
                  "head": payload[:_HEAD_BYTES].hex()}
        self._write(BAD_TOPIC, "BadMessage", _BAD_SCHEMA, record, t_ns, t_ns, 0)

    def _notify(self, key: str, t: float, msg: Any) -> None:
        if self._on_message is None:
            return
        try:
            self._on_message(key, t, msg)
        except Exception:
            self._listener_errors += 1
            if self._listener_errors <= 3:
                log.exception("recorder: listener failed on %s", key)

    def _write(self, topic: str, schema_name: str, schema: Any, body: Any, log_ns: int,
               publish_ns: int, seq: int) -> None:
        if self._writer is None:
            return
        try:
            channel = self._channels.get((topic, schema_name))
            if channel is None:
                channel = self._register(topic, schema_name, schema)
            data = body if isinstance(body, bytes) else _dumps(body)
            self._writer.add_message(channel, log_time=log_ns, data=data,
                                     publish_time=publish_ns, sequence=seq & 0xFFFFFFFF)
            self._written += 1
        except OSError as e:  # disk full, file gone: stop writing, keep counting
            self._write_error = f"{type(e).__name__}: {e}"
            log.error("recorder: writing %s failed, recording stopped: %s", self.path, e)
            self._writer = None

    def _register(self, topic: str, schema_name: str, schema: Any) -> int:
        schema_id = self._schemas.get(schema_name)
        if schema_id is None:
            doc = schema if isinstance(schema, dict) else json_schema(schema)
            schema_id = self._writer.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(doc).encode())
            self._schemas[schema_name] = schema_id
        channel = self._writer.register_channel(topic=topic, message_encoding="json",
                                                schema_id=schema_id)
        self._channels[(topic, schema_name)] = channel
        return channel

    # ------------------------------------------------------------------ counters
    def stats(self) -> RecorderStats:
        """A snapshot of the counters (safe from any thread)."""
        with self._stats_lock, self._drop_lock:
            queued = len(self._queue)
            topics = {k: dataclasses.replace(v) for k, v in self._topics.items()}
            for key, n in self._dropped_by_key.items():
                if key.startswith(f"{self.keys.ns}/alive/"):
                    continue  # liveliness is not a topic
                topics.setdefault(key, TopicStats(key)).dropped = n
            processed, dropped = self._processed, self._dropped
            decoded, bad, written = self._decoded, self._bad, self._written
        file_bytes = 0
        if self._file is not None:
            with contextlib.suppress(OSError, ValueError):
                file_bytes = self._file.tell() if not self._file.closed \
                    else self.path.stat().st_size
        return RecorderStats(
            received=processed + dropped + queued, processed=processed, decoded=decoded,
            bad=bad, dropped=dropped, queued=queued, written=written, file_bytes=file_bytes,
            write_error=self._write_error, topics=topics,
        )

    @property
    def running(self) -> bool:
        """The writer thread is alive."""
        return self._thread is not None and self._thread.is_alive()


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


# --------------------------------------------------------------------------------------------
# Reading


def read_mcap(
    path: str | os.PathLike,
    *,
    topics: Iterable[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, list[tuple[float, dict]]]:
    """Read a recording: ``{topic: [(log_time [s since epoch], message dict), ...]}``.

    Messages of each topic are in log-time order. A file cut short (the recorder was killed)
    is read up to the last complete chunk, with a warning logged.

    Args:
        topics: only these topics (default all).
        progress: called as ``progress(bytes_read, file_size)`` while reading.

    Raises:
        ConfigError: the file does not exist or is not an MCAP file.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no such recording: {str(path)!r}", value=str(path))
    wanted = set(topics) if topics is not None else None
    size = path.stat().st_size
    channels: dict[int, str] = {}
    out: dict[str, list[tuple[float, dict]]] = {}
    undecodable = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        try:
            for i, record in enumerate(reader.records):
                if progress is not None and i % 2048 == 0:
                    progress(f.tell(), size)
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None or (wanted is not None and topic not in wanted):
                        continue
                    try:
                        body = json.loads(record.data)
                    except ValueError:
                        undecodable += 1
                        continue
                    out.setdefault(topic, []).append((record.log_time * 1e-9, body))
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
        except (McapError, EOFError, ValueError, OSError, struct.error) as e:
            if not channels and not out:
                raise ConfigError(f"{str(path)!r} is not a readable MCAP file ({e})",
                                  value=str(path)) from None
            log.warning("%s is cut short (%s): read %d topics up to there", path, e, len(out))
    if undecodable:
        log.warning("%s: %d messages were not valid JSON", path, undecodable)
    if progress is not None:
        progress(size, size)
    for rows in out.values():
        rows.sort(key=lambda r: r[0])
    return out


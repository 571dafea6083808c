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

The package's parts: :mod:`~cdmp.record.recorder` (the subscriber, queue and writer thread),
:mod:`~cdmp.record.schema` (the JSON schemas and the JSON written), :mod:`~cdmp.record.reader`
(:func:`read_mcap`) and :mod:`~cdmp.record.progress` (progress lines for long operations).
"""

from cdmp.record.progress import Progress
from cdmp.record.reader import read_mcap
from cdmp.record.recorder import Liveliness, Recorder, RecorderStats, TopicStats, default_keys
from cdmp.record.schema import BAD_TOPIC, json_schema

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

"""Recorder: a real sim driver + generator recorded to MCAP over a real bus, and read back."""

from __future__ import annotations

import dataclasses
import json
import time

import msgpack
import numpy as np
import pytest
from fuzzcases import repack
from mcap.reader import make_reader
from support import Procs, free_base_port, wait_for

from cdmp import protocol as P
from cdmp.bus import Bus
from cdmp.errors import ConfigError, ProtocolError
from cdmp.record import BAD_TOPIC, Recorder, json_schema, read_mcap

pytestmark = pytest.mark.scenario

NS = "iiwa"
K = P.Keys(NS)
BOGUS = K.telemetry("bogus")  # a watched key (telemetry/*) that no process publishes on
RECORD_S = 3.0

# topic -> (message type, lowest and highest plausible rate [Hz]); wide bounds: a loaded
# 2-core machine runs the 1 kHz sim well below real time (200 Hz seen at load average 12)
EXPECTED = {
    K.driver_state: ("DriverState", 100.0, 1500.0),
    K.driver_command: ("JointCommand", 100.0, 1500.0),
    K.generator_status: ("GeneratorStatus", 4.0, 15.0),
    K.telemetry("generator"): ("GeneratorTelemetry", 10.0, 150.0),
    K.telemetry("driver"): ("ProcessStats", 0.3, 2.0),
    K.telemetry("generator_stats"): ("ProcessStats", 0.3, 2.0),
}
DRIVER_DT = 0.001  # the sim driver's cycle: one DriverState per 1 ms of robot time [s]


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """A sim driver and a generator on a private bus port, and a client session."""
    with pytest.MonkeyPatch.context() as mp:
        port = free_base_port()
        mp.setenv("CDMP_BUS_PORT", str(port))
        procs = Procs(port, tmp_path_factory.mktemp("system"))
        try:
            procs.start("driver", "driver", "sim")
            procs.start("generator", "generator")
            with Bus(None, ns=NS) as bus:
                commands = bus.latest(K.driver_command)
                wait_for(lambda: commands.received > 200, 30, "the generator commanding")
                yield procs, bus
        finally:
            _stop(procs)


def _stop(procs: Procs, grace: float = 2.0) -> None:
    """Stop the children: SIGKILL what has not exited ``grace`` seconds after SIGTERM."""
    procs.stop_all(grace=grace)


def _nan_state() -> bytes:
    """A well-formed DriverState whose q holds a NaN (protocol decoding must refuse it)."""
    z = np.zeros(7)
    payload = P.encode(P.DriverState(
        seq=1, stamp=time.time(), robot_time=0.0, q=z, qd=z, tau_measured=z, tau_ext=z,
        wrench_tcp=np.zeros(6), tcp_pose=np.array([0.5, 0, 0.5, 1, 0, 0, 0.0]), q_cmd=z,
        last_command_seq=-1, status=P.DriverStatus.IDLE, clock=P.ClockMode.REALTIME,
        driver="sim"))
    return repack(payload, P.DriverState, q=np.full(7, np.nan))  # written into the block


BAD_PAYLOADS = [b"\xc1 not msgpack at all", msgpack.packb([1, 2, 3]), _nan_state()]


@dataclasses.dataclass
class Recording:
    path: object
    stats: object  # RecorderStats after close
    live: object  # RecorderStats just before the bus closed
    running_after_bad: bool
    t_start: float
    t_bad: float
    t_end: float


@pytest.fixture(scope="module")
def recording(system, tmp_path_factory) -> Recording:
    """RECORD_S seconds of the running system, with bad payloads published half-way.

    The bad payloads are put on the recorder's own session: two tool sessions (role None)
    both only connect to the processes' ports, so they do not see each other's puts.
    """
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    rec = Recorder(path, ns=NS)
    with Bus(None, ns=NS) as bus:
        bad_pub = bus.event_publisher(BOGUS)
        rec.start(bus)
        t_start = time.time()
        time.sleep(RECORD_S / 2)
        t_bad = time.time()
        for payload in BAD_PAYLOADS:
            bad_pub.put(payload)
        wait_for(lambda: rec.stats().bad >= len(BAD_PAYLOADS), 5, "the bad payloads counted",
                 show=rec.stats)
        running_after_bad = rec.running
        time.sleep(max(0.0, t_start + RECORD_S - time.time()))
        live = rec.stats()
        t_end = time.time()
    stats = rec.close()
    return Recording(path, stats, live, running_after_bad, t_start, t_bad, t_end)


def _summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_every_watched_topic_has_a_json_channel_with_the_protocol_schema(recording):
    summary = _summary(recording.path)
    channels = {c.topic: c for c in summary.channels.values()}
    expected = {**{k: v[0] for k, v in EXPECTED.items()},
                K.alive("driver"): "Liveliness", K.alive("generator"): "Liveliness",
                BAD_TOPIC: "BadMessage"}
    missing = sorted(set(expected) - set(channels))
    assert not missing, f"no channel for {missing}; have {sorted(channels)}"
    for topic, type_name in expected.items():
        ch = channels[topic]
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json", topic
        assert schema.encoding == "jsonschema", topic
        assert schema.name == type_name, topic
        doc = json.loads(schema.data)
        assert doc["title"] == type_name and doc["type"] == "object"
        if type_name in P.MESSAGE_TYPES:
            fields = {f.name for f in dataclasses.fields(P.MESSAGE_TYPES[type_name])}
            assert set(doc["properties"]) == fields | {"_t"}, topic
    counts = summary.statistics.channel_message_counts
    data = read_mcap(recording.path)
    for ch_id, ch in summary.channels.items():
        assert counts[ch_id] == len(data[ch.topic]), ch.topic
    assert sum(counts.values()) == recording.stats.written


def test_message_counts_follow_the_publish_rates_and_seq_is_continuous(recording):
    data = read_mcap(recording.path)
    span = recording.t_end - recording.t_start
    for topic, (type_name, lo, hi) in EXPECTED.items():
        rows = data.get(topic, [])
        rate = len(rows) / span
        assert lo <= rate <= hi, f"{topic}: {len(rows)} messages in {span:.2f} s = {rate:.1f} Hz"
        seqs = np.array([m["seq"] for _, m in rows])
        assert np.all(np.diff(seqs) > 0), f"{topic}: seq not increasing"
        gaps = int(np.sum(np.diff(seqs) - 1))
        st = recording.stats.topics[topic]
        assert st.count == len(rows) and st.type == type_name
        assert st.lost == gaps, f"{topic}: counted {st.lost} lost, the file shows {gaps}"
        assert st.duplicates == 0 and st.restarts == 0, st
        # the publishers drop under congestion (DROP): a few %, up to ~10 % on a starved CPU
        assert gaps <= 0.25 * len(rows) + 2, f"{topic}: {gaps} of {len(rows)} lost"
        log_times = np.array([t for t, _ in rows])
        assert np.all(np.diff(log_times) >= 0)
        assert recording.t_start - 0.1 <= log_times[0] and log_times[-1] <= recording.t_end + 1


def test_every_driver_cycle_is_in_the_file_or_counted_lost(recording):
    # load-independent: the driver publishes one state per cycle of its robot clock, so the
    # robot time spanned must match the seq span, and the file holds the seq span minus
    # what was counted lost
    rows = read_mcap(recording.path)[K.driver_state]
    first, last = rows[0][1], rows[-1][1]
    seq_span = last["seq"] - first["seq"]
    cycles = (last["robot_time"] - first["robot_time"]) / DRIVER_DT
    assert abs(cycles - seq_span) <= 2, (cycles, seq_span)
    assert len(rows) == seq_span + 1 - recording.stats.topics[K.driver_state].lost


def test_counters_add_up_and_nothing_was_dropped(recording):
    st = recording.stats
    assert st.dropped == 0 and st.queued == 0
    assert st.received == st.processed + st.dropped + st.queued
    assert st.processed == st.decoded + st.bad
    assert st.written == st.decoded + st.bad  # every decoded message and every bad one
    assert not st.write_error
    assert st.file_bytes == recording.path.stat().st_size > 10_000


def _check(value, schema, where="$"):
    """A minimal JSON-schema check of the keywords json_schema() uses."""
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool,
             "null": type(None), "integer": int, "number": (int, float)}
    types = schema.get("type")
    if types is not None:
        types = types if isinstance(types, list) else [types]
        ok = any(isinstance(value, kinds[t]) and not (isinstance(value, bool) and t in
                                                      ("integer", "number")) for t in types)
        assert ok, f"{where}: {value!r} is not of type {types}"
    if "const" in schema:
        assert value == schema["const"], where
    if "enum" in schema:
        assert value in schema["enum"], f"{where}: {value!r} not in {schema['enum']}"
    if isinstance(value, int | float) and not isinstance(value, bool):
        assert value >= schema.get("minimum", -np.inf), where
        assert value <= schema.get("maximum", np.inf), where
    if isinstance(value, str):
        assert len(value) <= schema.get("maxLength", 1 << 30), where
    if isinstance(value, list):
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", 1 << 30), where
        for i, v in enumerate(value):
            _check(v, schema.get("items", {}), f"{where}[{i}]")
    if isinstance(value, dict):
        missing = set(schema.get("required", ())) - set(value)
        assert not missing, f"{where}: missing {missing}"
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for k, v in value.items():
            if k in props:
                _check(v, props[k], f"{where}.{k}")
            elif extra is False:
                pytest.fail(f"{where}: unexpected key {k!r}")
            elif isinstance(extra, dict):
                _check(v, extra, f"{where}.{k}")


def _foxglove_accepts(schema: dict, where: str) -> None:
    """The rules of Foxglove's JSON-schema parser (foxglove/studio, packages/mcap-support,
    parseJsonSchema.ts): an object with ``properties``; each field one ``type`` string
    (boolean, string, number, integer, object, array) or a ``oneOf`` of numeric consts;
    array items of a scalar or object type. Anything else makes Foxglove refuse the channel."""
    assert schema.get("type") == "object", f"{where}: type {schema.get('type')!r}"
    assert isinstance(schema.get("properties"), dict), f"{where}: object without properties"
    for name, field in schema["properties"].items():
        at = f"{where}.{name}"
        if isinstance(field.get("oneOf"), list):
            assert all(isinstance(a.get("const"), int | float) for a in field["oneOf"]), at
            continue
        kind = field.get("type")
        assert kind in ("boolean", "string", "number", "integer", "object", "array"), \
            f"{at}: type {kind!r} is not supported by Foxglove"
        if kind == "string":
            assert field.get("contentEncoding") in (None, "base64"), at
        elif kind == "object":
            _foxglove_accepts(field, at)
        elif kind == "array":
            items = field.get("items", {})
            assert items.get("type") in ("boolean", "string", "number", "integer", "object"), \
                f"{at}: array items of type {items.get('type')!r}"
            if items["type"] == "object":
                _foxglove_accepts(items, f"{at}[]")


def test_messages_are_protocol_json_valid_against_their_schema_and_stamped(recording):
    summary = _summary(recording.path)
    schemas = {sid: json.loads(s.data) for sid, s in summary.schemas.items()}
    for sid, doc in schemas.items():
        _foxglove_accepts(doc, summary.schemas[sid].name)
    checked = {}
    with open(recording.path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            body = json.loads(message.data)
            n = checked.get(channel.topic, 0)
            if n < 50:  # the first messages of every channel, fully
                _check(body, schemas[schema.id], channel.topic)
            checked[channel.topic] = n + 1
            if "_t" in body:
                assert body["_t"] == schema.name
                assert message.publish_time == int(body["stamp"] * 1e9)
                assert message.sequence == body["seq"]
                latency = (message.log_time - message.publish_time) * 1e-9
                assert -0.05 < latency < 2.0, f"{channel.topic}: received {latency:.3f} s " \
                                              "after its stamp"
    state = read_mcap(recording.path, topics=[K.driver_state])[K.driver_state][0][1]
    assert len(state["q"]) == 7 and len(state["tcp_pose"]) == 7
    assert state["status"] in [s.value for s in P.DriverStatus]
    alive = read_mcap(recording.path, topics=[K.alive("driver")])[K.alive("driver")]
    assert alive[0][1] == {"process": "driver", "alive": True}


def test_bad_payloads_go_to_the_bad_channel_and_recording_continues(recording):
    st = recording.stats
    assert recording.running_after_bad
    assert st.bad == len(BAD_PAYLOADS)
    assert st.topics[BOGUS].bad == len(BAD_PAYLOADS) and st.topics[BOGUS].count == 0
    data = read_mcap(recording.path)
    bad = [m for _, m in data[BAD_TOPIC]]
    assert [b["key"] for b in bad] == [BOGUS] * len(BAD_PAYLOADS)
    assert [b["size"] for b in bad] == [len(p) for p in BAD_PAYLOADS]
    assert bad[0]["head"] == BAD_PAYLOADS[0][:32].hex()
    errors = " | ".join(b["error"] for b in bad)
    assert "undecodable payload" in errors and "not a message map" in errors, errors
    assert "DriverState.q" in errors and "NaN" in errors, errors
    # the driver state kept flowing into the file after the bad payloads
    after = [t for t, _ in data[K.driver_state] if t > recording.t_bad + 0.2]
    span = recording.t_end - recording.t_bad - 0.2
    assert len(after) / span > 300.0, f"{len(after)} states in the {span:.2f} s after"


def test_a_full_queue_drops_and_counts_instead_of_blocking(system):
    # a queue of 2 cannot absorb the ~2 kHz traffic between two writer wake-ups
    rec = Recorder(None, ns=NS, queue_size=2)
    with Bus(None, ns=NS) as bus:
        rec.start(bus)
        wait_for(lambda: (s := rec.stats()).dropped > 50 and s.decoded > 50, 10, "drops",
                 show=rec.stats)
    st = rec.close()
    assert st.dropped > 50 and st.decoded > 50 and st.queued == 0
    assert sum(t.dropped for t in st.topics.values()) <= st.dropped  # + liveliness drops
    state = st.topics[K.driver_state]
    assert state.dropped > 0 and state.count > 0
    # drops between two kept messages show as seq gaps (bus losses add to them)
    assert state.lost > 0, state


def test_a_cut_short_file_is_read_up_to_its_last_complete_chunk(recording, tmp_path):
    full = read_mcap(recording.path)
    raw = recording.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: int(len(raw) * 0.7)])
    partial = read_mcap(cut)
    n_full, n_cut = len(full[K.driver_state]), len(partial.get(K.driver_state, []))
    assert 0 < n_cut < n_full
    assert partial[K.driver_state] == full[K.driver_state][:n_cut]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file")
    with pytest.raises(ConfigError, match="not a readable MCAP"):
        read_mcap(junk)
    with pytest.raises(ConfigError, match="no such recording"):
        read_mcap(tmp_path / "missing.mcap")


def test_recorder_refuses_bad_paths_and_options(tmp_path):
    existing = tmp_path / "x.mcap"
    existing.write_bytes(b"")
    with pytest.raises(ConfigError, match="exists"):
        Recorder(existing)
    Recorder(existing, overwrite=True)  # explicit overwrite is fine
    with pytest.raises(ConfigError, match="does not exist"):
        Recorder(tmp_path / "no" / "x.mcap")
    with pytest.raises(ConfigError, match="directory"):
        Recorder(tmp_path)
    with pytest.raises(ConfigError, match="compression"):
        Recorder(None, compression="gzip")
    with pytest.raises(ConfigError, match="queue_size"):
        Recorder(None, queue_size=0)
    with pytest.raises(ConfigError, match="invalid key expression"):
        Recorder(None, keys=["iiwa//state"])
    # overlapping subscriptions would deliver every message twice: the covered one goes
    rec = Recorder(None, keys=[K.events_of("supervisor"), K.events, K.driver_state, K.events])
    assert rec.watched == [K.events, K.driver_state]


def test_json_schema_describes_every_message_type_and_validates_its_json():
    for tag, cls in P.MESSAGE_TYPES.items():
        doc = json_schema(cls)
        _foxglove_accepts(doc, tag)
        assert doc["title"] == tag and doc["properties"]["_t"] == {"type": "string",
                                                                    "const": tag}
        assert set(doc["properties"]) == {f.name for f in dataclasses.fields(cls)} | {"_t"}
        json.dumps(doc)  # serialisable
    state = json_schema(P.DriverState)["properties"]
    assert state["q"] == {"type": "array", "items": {"type": "number"}, "minItems": 7,
                          "maxItems": 7, **{}}
    assert state["status"]["enum"] == [s.value for s in P.DriverStatus]
    assert state["seq"]["type"] == "integer" and state["seq"]["minimum"] == 0
    ctl = json_schema(P.GeneratorControl)
    assert ctl["properties"]["goal"] == {"type": "array", "items": {"type": "number"}}
    assert "goal" not in ctl["required"] and "op" in ctl["required"]
    msg = P.GeneratorControl(op=P.GeneratorOp.LOAD, name="reach", goal=np.ones(3),
                             primitive={"w": np.arange(6.0).reshape(2, 3), "n": [1, None]})
    written = {k: v for k, v in P.to_jsonable(msg).items() if v is not None}  # as recorded
    _check(written, ctl)
    with pytest.raises(AssertionError):  # the check can fail: a wrong length is caught
        _check(written | {"stiffness": [1.0, 2.0]}, ctl)
    with pytest.raises(ProtocolError, match="not a protocol message"):
        json_schema(dict)


def test_samples_arriving_after_close_are_not_counted(tmp_path):
    # callbacks can still run while a bus closes: after close() they must not leave counted,
    # never written messages behind (a closing bus once left 7 "queued" after close)
    rec = Recorder(tmp_path / "late.mcap", ns=NS)
    st = rec.close()
    rec._on_alive("driver", True)
    after = rec.stats()
    assert (after.received, after.queued) == (st.received, st.queued) == (0, 0)


def test_the_record_package_keeps_the_names_the_module_had():
    import cdmp.record as record

    names = {"BAD_TOPIC", "Liveliness", "TopicStats", "RecorderStats", "Recorder", "Progress",
             "default_keys", "json_schema", "read_mcap"}
    assert set(record.__all__) == names
    assert all(getattr(record, n) is not None for n in names)

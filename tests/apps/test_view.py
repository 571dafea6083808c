"""cdmp view's command line: the repository's layout is the generated one and names the
channels the view serves; bad options and files are refused with an error that names them."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from pathlib import Path

import pytest
from foxglove_client import FoxgloveClient
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from cdmp.apps import view
from cdmp.apps.view_layout import layout
from cdmp.errors import ConfigError
from cdmp.record.scene import SCHEMAS, TOPICS

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "cdmp.layout.json"


def test_the_repository_layout_is_the_generated_one_and_uses_the_served_topics(capsys):
    assert view.main(["--layout"]) == 0
    assert capsys.readouterr().out == LAYOUT.read_text() == layout()
    doc = json.loads(LAYOUT.read_text())
    text = json.dumps(doc)
    used = {t for t in SCHEMAS if f'"{t}' in text}
    assert {TOPICS.description, TOPICS.tcp_measured, TOPICS.tcp_commanded, TOPICS.wrench,
            TOPICS.obstacles, TOPICS.log, TOPICS.joints, TOPICS.generator,
            TOPICS.contact} <= used
    urdf = doc["content"]["items"][0]["content"]["config"]["layers"]["urdf"]
    assert (urdf["layerId"], urdf["sourceType"], urdf["topic"]) == \
        ("foxglove.Urdf", "topic", TOPICS.description)


@pytest.mark.parametrize("argv, match", [
    (["--rate", "0.5"], r"--rate 0.5 Hz out of range"),
    (["--port", "70000"], r"--port 70000 out of range"),
    (["--speed", "0"], r"--speed 0.0 out of range"),
    (["--duration", "-1"], r"--duration must be a positive"),
    (["--nice", "20"], r"--nice 20 out of range"),
    (["--nice", "-1"], r"--nice -1 out of range"),
])
def test_bad_options_are_refused_by_name(argv, match):
    # (in this process: --nice 0 keeps the test process's niceness where it is)
    with pytest.raises(ConfigError, match=match):
        view.main(["--nice", "0", *argv])


def test_a_replay_of_a_missing_or_non_mcap_file_is_refused(tmp_path):
    stop = threading.Event()
    with pytest.raises(ConfigError, match="no such recording"):
        view.replay(tmp_path / "none.mcap", host="127.0.0.1", port=0, speed=1.0, stop=stop)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ConfigError, match="not a readable MCAP file"):
        view.replay(bad, host="127.0.0.1", port=0, speed=1.0, stop=stop)


def test_a_port_in_use_is_refused_by_name():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        viewer = view.Viewer(host="127.0.0.1", port=port)
        with pytest.raises(ConfigError, match=f"cannot serve on 127.0.0.1:{port}"):
            viewer.open()
        viewer.close()


def test_an_ingress_rate_that_is_not_positive_is_refused():
    from cdmp.bus import Bus
    from cdmp.errors import BusError

    with pytest.raises(BusError, match="ingress rate of 'iiwa/driver/state' must be"):
        Bus(None, ingress_hz={"iiwa/driver/state": 0.0})


@pytest.mark.parametrize("bad", [
    [1, 2, 3], "box", {"shape": "box", "size": [0.1, 0.1], "pos": [0, 0]},
    {"shape": "box", "size": "big", "pos": [0, 0, 0]},
    {"shape": "box", "size": [0.1, float("nan"), 0.1], "pos": [0, 0, 0]},
    {"shape": "sphere", "size": [0.1, 0.1, 0.1], "pos": [0, 0, 0]},
    {"shape": "box", "size": [0.1, 0.1, -0.1], "pos": [0, 0, 0]},
    {"shape": "box", "size": [0.1, 0.1, 0.1], "pos": [0, 0, 0], "quat": [1, 0, 0]},
    {"shape": "box", "size": [True, 0.1, 0.1], "pos": [0, 0, 0]},
    {"shape": "box", "size": [0.1, 0.1], "pos": [0, 0, 0]},
    {"shape": "cylinder", "size": [0.1, 0.1, 0.1], "pos": [0, 0, 0]},
])
def test_a_malformed_obstacle_from_a_peer_is_refused_not_drawn(bad):
    """What a peer answers on <ns>/sim/obstacle is checked before the scene draws it (a
    malformed entry used to end the viewer)."""
    assert not view._obstacle_ok(bad)
    good = {"shape": "cylinder", "size": [0.05, 0.1], "pos": [0.5, 0.0, 0.2],
            "quat": [1, 0, 0, 0]}
    assert view._obstacle_ok(good) and view._obstacle_ok({"shape": "box", "size": [0.1] * 3,
                                                          "pos": [0, 0, 0]})


def test_a_non_finite_number_is_refused_by_every_json_channel_and_text_is_not_mistaken():
    """The plots are encoded by msgspec (NaN would become null): a null in them is refused,
    as json refuses a NaN in the others; the word in a log line is just text."""
    for topic in (TOPICS.joints, TOPICS.contact, TOPICS.generator, TOPICS.log):
        with pytest.raises(ValueError):
            view._dumps(topic, {"q": [0.1, float("nan")], "force": float("inf")})
    assert json.loads(view._dumps(TOPICS.joints, {"q": [0.1, -2e-300], "seq": 3})) == {
        "q": [0.1, -2e-300], "seq": 3}
    assert b"null" in view._dumps(TOPICS.log, {"message": "a null pointer", "level": 2})


# ---------------------------------------------------------------------- replay
N_TICKS = 40  # messages of the ticking channel, 10 ms apart
T0_NS = 1_700_000_000_000_000_000


def write_recording(path: Path, *, chunk_size: int = 1 << 20) -> None:
    """A recording as the recorder writes one: a one-off description first, then ticks."""
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=chunk_size, compression=CompressionType.NONE)
        w.start()
        schema = w.register_schema("tick", "jsonschema", b'{"type": "object"}')
        desc = w.register_channel("/robot_description", "json", schema)
        tick = w.register_channel("/tick", "json", schema)
        w.add_message(desc, T0_NS, b'{"data": "urdf"}', T0_NS)
        for i in range(N_TICKS):
            t = T0_NS + (i + 1) * 10_000_000
            w.add_message(tick, t, json.dumps({"i": i, "pad": "x" * 200}).encode(), t)
        w.finish()


class Replaying:
    """``view.replay`` on a thread, serving on a free port of 127.0.0.1."""

    def __init__(self, path: Path, **kw) -> None:
        self.stop = threading.Event()
        ports: list[int] = []
        self.out: dict = {}
        self.thread = threading.Thread(target=lambda: self.out.update(view.replay(
            path, host="127.0.0.1", port=0, speed=kw.pop("speed", 2.0), stop=self.stop,
            ready=ports.append, **kw)), daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not ports and self.thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ports, "the replay did not serve"
        self.url = f"ws://127.0.0.1:{ports[0]}"

    def close(self) -> dict:
        self.stop.set()
        self.thread.join(20)
        assert not self.thread.is_alive()
        return self.out


def test_a_replay_waits_for_a_late_client_and_serves_it_every_channel_from_the_start(tmp_path):
    path = tmp_path / "run.mcap"
    write_recording(path)
    rep = Replaying(path, settle=2.0)  # (2 s: a wide margin over the client's 0.1 s below)
    try:
        time.sleep(1.0)  # the client comes late: longer than the recording itself (0.2 s)
        with FoxgloveClient(rep.url) as fox:
            fox.subscribe("/tick")
            time.sleep(0.1)  # and subscribes panel by panel, as Foxglove's app does
            fox.subscribe("/robot_description")
            got = fox.collect(lambda r: sum(m.topic == "/tick" for m in r) >= N_TICKS, 30)
    finally:
        out = rep.close()
    ticks = [m.json()["i"] for m in got if m.topic == "/tick"]
    assert ticks == list(range(N_TICKS))
    assert [m.json() for m in got if m.topic == "/robot_description"] == [{"data": "urdf"}]
    assert out == {"sent": N_TICKS + 1, "channels": 2}


def test_a_recording_cut_short_is_replayed_up_to_where_it_ends(tmp_path):
    whole = tmp_path / "whole.mcap"
    write_recording(whole, chunk_size=1024)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 6 // 10])  # the recorder killed: no footer, no summary
    rep = Replaying(cut, speed=4.0)
    try:
        with FoxgloveClient(rep.url) as fox:
            fox.subscribe("/tick", "/robot_description")
            fox.collect(lambda r: any(m.topic == "/tick" for m in r), 30)
            rep.thread.join(30)  # the replay ends where the file does
            # (the server closes at the end, or nothing more comes)
            with contextlib.suppress(AssertionError, TimeoutError):
                fox.collect(lambda r: False, 1.0)
            got = fox.received
    finally:
        out = rep.close()
    ticks = [m.json()["i"] for m in got if m.topic == "/tick"]
    assert 5 <= len(ticks) < N_TICKS and ticks == list(range(len(ticks)))
    assert out["sent"] == len(ticks) + 1 and out["channels"] == 2


def test_a_replay_stopped_while_it_waits_for_a_client_sends_nothing(tmp_path):
    path = tmp_path / "run.mcap"
    write_recording(path)
    rep = Replaying(path)
    time.sleep(0.2)
    assert rep.close() == {"sent": 0, "channels": 2}


@pytest.mark.parametrize("data", [b"", b"\x89MCAP0\r\n", b"\x89MCAP0\r\n" + bytes(30)])
def test_a_replay_of_a_file_too_short_to_be_a_recording_is_refused(tmp_path, data):
    bad = tmp_path / "short.mcap"
    bad.write_bytes(data)
    with pytest.raises(ConfigError, match="not a readable MCAP file|holds no channel"):
        view.replay(bad, host="127.0.0.1", port=0, speed=1.0, stop=threading.Event())

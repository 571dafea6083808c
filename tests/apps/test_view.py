"""cdmp view's command line: the repository's layout is the generated one and names the
channels the view serves; bad options and files are refused with an error that names them."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import pytest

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

"""The secure profile: mutual TLS and access control at a real ``cdmp router``.

Throwaway certificates come from ``cdmp certs`` (run as a user runs it); the router runs
a rendered ``cdmp/profiles/secure-router.json5``. Shown: a session without a certificate of the
cell's CA cannot connect; an authenticated session that is not the generator cannot publish
commands (its puts are dropped at the router, silently) and one that is not the supervisor
cannot control the generator; the whole system still works with its own certificates."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from support import latest_state, wait_for

from cdmp.apps.cell import Cell as OperatorCell
from cdmp.bus import ROLE_PORT_OFFSET, Bus
from cdmp.errors import BusError
from cdmp.protocol import DriverStatus, GeneratorControl, GeneratorOp, Mode

pytest.importorskip("cryptography", reason="cdmp certs needs the cryptography package")

pytestmark = pytest.mark.scenario

CERTS = (sys.executable, "-m", "cdmp.apps.cli", "certs")
ROLES = ("driver", "generator", "supervisor", "library", "operator")


class Cell:
    """Certificates, rendered configs and a running secure router."""

    def __init__(self, tmp_path: Path, port: int) -> None:
        self.tmp_path = tmp_path
        self.port = port
        self.tls = tmp_path / "tls"
        self.configs = tmp_path / "zenoh"
        self._copies = 0

    def make(self, tls: Path, configs: Path, *names: str) -> None:
        argv = [*CERTS, str(tls), "--configs", str(configs),
                "--endpoint", f"tls/localhost:{self.port}",
                "--listen", f"tls/127.0.0.1:{self.port}"]
        for n in names:
            argv += ["--name", n]
        subprocess.run(argv, check=True, timeout=30, capture_output=True)

    def config(self, name: str, *, timeout_ms: int = 10_000, configs: Path | None = None,
               **tls_overrides) -> Path:
        """A test copy of a rendered client config that gives up connecting after
        ``timeout_ms`` (a process waits for the router forever; a test must not)."""
        cfg = zenoh.Config.from_file(str((configs or self.configs) / f"{name}.json5"))
        cfg.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms}))
        for key, value in tls_overrides.items():
            cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
        self._copies += 1
        path = self.tmp_path / f"test-{self._copies}-{name}.json5"
        path.write_text(str(cfg))
        return path


@pytest.fixture
def cell(procs, tmp_path) -> Cell:
    c = Cell(tmp_path, procs.port + ROLE_PORT_OFFSET["router"])
    c.make(c.tls, c.configs, *ROLES, "mallory")  # mallory: signed by the CA, in no policy
    procs.start("router", "router", "--config", str(c.configs / "router.json5"))
    wait_for(lambda: "ready" in procs.log("router") or procs.procs["router"].poll() is not None,
             20, "the secure router to listen", show=lambda: procs.log("router"))
    assert procs.procs["router"].poll() is None, procs.log("router")
    return c


@contextlib.contextmanager
def session(path: Path):
    s = zenoh.open(zenoh.Config.from_file(str(path)))
    try:
        yield s
    finally:
        s.close()


class Inbox:
    """Payloads a subscriber received (the callback only stores)."""

    def __init__(self) -> None:
        self.items: list[bytes] = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append(sample.payload.to_bytes())

    def seen(self) -> list[bytes]:
        with self.lock:
            return list(self.items)


def test_session_without_a_cell_certificate_cannot_connect(cell):
    # no client certificate at all (mutual TLS is required by the router)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(zenoh.Config.from_file(str(cell.config(
            "operator", timeout_ms=2000, connect_certificate=None, connect_private_key=None))))
    # a well-formed certificate from another CA, with a cell common name
    other = cell.tmp_path / "other"
    cell.make(other / "tls", other / "zenoh", "generator")
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(zenoh.Config.from_file(str(cell.config(
            "generator", timeout_ms=2000, configs=other / "zenoh"))))
    # plain TCP to the TLS port
    plain = zenoh.Config()
    plain.insert_json5("mode", json.dumps("client"))
    plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{cell.port}"]))
    plain.insert_json5("connect/timeout_ms", json.dumps({"client": 2000}))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(plain)
    # while the cell's own certificate connects
    with session(cell.config("operator")) as s:
        wait_for(lambda: list(s.info.routers_zid()), 5, "the operator's link to the router")


def test_only_the_generator_certificate_may_publish_commands(cell):
    key = "iiwa/driver/command"
    with contextlib.ExitStack() as stack:
        driver, generator, supervisor, operator, mallory, library = (
            stack.enter_context(session(cell.config(n)))
            for n in ("driver", "generator", "supervisor", "operator", "mallory", "library"))
        commands, states = Inbox(), Inbox()
        stack.callback(driver.declare_subscriber(key, commands).undeclare)
        # (a session's own puts reach its own subscribers without the router: observe the
        # state from a session that forges nothing)
        stack.callback(library.declare_subscriber("iiwa/driver/state", states).undeclare)
        # the generator's commands reach the driver (retry until the subscription is known)
        wait_for(lambda: generator.put(key, b"generator") or b"generator" in commands.seen(),
                 10, "the generator's command at the driver", every=0.1)
        # the others are connected and authenticated: their subscriptions are served
        wait_for(lambda: driver.put("iiwa/driver/state", b"state") or states.seen(), 10,
                 "the driver's state at the library", every=0.1)
        at_operator, at_mallory = Inbox(), Inbox()
        stack.callback(operator.declare_subscriber("iiwa/driver/state", at_operator).undeclare)
        stack.callback(mallory.declare_subscriber("iiwa/driver/state", at_mallory).undeclare)
        wait_for(lambda: driver.put("iiwa/driver/state", b"state") or at_operator.seen(), 10,
                 "the driver's state at the operator", every=0.1)
        for who, s in (("operator", operator), ("supervisor", supervisor),
                       ("mallory", mallory)):
            for _ in range(20):
                s.put(key, who.encode())  # no error: the router drops it silently
            s.put("iiwa/driver/state", b"forged by " + who.encode())
        driver.put("iiwa/driver/state", b"state")
        generator.put(key, b"after")
        wait_for(lambda: b"after" in commands.seen(), 10, "the generator's last command")
        time.sleep(0.5)  # anything the router had let through would be here by now
        assert set(commands.seen()) == {b"generator", b"after"}
        assert set(states.seen()) == {b"state"}
        # mallory (signed by the cell's CA, but in no policy) may not even subscribe
        assert b"state" not in at_mallory.seen()


def test_only_the_supervisor_certificate_may_control_the_generator(cell):
    served: list[GeneratorOp] = []

    def handler(req: GeneratorControl) -> dict:
        served.append(req.op)
        return {"state": "IDLE"}

    with contextlib.ExitStack() as stack:
        gen = stack.enter_context(Bus("generator", config=cell.config("generator")))
        gen.serve(gen.keys.generator_control, GeneratorControl, handler, {})
        sup = stack.enter_context(Bus(None, config=cell.config("supervisor")))
        op = stack.enter_context(Bus(None, config=cell.config("operator")))
        request = GeneratorControl(op=GeneratorOp.STATUS, stamp=time.time())

        def supervisor_answered():
            try:
                return sup.request(sup.keys.generator_control, request, timeout=1.0)
            except BusError:
                return None

        reply = wait_for(supervisor_answered, 10, "the generator's answer to the supervisor",
                         every=0.1)
        assert reply.ok and reply.data == {"state": "IDLE"}
        n = len(served)
        # authenticated, but not the supervisor: the router drops the query, nobody answers
        t0 = time.monotonic()
        with pytest.raises(BusError, match="no answer"):
            op.request(op.keys.generator_control, request, timeout=2.0)
        assert time.monotonic() - t0 < 3.0
        # and the operator cannot stand in for the generator either
        fake: list[GeneratorOp] = []
        op.serve(op.keys.generator_control, GeneratorControl,
                 lambda req: fake.append(req.op) or {"state": "FAKE"}, {})
        time.sleep(0.3)
        replies = [sup.request(sup.keys.generator_control, request, timeout=2.0)
                   for _ in range(3)]
        assert all(r.data == {"state": "IDLE"} for r in replies)
        assert not fake
        assert len(served) == n + 3, "a query the router should have dropped was served"


def test_whole_system_runs_with_its_own_certificates(cell, procs):
    argv = {"driver": ["driver", "{zenoh}", "sim", "--lockstep"],
            "generator": ["generator", "{zenoh}"],
            "library": ["library", "serve", "--root", str(cell.tmp_path / "lib"), "{zenoh}"],
            "supervisor": ["supervisor", "{zenoh}"]}
    for role, args in argv.items():  # driver first, supervisor last, as deploy/ orders them
        zenoh_args = ["--zenoh-config", str(cell.configs / f"{role}.json5")]
        i = args.index("{zenoh}")
        procs.start(role, *args[:i], *zenoh_args, *args[i + 1:])
    with Bus(None, config=cell.config("operator")) as bus:
        op = OperatorCell.attach(bus=bus, ready_timeout=None)
        states = bus.latest(bus.keys.driver_state)
        op.wait_ready(timeout=50)  # liveliness of all four, supervisor queries, driver state
        op.mode(Mode.HAND_GUIDANCE)  # the supervisor controls the generator
        wait_for(lambda: op.summary()["generator"] == "FOLLOW", 10,
                 "the generator to follow the hand", every=0.1)
        op.mode(Mode.IDLE)
        assert op.wait_mode(Mode.IDLE, timeout=10).mode is Mode.IDLE
        s = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                     and s, 10, "the driver commanding")
        assert s.counters.get("rejected", 0) == 0

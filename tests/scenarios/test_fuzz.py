"""Bad input on every subscribed topic and every queryable (issue 8), against the real
processes on a real Zenoh bus: thousands of generated cases (``tests/_lib/fuzzcases.py``,
reproducible from ``CDMP_FUZZ_SEED``). None reaches the robot, every process keeps running and
answering, every bad payload is counted by its receiver, every bad query gets an error Reply
naming the problem, the library is untouched, and afterwards the system still runs a
primitive to its goal.

Phases (each topic gets a moment when only fuzz is on it, so the counts can be exact):

0a. a lockstep driver on a bus of its own, with no generator: of the bad commands not one is
    accepted and ``rejected + superseded`` (a latest-value slot overwritten before a cycle
    read it) grows by exactly the number sent; every guard reason shows up.
0. library, supervisor and generator, no driver yet: ``driver/state`` carries only fuzz, so
   what the generator and the supervisor count as bad or superseded is what they received:
   never more than was sent, and short only by what the bus did not deliver;
   ``generator/status`` (every status is decoded by the supervisor) the same as bad;
   ``driver/info`` as ``driver/state`` (bad or superseded), and the supervisor still knows no
   driver capabilities.
1. the lockstep driver joins and the generator commands it: fuzz on ``driver/command`` in the
   middle of that traffic. A decodable fuzz command carries a seq at or above
   ``FUZZ_SEQ_BASE``, so accepting one would show in ``last_command_seq``; the robot must not
   move; ``accepted + rejected + superseded - last_command_seq`` (what the driver received
   beyond the generator's own seq range) may never exceed the fuzz sent (generator commands
   dropped by their publisher make it fall a little short).
2. every queryable (the list is checked against what answers ``<ns>/**``): protocol-level
   garbage must get the exact decode error; well-formed bad requests an error matching the
   case; the per-process service counters must account for each one.
3. liveliness tokens with odd names; then everything is still alive, answers, the library
   lists and reads back identical, the robot has not moved, and a primitive runs to its goal.
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import re
import signal
import socket
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from fuzzcases import (
    FUZZ_SEQ_BASE,
    Case,
    base_seed,
    driver_cases,
    generator_cases,
    library_cases,
    protocol_cases,
    rng_for,
    supervisor_cases,
)
from support import request_ok, request_until_up, wait_for

from cdmp.apps.cell import Cell
from cdmp.bus import Bus
from cdmp.errors import ProtocolError
from cdmp.protocol import (
    ClockMode,
    DriverInfo,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    JointCommand,
    LibraryRequest,
    Mode,
    ProcessStats,
    Reply,
    SimRequest,
    SupervisorRequest,
    SupervisorStatus,
    decode,
    encode,
)
from cdmp.robot import iiwa14
from controller.process import OPS as SUPERVISOR_OPS
from drivers.mujoco.driver import SIM_OPS
from generator import fit
from library.service import LibraryService
from library.store import KINDS

pytestmark = pytest.mark.scenario

ROOT = Path(__file__).resolve().parents[2]
DRIVER_OPS = ("gripper", "clear_fault", "loop_stats")  # drivers/runtime.py DriverRuntime.run
N_STATE = 800  # bad DriverStates (plus the huge ones)
N_STATUS = 400  # bad GeneratorStatus
N_INFO = 200  # bad DriverInfo
N_COMMAND = 900  # bad JointCommands at protocol level, plus the guard cases
N_QUERY = 40  # protocol-level cases per queryable (plus its semantic ones)
SWING = np.array([0.15, -0.1, 0.1, 0.15, 0.0, 0.1, 0.0])  # the final run [rad]

# which process module subscribes to what (Keys attribute names; "alive" = liveliness)
SUBSCRIPTIONS = {
    "drivers/runtime.py": {"driver_command"},
    "generator/process.py": {"driver_state", "alive"},
    # the supervisor: the decimated state always, every state in hand guidance (the recording
    # path, decoded and counted by the same code as the decimated one)
    "controller/process.py": {"driver_state", "driver_state_slow", "generator_status",
                              "driver_info", "alive"},
    "library/service.py": set(),
}


# ------------------------------------------------------------------------------- helpers


def _decoded(latest, cls):
    """The newest payload of a subscription as ``cls``, or None (none yet, or fuzz)."""
    payload = latest.peek()
    if payload is None:
        return None
    try:
        return decode(payload, cls)
    except ProtocolError:
        return None


def _counters(latest, cls) -> dict | None:
    msg = _decoded(latest, cls)
    return None if msg is None else dict(msg.counters)


def _delta(now: dict, before: dict, *keys: str) -> int:
    return sum(now.get(k, 0) - before.get(k, 0) for k in keys)


class _Both:
    """Two publishers as one: each payload goes to both keys."""

    def __init__(self, *pubs) -> None:
        self.pubs = pubs

    def put(self, payload: bytes) -> None:
        for pub in self.pubs:
            pub.put(payload)


def _put_all(pub, cases: list[Case], pace: float = 0.001) -> None:
    for case in cases:
        pub.put(case.payload)
        time.sleep(0.3 if len(case.payload) > 1_000_000 else pace)


def _prime(pub, counted, what: str) -> None:
    """Publish one bad payload (a lone msgpack ``nil``) every 50 ms until ``counted()`` says
    each receiver counted one: the route to every subscriber is up, so no fuzz case after
    this is published before a receiver is known. Then let the counts settle."""
    def again():
        pub.put(b"\xc0")
        time.sleep(0.05)
        return counted()

    wait_for(again, 30, f"{what} to count a first bad payload")
    time.sleep(0.6)


def _count(read, base: dict, keys: tuple[str, ...], n: int) -> tuple[int, dict]:
    """How many of ``n`` payloads a receiver counted (the delta of ``keys`` over ``base``):
    waits up to 30 s for all ``n``, then a moment more (the count must not go past ``n``)."""
    deadline = time.monotonic() + 30.0
    while True:
        c = read() or base
        if _delta(c, base, *keys) >= n or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    time.sleep(0.5)
    c = read() or c
    return _delta(c, base, *keys), c


def _subscribed() -> dict[str, set[str]]:
    """What each process module subscribes to, read from its source: the Keys attribute
    named in every ``.latest(...)`` / ``.subscribe(...)`` / ``declare_subscriber(...)`` call,
    and ``alive`` for ``watch_alive``."""
    found: dict[str, set[str]] = {}
    for module in SUBSCRIPTIONS:
        names = found.setdefault(module, set())
        for node in ast.walk(ast.parse((ROOT / module).read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            if node.func.attr == "watch_alive":
                names.add("alive")
            elif node.func.attr in ("latest", "subscribe", "declare_subscriber"):
                names.add(ast.unparse(node.args[0]).split(".")[-1])
    return found


def _ask(bus: Bus, key: str, cases: list[Case], *, batch: int = 4) -> list[str]:
    """Send every case to ``key`` (a few in flight at once) and return the failures: no
    answer, an ok answer, or an error that does not name the problem."""
    failures = []
    for i in range(0, len(cases), batch):
        chunk = cases[i:i + batch]
        pending = [bus.session.get(key, payload=c.payload, timeout=30.0) for c in chunk]
        for case, replies in zip(chunk, pending, strict=True):
            reply = None
            for r in replies:
                if r.ok is not None:
                    reply = decode(r.ok.payload, Reply)
                    break
            where = f"{key} [{case.kind}]"
            if reply is None:
                failures.append(f"{where}: no answer (timeout)")
            elif reply.ok:
                failures.append(f"{where}: accepted: {str(reply.data)[:120]}")
            elif case.kind.startswith("proto:"):
                if not reply.error.startswith(case.expect[:2000]):
                    failures.append(f"{where}: error {reply.error[:160]!r}, expected "
                                    f"{case.expect[:160]!r}")
            elif reply.error.startswith("internal error") or not re.search(
                case.expect, reply.error
            ):
                failures.append(f"{where}: error {reply.error[:200]!r} does not match "
                                f"{case.expect!r}")
    return failures


def _proto(template, n: int, target: str, huge: bool = False) -> list[Case]:
    return [Case(f"proto:{c.kind}", c.payload, c.expect)
            for c in protocol_cases(template, n, rng_for(target), huge=huge)]


def _command_cases(q0: np.ndarray, target: str) -> list[Case]:
    """Bad JointCommands: protocol-level ones (seq at FUZZ_SEQ_BASE) and decodable ones the
    guard must refuse (joint limit, jump, damping, torque, stale seq)."""
    command = JointCommand(seq=FUZZ_SEQ_BASE, stamp=time.time(), q_des=q0,
                           stiffness=np.full(7, 300.0), damping_ratio=np.full(7, 0.9))
    cases = _proto(command, N_COMMAND, target, huge=True)
    k, d = np.full(7, 300.0), np.full(7, 0.9)
    for i in range(40):
        over = q0.copy()
        j = i % 7
        over[j] = iiwa14.Q_MAX[j] + 0.02
        seq = FUZZ_SEQ_BASE + 10_000 + 5 * i
        for kind, c in (
            ("joint_limit", JointCommand(seq=seq, stamp=time.time(), q_des=over, stiffness=k,
                                         damping_ratio=d)),
            ("step", JointCommand(seq=seq + 1, stamp=time.time(), q_des=q0 + 0.3, stiffness=k,
                                  damping_ratio=d)),
            ("damping", JointCommand(seq=seq + 2, stamp=time.time(), q_des=q0, stiffness=k,
                                     damping_ratio=np.full(7, 0.05))),
            ("torque", JointCommand(seq=seq + 3, stamp=time.time(), q_des=q0, stiffness=k,
                                    damping_ratio=d, tau_ff=np.full(7, 300.0))),
            ("stale", JointCommand(seq=i, stamp=time.time(), q_des=q0, stiffness=k,
                                   damping_ratio=d)),
        ):
            cases.append(Case(f"guard:{kind}", encode(c), kind))
    return cases


def _isolated_configs(tmp_path: Path, bus_port: int) -> tuple[Path, Path]:
    """Zenoh configs of a bus of its own: one listening process and one client. Its port is
    past the role ports of this test's base (bases are 8 apart, roles use the first 5), so
    no process of this or another test connects to it."""
    port = bus_port + 6
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", port))  # free (else the test fails here, saying so)
    rest = 'scouting: {multicast: {enabled: false}, gossip: {enabled: false}}'
    conn = ('exit_on_failure: {peer: false, client: false}, timeout_ms: {peer: -1, client: -1}, '
            'retry: {period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}')
    server, client = tmp_path / "isolated-driver.json5", tmp_path / "isolated-client.json5"
    server.write_text(f'{{mode: "peer", listen: {{endpoints: ["tcp/127.0.0.1:{port}"]}}, '
                      f'connect: {{endpoints: [], {conn}}}, {rest}}}')
    client.write_text(f'{{mode: "peer", listen: {{endpoints: []}}, '
                      f'connect: {{endpoints: ["tcp/127.0.0.1:{port}"], {conn}}}, {rest}}}')
    return server, client


def _library_snapshot(bus: Bus) -> dict:
    listed = request_ok(bus, bus.keys.library("list"), LibraryRequest(op="list"))
    out = {"broken": listed["broken"], "entries": {}}
    for e in listed["entries"]:
        got = request_ok(bus, bus.keys.library("get"),
                         LibraryRequest(op="get", kind=e["kind"], name=e["name"]), timeout=10)
        body = hashlib.sha256(msgpack.packb(got["body"], default=_nd_bytes)).hexdigest()
        out["entries"][(e["kind"], e["name"])] = (e["checksum"], e["created"], body)
    return out


def _nd_bytes(v):
    if isinstance(v, np.ndarray):
        return v.tobytes()
    raise TypeError(type(v).__name__)


# ------------------------------------------------------------------------------- the test


def test_bad_input_everywhere_is_refused_counted_and_never_reaches_the_robot(
    procs, client, tmp_path
):
    seed = base_seed()
    keys = client.keys
    print(f"fuzz seed {seed} (set CDMP_FUZZ_SEED to reproduce another)")

    # every subscription of every process is one this test fuzzes
    assert _subscribed() == SUBSCRIPTIONS, "a process subscribes to a topic this test misses"

    lib_root = tmp_path / "library"  # (these start up while phase 0a runs)
    procs.start("library", "library", "serve", "--root", str(lib_root))
    procs.start("supervisor", "supervisor")
    procs.start("generator", "generator")

    # ---- phase 0a: a driver on a bus of its own, nothing else commanding it: every bad
    # command is rejected or superseded, none accepted, the robot holds still
    server_cfg, client_cfg = _isolated_configs(tmp_path, procs.port)
    procs.start("isolated-driver", "driver", "--zenoh-config", str(server_cfg), "sim",
                "--lockstep")
    with Bus(None, config=str(client_cfg)) as iso:
        iso_states = iso.latest(keys.driver_state)
        first = wait_for(lambda: _decoded(iso_states, DriverState), 90, "the isolated driver")
        pub = iso.event_publisher(keys.driver_command)
        _prime(pub, lambda: _delta(_decoded(iso_states, DriverState).counters, first.counters,
                                   "rejected") > 0, "the isolated driver")
        # one good command first, so that a low seq is stale (then the watchdog holds)
        pub.put(encode(JointCommand(seq=100, stamp=time.time(), q_des=np.array(first.q_cmd),
                                    stiffness=np.full(7, 300.0), damping_ratio=np.full(7, 0.9))))
        i0 = wait_for(lambda: (s := _decoded(iso_states, DriverState)) and (
            s.last_command_seq == 100) and s, 10, "the isolated driver's first command")
        iso_cases = _command_cases(np.array(i0.q_cmd), "isolated/driver/command")
        _put_all(pub, iso_cases)
        i1 = wait_for(lambda: (s := _decoded(iso_states, DriverState)) and _delta(
            s.counters, i0.counters, "rejected", "superseded") >= len(iso_cases) and s, 30,
            f"the isolated driver to count {len(iso_cases)} bad commands",
            show=lambda: _decoded(iso_states, DriverState).counters)
        time.sleep(0.2)  # nothing more may arrive
        i1 = _decoded(iso_states, DriverState)
        assert _delta(i1.counters, i0.counters, "rejected", "superseded") == len(iso_cases)
        assert _delta(i1.counters, i0.counters, "accepted") == 0
        assert i1.last_command_seq == 100, i1.reason
        iso_rejected = {k: _delta(i1.counters, i0.counters, k) for k in i1.counters
                        if k.startswith("rejected")}
        for reason in ("bad_payload", "joint_limit", "damping", "torque", "stale"):
            assert iso_rejected.get(f"rejected_{reason}", 0) > 0, (reason, iso_rejected)
        assert iso_rejected.get("rejected_step", 0) + iso_rejected.get(
            "rejected_far_from_hold", 0) > 0, iso_rejected  # the jumps (in HOLD: far from it)
        drift = np.max(np.abs(np.array(i1.q) - np.array(i0.q)))
        assert drift < 1e-3, f"the isolated robot moved {drift * 1e3:.3f} mrad"
    procs.kill("isolated-driver", signal.SIGTERM)
    assert procs.procs.pop("isolated-driver").returncode == 0
    print(f"phase 0a: {len(iso_cases)} bad commands to an isolated driver: {iso_rejected}, "
          f"superseded {_delta(i1.counters, i0.counters, 'superseded')}")

    gen_status = client.latest(keys.generator_status)
    sup_status = client.latest(keys.supervisor_status)
    states = client.latest(keys.driver_state)
    stats = {p: client.latest(keys.telemetry(t)) for p, t in (
        ("driver", "driver"), ("generator", "generator_stats"), ("library", "library"))}
    with Bus(None) as fuzzer:  # a separate session: the client never sees its own fuzz
        request_until_up(fuzzer, keys.library("list"), LibraryRequest(op="list"), 60)
        # a process's token comes after its subscriptions: once the fuzzer sees the tokens, it
        # knows the subscribers, and no fuzz is published into the void
        wait_for(lambda: {"generator", "supervisor", "library"} <= fuzzer.alive_processes(1.0),
                 60, "the fuzzer to see every process")
        g0 = wait_for(lambda: _decoded(gen_status, GeneratorStatus), 60, "generator").counters
        s0 = wait_for(lambda: _decoded(sup_status, SupervisorStatus), 60, "supervisor").counters
        # the generator reads driver/state, the supervisor driver/state/slow: the same fuzz
        # goes to both, interleaved
        state_pub = _Both(fuzzer.event_publisher(keys.driver_state),
                          fuzzer.event_publisher(keys.driver_state_slow))
        _prime(state_pub, lambda: (g := _counters(gen_status, GeneratorStatus)) is not None and (
            s := _counters(sup_status, SupervisorStatus)) is not None and _delta(
            g, g0, "bad_state", "superseded_state") > 0 and _delta(
            s, s0, "bad_driver_state", "superseded_driver_state") > 0, "generator and supervisor")
        g0 = _counters(gen_status, GeneratorStatus)
        s0 = _counters(sup_status, SupervisorStatus)

        # ---- phase 0: driver/state and generator/status, nothing real on driver/state
        template = DriverState(
            seq=1, stamp=1.0, robot_time=0.0, q=iiwa14.Q_HOME, qd=np.zeros(7),
            tau_measured=np.zeros(7), tau_ext=np.zeros(7), wrench_tcp=np.zeros(6),
            tcp_pose=np.array([0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]), q_cmd=iiwa14.Q_HOME,
            last_command_seq=-1, status=DriverStatus.IDLE, clock=ClockMode.LOCKSTEP,
            driver="sim")
        state_cases = _proto(template, N_STATE, "driver/state", huge=True)
        _put_all(state_pub, state_cases)
        n = len(state_cases)
        # bad + superseded = what each receiver got (nothing valid is on the topic); it may
        # never exceed what was sent, and falls short only by payloads the bus never
        # delivered (seen: up to ~1.5 % on a loaded 2-core VM)
        got_g, g1 = _count(lambda: _counters(gen_status, GeneratorStatus), g0,
                           ("bad_state", "superseded_state"), n)
        got_s, s1 = _count(lambda: _counters(sup_status, SupervisorStatus), s0,
                           ("bad_driver_state", "superseded_driver_state"), n)
        assert 0.95 * n <= got_g <= n and 0.95 * n <= got_s <= n, (n, got_g, got_s, g1, s1)
        assert _delta(g1, g0, "bad_state") > 0 and _delta(s1, s0, "bad_driver_state") > 0
        status_template = GeneratorStatus(seq=1, stamp=1.0, state=GeneratorState.IDLE,
                                          message="fz", counters={"a": 1})
        status_cases = _proto(status_template, N_STATUS, "generator/status", huge=True)
        status_pub = fuzzer.event_publisher(keys.generator_status)
        _prime(status_pub, lambda: _delta(_counters(sup_status, SupervisorStatus) or s1, s1,
                                          "bad_generator_status") > 0, "the supervisor")
        s1 = _counters(sup_status, SupervisorStatus)
        _put_all(status_pub, status_cases)
        got_st, s2 = _count(lambda: _counters(sup_status, SupervisorStatus), s1,
                            ("bad_generator_status",), len(status_cases))
        assert 0.95 * len(status_cases) <= got_st <= len(status_cases), (got_st, s2)
        info_template = DriverInfo(seq=1, stamp=1.0, driver="sim",
                                   capabilities={"impedance": "fz"}, lacking={"gripper": "fz"},
                                   fixed_stiffness=np.full(7, 300.0))
        info_cases = _proto(info_template, N_INFO, "driver/info", huge=True)
        info_pub = fuzzer.event_publisher(keys.driver_info)
        _prime(info_pub, lambda: _delta(_counters(sup_status, SupervisorStatus) or s2, s2,
                                        "bad_driver_info") > 0, "the supervisor")
        s2 = _counters(sup_status, SupervisorStatus)
        _put_all(info_pub, info_cases)
        got_in, s3 = _count(lambda: _counters(sup_status, SupervisorStatus), s2,
                            ("bad_driver_info", "superseded_driver_info"), len(info_cases))
        assert 0.95 * len(info_cases) <= got_in <= len(info_cases), (got_in, s3)
        assert _delta(s3, s2, "bad_driver_info") > 0
        assert request_ok(fuzzer, keys.supervisor("status"), SupervisorRequest(
            op="status"))["driver"] is None  # no fuzz was taken for a driver's announcement
        print(f"phase 0: {n} bad driver states (generator counted {got_g}, supervisor "
              f"{got_s}), {len(status_cases)} bad generator statuses (counted {got_st}), "
              f"{len(info_cases)} bad driver infos (counted {got_in})")

        # ---- phase 1: the driver joins; fuzz its commands while the generator commands
        procs.start("driver", "driver", "sim", "--lockstep")
        wait_for(lambda: "driver" in fuzzer.alive_processes(1.0), 90, "the driver's token")
        st = wait_for(lambda: (s := _decoded(states, DriverState)) and (
            s.status is DriverStatus.COMMANDING and s.counters.get("accepted", 0) > 200) and s,
            90, "the lockstep loop to run", show=lambda: (
                _decoded(states, DriverState), _decoded(gen_status, GeneratorStatus),
                procs.log("driver")[-1500:], procs.log("generator")[-1500:]))
        wait_for(lambda: (s := _decoded(sup_status, SupervisorStatus)) and s.message == "ready"
                 and s, 30, "the supervisor to be ready",
                 show=lambda: _decoded(sup_status, SupervisorStatus))
        q0 = np.array(st.q_cmd)
        t = np.linspace(0.0, 1.5, 1501)
        prim = fit(t, q0 + (0.5 - 0.5 * np.cos(np.pi * t / 1.5))[:, None] * SWING,
                   n_kernels=30, groups={"joints": 7}).to_dict()
        for kind, name, body in (
            ("primitive", "fz-swing", {**prim, "meta": {"name": "fz-swing"}}),
            ("task", "fz-task", {"name": "fz-task", "steps": [
                {"kind": "primitive", "primitive": "fz-swing", "space": "joint"}]}),
            ("demo", "fz-demo", {"t": np.arange(3.0), "label": "fuzz"}),
        ):
            request_ok(client, keys.library("put"), LibraryRequest(
                op="put", kind=kind, name=name, body=body, label="fuzz"), timeout=10)
        library_before = _library_snapshot(client)
        passwd = Path("/etc/passwd").read_bytes()

        command_pub = fuzzer.event_publisher(keys.driver_command)
        before = _decoded(states, DriverState).counters
        _prime(command_pub, lambda: _delta(_decoded(states, DriverState).counters, before,
                                           "rejected") > 0, "the driver")
        c0 = wait_for(lambda: _decoded(states, DriverState), 5, "driver state")
        commands = _command_cases(q0, "driver/command")
        _put_all(command_pub, commands)

        def account(s: DriverState) -> int:
            c = s.counters
            return (c.get("accepted", 0) + c.get("rejected", 0) + c.get("superseded", 0)
                    - s.last_command_seq)

        # generator commands lost to their publisher's DROP congestion control (a few under
        # load) are in the seq range but never reached the driver, so the count can fall a
        # little short of the fuzz sent; it may never exceed it
        def settled():
            x = account(_decoded(states, DriverState)) - account(c0)
            time.sleep(0.5)
            s = _decoded(states, DriverState)
            return account(s) - account(c0) == x and x > 0 and s

        c1 = wait_for(settled, 30, "the driver's counts to settle")
        counted = account(c1) - account(c0)
        assert len(commands) // 2 < counted <= len(commands), (counted, len(commands))
        assert c1.last_command_seq < FUZZ_SEQ_BASE, "the driver accepted a fuzz command"
        accepted = _delta(c1.counters, c0.counters, "accepted")
        assert accepted <= c1.last_command_seq - c0.last_command_seq
        rejected = {k: _delta(c1.counters, c0.counters, k) for k in c1.counters
                    if k.startswith("rejected")}
        assert 0 < rejected["rejected"] <= len(commands), rejected
        assert rejected.get("rejected_bad_payload", 0) > 0, rejected
        assert set(k for k, v in rejected.items() if v) <= {
            "rejected", "rejected_bad_payload", "rejected_joint_limit", "rejected_step",
            "rejected_damping", "rejected_torque", "rejected_stale",
            "rejected_far_from_hold"}, rejected
        drift = np.max(np.abs(np.array(c1.q) - np.array(c0.q)))
        assert drift < 1e-3, f"the robot moved {drift * 1e3:.3f} mrad under command fuzz"
        print(f"phase 1: {len(commands)} bad commands ({counted} accounted), {rejected}, "
              f"superseded {_delta(c1.counters, c0.counters, 'superseded')}")

        # ---- phase 2: every queryable
        queryables = {
            "driver": [keys.sim(op) for op in SIM_OPS] + [keys.driver(op) for op in DRIVER_OPS],
            "generator": [keys.generator_control],
            "supervisor": [keys.supervisor(op) for op in SUPERVISOR_OPS],
            "library": [keys.library(op) for op in LibraryService.OPS],
        }
        every = [k for ks in queryables.values() for k in ks]
        # the counts before any query (then the probe: one bad request to each queryable)
        base = {"supervisor": wait_for(lambda: _decoded(sup_status, SupervisorStatus), 5,
                                       "supervisor status").counters}
        for p in ("driver", "generator", "library"):
            base[p] = wait_for(lambda p=p: _counters(stats[p], ProcessStats), 10, f"{p} stats")
        answered = [r for r in fuzzer.session.get(
            f"{keys.ns}/**", payload=b"\xc1", timeout=10.0,
            consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]
        # the driver's announcement answers any get with itself (it reads no request): the
        # garbage changes nothing there
        infos = [r for r in answered if str(r.ok.key_expr) == keys.driver_info]
        answered = [r for r in answered if str(r.ok.key_expr) != keys.driver_info]
        assert [decode(r.ok.payload, DriverInfo).driver for r in infos] == ["sim"]
        assert len(answered) == len(every), (
            f"{len(answered)} queryables answer {keys.ns}/**, the test covers {len(every)}")
        q_before = np.array(_decoded(states, DriverState).q)
        sent = {p: {"proto": len(ks), "semantic": 0} for p, ks in queryables.items()}
        failures: list[str] = []
        per_key: dict[str, int] = {}
        for process, ks in queryables.items():
            for i, key in enumerate(ks):
                op = key.rsplit("/", 1)[1]
                huge = i == 0
                if process == "driver":
                    proto = _proto(SimRequest(op=op, args={"a": 1}), N_QUERY, key, huge)
                    semantic = driver_cases(op, rng_for(key), ops=(*SIM_OPS, *DRIVER_OPS),
                                            tmp=str(tmp_path))
                elif process == "generator":
                    proto = _proto(GeneratorControl(op=GeneratorOp.STATUS, options={"a": 1}),
                                   N_QUERY, key, huge)
                    semantic = generator_cases(rng_for(key), valid_primitive=prim)
                elif process == "supervisor":
                    proto = _proto(SupervisorRequest(op=op, args={"a": 1}), N_QUERY, key, huge)
                    semantic = supervisor_cases(op, rng_for(key), ops=SUPERVISOR_OPS,
                                                existing_primitive="fz-swing")
                else:
                    proto = _proto(LibraryRequest(op=op, kind="task", name="fz-task"), N_QUERY,
                                   key, huge)
                    semantic = library_cases(op, rng_for(key), ops=LibraryService.OPS,
                                             kinds=KINDS, valid_primitive=prim)
                failures += _ask(fuzzer, key, proto + semantic)
                sent[process]["proto"] += len(proto)
                sent[process]["semantic"] += len(semantic)
                per_key[key] = len(proto) + len(semantic)
        assert not failures, f"{len(failures)} bad queries mishandled (seed {seed}):\n" + "\n".join(
            failures[:40])

        # each bad query was counted by the process that answered it
        def svc(p: str) -> dict:
            if p == "supervisor":
                c = _counters(sup_status, SupervisorStatus) or {}
                return {k[4:]: v for k, v in c.items() if k.startswith("svc_")}
            return _counters(stats[p], ProcessStats) or {}

        for p in queryables:
            b = base[p] if p != "supervisor" else {
                k[4:]: v for k, v in base[p].items() if k.startswith("svc_")}
            want_bad, want_refused = sent[p]["proto"], sent[p]["semantic"]
            exact = p != "library"  # the supervisor's own refused library reads count too
            wait_for(lambda p=p, b=b, wb=want_bad, wr=want_refused, ex=exact: (
                c := svc(p)) and _delta(c, b, "bad_requests") == wb and (
                (_delta(c, b, "refused_requests") == wr) if ex else
                (_delta(c, b, "refused_requests") >= wr)), 15,
                f"{p} to count {want_bad} bad and {want_refused} refused requests",
                show=lambda p=p, b=b: {k: svc(p).get(k, 0) - b.get(k, 0) for k in (
                    "bad_requests", "refused_requests", "internal_errors")})
            assert _delta(svc(p), b, "internal_errors") == 0, p
        for path in (tmp_path / "passwd", tmp_path / "x.txt", tmp_path / "nodir",
                     tmp_path.parent / "x.png"):
            assert not path.exists(), path
        assert Path("/etc/passwd").read_bytes() == passwd
        print("phase 2: " + ", ".join(f"{k.split('/', 1)[1]} {v}" for k, v in per_key.items()))

        # ---- phase 3: odd liveliness tokens come and go
        tokens = []
        for name in ("fz..", "fz-ü-名前", "fz" + "x" * 300, "fz%2e%2e", "fz-~", "fz/a/b"):
            with contextlib.suppress(zenoh.ZError):  # a key Zenoh refuses is fine too
                tokens.append(fuzzer.session.liveliness().declare_token(
                    f"{keys.alive_all[:-1]}{name}"))
        assert tokens
        time.sleep(0.5)
        for token in tokens:
            token.undeclare()

    # ---- afterwards: alive, answering, untouched, and still working
    for name, p in procs.procs.items():
        assert p.poll() is None, f"{name} died: {procs.log(name)[-2000:]}"
    assert {"driver", "generator", "supervisor", "library"} <= client.alive_processes(2.0)
    status = request_ok(client, keys.generator_control, GeneratorControl(op=GeneratorOp.STATUS))
    assert status["state"] == GeneratorState.IDLE.value and "fz-broken" not in status["loaded"]
    sup = request_ok(client, keys.supervisor("status"), SupervisorRequest(op="status"))
    assert sup["mode"] == Mode.IDLE.value and not sup["fault"], (sup["mode"], sup["fault"],
                                                                  sup["message"])
    info = request_ok(client, keys.sim("info"), SimRequest(op="info"))
    assert not info["obstacles"], info["obstacles"]
    assert _library_snapshot(client) == library_before
    end = _decoded(states, DriverState)
    assert end.last_command_seq < FUZZ_SEQ_BASE
    assert _delta(end.counters, c1.counters, "rejected") == 0  # nothing else reached it
    drift = max(np.max(np.abs(np.array(end.q) - q0)), np.max(np.abs(np.array(end.q) - q_before)))
    assert drift < 1e-3, f"the robot moved {drift * 1e3:.3f} mrad"

    op = Cell.attach(bus=client, ready_timeout=None)
    run = op.run_primitive("fz-swing", space="joint", threshold=0.01, timeout=120)
    assert run.mode is Mode.IDLE, [e.message for e in run.events][-5:]
    wait_for(lambda: op.events() is not None and "task_done" in [e.kind for e in op.event_log],
             10, "the task_done event", show=lambda: [(e.kind, e.message) for e in op.event_log])
    q_end = np.array(op.state().q)
    assert np.max(np.abs(q_end - (q0 + SWING))) < 0.01, q_end - (q0 + SWING)
    total = len(iso_cases) + n + len(status_cases) + len(commands) + sum(per_key.values())
    print(f"{total} bad inputs in all; seed {seed}")

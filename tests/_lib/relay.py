"""A test-only bus impairment relay between a generator and a driver on two namespaces.

The generator runs with ``--ns GEN`` and the driver with ``--ns DRV`` on the same bus; the
relay forwards ``GEN/driver/command`` to ``DRV/driver/command`` (the "cmd" direction) and
``DRV/driver/state`` to ``GEN/driver/state`` (the "state" direction), each with its own
seeded impairments: a fixed ``delay`` plus uniform ``jitter`` [ms], ``loss``, ``dup``
(duplication) and ``reorder`` probabilities. A reordered message is held back and sent just
after the next one of its direction (or after 50 ms if none comes).

For a **lockstep** driver (one cycle per command it receives) a plain loss only waits for
the driver's heartbeat and the generator's re-send, so the robot never sees it. ``miss`` is
the loss a real-time driver sees: the message is dropped and the last one forwarded goes
again in its place, which the driver refuses as stale, so its cycle runs (robot time
advances) without the command. ``cut`` does the same to the next N commands, holding them
back, and releases them in their order just before the command after them: a link stalled
for N driver cycles of robot time, and the backlog it delivers when it recovers.

The driver's decimated state (``DRV/driver/state/slow``, what a supervisor judges the driver
from) goes to ``GEN/driver/state/slow`` with the "state" direction's impairments (its own
random stream, so the state's draws are as without it) and its stalls; ``stats`` counts it as
"slow".

The driver's liveliness token is mirrored into GEN (so a supervisor on GEN sees the driver
as a process), and so is what it can do (its DriverInfo puts, and a ``get`` answered with the
newest); sim operations go to the driver's namespace directly, not through the relay.
The relay listens on the base port's ``router`` offset (free when no router runs): a tool
session that wants the relayed topics connects there too (:func:`client_config`).

Control is one JSON object a line on standard input, each answered by one JSON line on
standard output (a tool session cannot reach another tool session's queryables in the local
peer profile, so the relay is driven through its pipes):

- ``{"op": "stall", "seconds": S}``: hold everything in both directions for S seconds, then
  release what was held in its order (what a frozen link delivers when it recovers);
- ``{"op": "set", "direction": "cmd"|"state"|"both", "loss": P, ...}``: change impairments;
- ``{"op": "cut", "commands": N}``: the next N commands are held back and each replaced by
  the last one forwarded (see above), then released in their order before the next one;
- ``{"op": "stats"}``: counters per direction (``received``, ``forwarded``, ``lost``,
  ``duplicated``, ``reordered``, ``held``, ``missed``, ``cut``).

Run: ``python tests/_lib/relay.py --gen-ns gen --drv-ns drv --cmd loss=0.1 --seed 3``
(or :class:`RelayProcess` from a test).
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import itertools
import json
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cdmp.bus import ROLE_PORT_OFFSET, Bus, base_port
from cdmp.errors import CdmpError  # noqa: E402
from cdmp.protocol import Keys  # noqa: E402
from cdmp.rt import install_stop_signals, tune_gil

__all__ = ["Impairment", "Relay", "RelayProcess", "client_config", "main"]

DIRECTIONS = ("cmd", "state")
_REORDER_WAIT = 0.05  # a held-back message goes out after this long without a successor [s]


@dataclass
class Impairment:
    """What one direction does to its messages. Delays in [ms], the rest probabilities."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    miss: float = 0.0  # dropped, the last forwarded message sent again in its place

    def update(self, **kw) -> None:
        for k, v in kw.items():
            if k not in self.__dataclass_fields__:
                raise CdmpError(f"unknown impairment {k!r}",
                                allowed=sorted(self.__dataclass_fields__))
            v = float(v)
            if v < 0.0 or (k in ("loss", "dup", "reorder", "miss") and v > 1.0):
                raise CdmpError(f"impairment {k}={v} out of range", value=v)
            setattr(self, k, v)

    @classmethod
    def parse(cls, text: str) -> Impairment:
        """``"loss=0.1,delay_ms=2"`` -> Impairment."""
        imp = cls()
        if text:
            imp.update(**dict(part.split("=", 1) for part in text.split(",") if part))
        return imp


@dataclass
class _Direction:
    name: str
    out_key: str
    imp: Impairment
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("received", "forwarded", "lost", "duplicated", "reordered", "held", "missed", "cut"),
        0))
    held_back: tuple[float, bytes] | None = None  # a reordered message waiting
    last: bytes | None = None  # the last message scheduled for forwarding
    cut_left: int = 0  # messages still to cut (``cut``)
    backlog: list[bytes] = field(default_factory=list)  # the cut messages, in order
    rng: random.Random | None = None  # its own random stream (None: the relay's)


class Relay:
    """The relay's logic: callbacks enqueue, one worker thread impairs and publishes."""

    def __init__(self, bus: Bus, gen_ns: str, drv_ns: str, imps: dict[str, Impairment],
                 seed: int = 0) -> None:
        self.bus = bus
        self.gen, self.drv = Keys(gen_ns), Keys(drv_ns)
        self.dirs = {
            "cmd": _Direction("cmd", self.drv.driver_command, imps["cmd"]),
            "state": _Direction("state", self.gen.driver_state, imps["state"]),
            # the decimated copy rides the state's link: the same impairments and stalls
            "slow": _Direction("slow", self.gen.driver_state_slow, imps["state"],
                               rng=random.Random(seed + 1)),
        }
        self._rng = random.Random(seed)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._heap: list = []
        self._order = itertools.count()
        self._stall_until = 0.0
        self._lock = threading.Lock()
        self._pubs: dict[str, object] = {}
        self._token = None
        self._info: bytes | None = None  # the driver's newest DriverInfo
        self._info_q = None

    def open(self) -> None:
        bus = self.bus
        for d in self.dirs.values():
            self._pubs[d.name] = bus.control_publisher(d.out_key)
        bus.subscribe(self.gen.driver_command, lambda s: self._inbox.put(
            ("cmd", time.monotonic(), s.payload.to_bytes())))
        bus.subscribe(self.drv.driver_state, lambda s: self._inbox.put(
            ("state", time.monotonic(), s.payload.to_bytes())))
        bus.subscribe(self.drv.driver_state_slow, lambda s: self._inbox.put(
            ("slow", time.monotonic(), s.payload.to_bytes())))
        session = bus.session
        session.liveliness().declare_subscriber(
            self.drv.alive("driver"), lambda s: self._inbox.put(
                ("alive", time.monotonic(), s.kind == zenoh.SampleKind.PUT)), history=True)
        # what the driver can do (DriverInfo): its once-a-second puts forwarded as they come,
        # a get on GEN answered with the newest (unimpaired: it is no part of the link)
        bus.subscribe(self.drv.driver_info, self._on_info)
        self._info_q = session.declare_queryable(self.gen.driver_info, self._answer_info)
        with contextlib.suppress(Exception):  # a driver already running: ask it once
            for r in session.get(self.drv.driver_info, timeout=2.0):
                if r.ok is not None:
                    self._on_info(r.ok)

    def _on_info(self, sample) -> None:
        self._info = sample.payload.to_bytes()
        with contextlib.suppress(Exception):
            self.bus.session.put(self.gen.driver_info, self._info)

    def _answer_info(self, query) -> None:
        info = self._info
        if info is not None:
            with contextlib.suppress(Exception):
                query.reply(self.gen.driver_info, info)

    # ------------------------------------------------------------------ requests
    def request(self, req: dict) -> dict:
        """One control request (see the module doc); raises CdmpError on a bad one."""
        args = dict(req)
        op = args.pop("op", None)
        with self._lock:
            if op == "stall":
                seconds = float(args.get("seconds", 0.0))
                if not 0.0 <= seconds <= 30.0:
                    raise CdmpError(f"stall seconds {seconds} outside [0, 30]")
                self._stall_until = time.monotonic() + seconds
                return {"stalled_for": seconds}
            if op == "set":
                which = args.pop("direction", "both")
                names = DIRECTIONS if which == "both" else (which,)
                for n in names:
                    if n not in self.dirs:
                        raise CdmpError(f"unknown direction {n!r}",
                                        allowed=[*DIRECTIONS, "both"])
                    self.dirs[n].imp.update(**args)
                return {n: vars(self.dirs[n].imp) for n in DIRECTIONS}
            if op == "cut":
                n = args.get("commands", 0)
                if isinstance(n, bool) or not isinstance(n, int) or not 0 < n <= 100_000:
                    raise CdmpError(f"cut commands {n!r} must be a whole number in "
                                    "[1, 100000]", value=n)
                self.dirs["cmd"].cut_left = n
                return {"cut": n}
            if op == "stats":
                return {n: dict(d.counters) for n, d in self.dirs.items()}
        raise CdmpError(f"unknown relay operation {op!r}",
                        allowed=["stall", "set", "cut", "stats"])

    def serve_stdin(self, stop: threading.Event) -> None:
        """Answer control lines from standard input until it closes (then ``stop``)."""
        for line in sys.stdin:
            if not line.strip():
                continue
            try:
                reply = {"ok": True, "data": self.request(json.loads(line))}
            except (CdmpError, ValueError, TypeError) as e:
                reply = {"ok": False, "error": str(e)}
            print(json.dumps(reply), flush=True)
        stop.set()

    # ------------------------------------------------------------------ the worker
    def _schedule(self, d: _Direction, arrival: float, payload: bytes) -> None:
        imp, c, rng = d.imp, d.counters, d.rng or self._rng
        c["received"] += 1
        if d.cut_left > 0:
            d.cut_left -= 1
            c["cut"] += 1
            d.backlog.append(payload)
            if d.last is not None:  # the driver's cycle runs without the command
                self._push(arrival, d, d.last)
            return
        if d.backlog:  # the link recovers: the backlog in its order, then this message
            for i, held in enumerate(d.backlog):
                self._push(arrival + 1e-5 * i, d, held)
            arrival += 1e-5 * len(d.backlog)
            d.last = d.backlog[-1]
            d.backlog = []
        if imp.loss and rng.random() < imp.loss:
            c["lost"] += 1
            return
        if imp.miss and d.last is not None and rng.random() < imp.miss:
            c["missed"] += 1
            self._push(arrival, d, d.last)
            return
        d.last = payload
        release = arrival + (imp.delay_ms + (rng.random() * imp.jitter_ms)) * 1e-3
        if imp.reorder and d.held_back is None and rng.random() < imp.reorder:
            d.held_back = (release + _REORDER_WAIT, payload)  # out after the next one
            c["reordered"] += 1
            return
        self._push(release, d, payload)
        if d.held_back is not None:
            self._push(release + 1e-5, d, d.held_back[1])
            d.held_back = None
        if imp.dup and rng.random() < imp.dup:
            c["duplicated"] += 1
            self._push(release + 2e-4, d, payload)

    def _push(self, release: float, d: _Direction, payload: bytes) -> None:
        heapq.heappush(self._heap, (release, next(self._order), d.name, payload))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            now = time.monotonic()
            wait = 0.0005
            if self._heap:
                wait = min(wait, max(0.0, self._heap[0][0] - now))
            try:
                item = self._inbox.get(timeout=wait) if wait > 0 else self._inbox.get_nowait()
            except queue.Empty:
                item = None
            with self._lock:
                while item is not None:
                    kind, arrival, payload = item
                    if kind == "alive":
                        self._mirror_alive(payload)
                    else:
                        self._schedule(self.dirs[kind], arrival, payload)
                    try:
                        item = self._inbox.get_nowait()
                    except queue.Empty:
                        item = None
                now = time.monotonic()
                for d in self.dirs.values():
                    if d.held_back is not None and d.held_back[0] <= now:
                        self._push(now, d, d.held_back[1])
                        d.held_back = None
                if now < self._stall_until:
                    held = len(self._heap)
                    for d in self.dirs.values():
                        d.counters["held"] = max(d.counters["held"], held)
                    continue
                while self._heap and self._heap[0][0] <= now:
                    _, _, name, payload = heapq.heappop(self._heap)
                    self._pubs[name].put(payload)
                    self.dirs[name].counters["forwarded"] += 1

    def _mirror_alive(self, up: bool) -> None:
        if up and self._token is None:
            self._token = self.bus.session.liveliness().declare_token(self.gen.alive("driver"))
        elif not up and self._token is not None:
            self._token.undeclare()
            self._token = None


def client_config(path: Path) -> Path:
    """Write a tool-session Zenoh config that also connects to the relay (the local profile's
    tools connect only to the long-running roles' ports); returns ``path``."""
    port = base_port()
    eps = [f"tcp/127.0.0.1:{port + off}" for off in ROLE_PORT_OFFSET.values()]
    path.write_text(json.dumps({
        "mode": "peer", "listen": {"endpoints": []},
        "connect": {"endpoints": eps, "exit_on_failure": {"peer": False, "client": False},
                    "timeout_ms": {"peer": -1, "client": -1}},
        "scouting": {"multicast": {"enabled": False},
                     "gossip": {"enabled": True, "multihop": False}},
        "transport": {"link": {"tx": {"lease": 1000, "keep_alive": 4}}},
    }))
    return path


class RelayProcess:
    """The relay as a child process, driven through its pipes (for the tests)."""

    def __init__(self, gen_ns: str, drv_ns: str, *, env: dict, log, seed: int = 0,
                 cmd: str = "", state: str = "") -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--gen-ns", gen_ns, "--drv-ns",
             drv_ns, "--seed", str(seed), "--cmd", cmd, "--state", state], env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True)
        ready = self.proc.stdout.readline()
        if "relay ready" not in ready:
            raise CdmpError(f"the relay did not start: {ready!r}")

    def request(self, op: str, **args) -> dict:
        self.proc.stdin.write(json.dumps({"op": op, **args}) + "\n")
        self.proc.stdin.flush()
        reply = json.loads(self.proc.stdout.readline())
        if not reply["ok"]:
            raise CdmpError(f"relay {op}: {reply['error']}")
        return reply["data"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gen-ns", required=True, help="the generator's namespace")
    ap.add_argument("--drv-ns", required=True, help="the driver's namespace")
    ap.add_argument("--cmd", default="", help="cmd impairments, e.g. loss=0.1,dup=0.05")
    ap.add_argument("--state", default="", help="state impairments, same form")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    tune_gil()  # the worker thread must not hold up the callbacks that stamp arrivals
    stop = threading.Event()
    install_stop_signals(stop)
    signal.signal(signal.SIGHUP, lambda *_: stop.set())
    # listen on the (otherwise unused) router port, so a tool session can reach the relayed
    # topics (see client_config); connect to every process like any other
    with Bus("router", ns=args.gen_ns) as bus:
        relay = Relay(bus, args.gen_ns, args.drv_ns, {
            "cmd": Impairment.parse(args.cmd), "state": Impairment.parse(args.state)},
            seed=args.seed)
        relay.open()
        print("relay ready", flush=True)
        threading.Thread(target=relay.serve_stdin, args=(stop,), daemon=True).start()
        relay.run(stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())

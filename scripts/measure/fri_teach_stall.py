"""Why the FRI story test's session faulted while teaching: where the driver's cycle stalls
on a torque-mode FRI cell (the story test's: 5 ms send period, 200 Hz generator, 250 ms
command timeout), phase by phase, seen from the fake Sunrise controller (its protocol time).

Starts ``cdmp fri fake-controller`` and ``cdmp launch --driver fri`` on loopback as the
story test does (fresh bus port, FRI port 30200-30209 that nobody sends to), attaches a cell,
then runs, with wall stamps:

1. ``startup``: from the first moment the cell is up, for ``--startup`` seconds, nothing asked;
2. ``idle``: ``--idle`` seconds, nothing asked;
3. ``toggle``: ``--toggles`` switches IDLE -> HAND_GUIDANCE -> IDLE (the supervisor declares
   and undeclares its subscriber on the driver's 1 kHz publisher), 1 s of each;
4. ``teach``: ``--teaches`` demonstrations as the test teaches them (HAND_GUIDANCE, teach
   start, a 3 N push for 0.8 s, 1.5 s, teach stop: the recording put to the library, IDLE).

Per phase it reports, from the fake controller (``info`` polled at 20 Hz): answer deadlines
missed (no on-time answer), answers late, the fake's own ticks missed (its loop stalled,
its robot clock paused); from the driver's states (every one, subscribed here): the driver's
cycle gaps in robot time (monitoring messages it never answered: it stalled while the fake
ran) and the longest; and the session transitions. The fake's tolerances are printed with
them (a run of ``torque_timeout`` missed deadlines ends a TORQUE overlay; more than
``loss_limits[1]`` of the ``quality_window`` missed drops the quality below GOOD).

    nice -n 10 .venv/bin/python scripts/measure/fri_teach_stall.py --transport native

Before / after the fake's pacing fix (``drivers/fri/fake_link.py``, MIN_CYCLE_GAP), the
same command (``--toggles 4 --teaches 3 --switches 2``) in a ``git archive`` of the commit
before it and in the tree after, alternating, each under two ``nice -n 10`` busy loops (load
average 8-10 on the 2 cores): deadlines the fake counted missed over the idle, toggle and
teach phases (about 26 s of robot time) 161 and 261 before, 3 and 7 after.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from fri_conformance import _port as quiet_port  # (this folder: a bindable, quiet FRI port)

from cdmp.apps.cell import Cell
from cdmp.bus import free_base_port
from cdmp.errors import CdmpError
from cdmp.protocol import DriverState, DriverStatus, Mode, SimRequest, decode
from drivers.fri import fake_script

PERIOD = 0.005  # [s] the story test's send period


class _Watch:
    """Poll the fake's ``info`` (20 Hz) and keep every driver state, with wall stamps."""

    def __init__(self, cell: Cell, fake_address) -> None:
        self.cell, self.fake = cell, fake_address
        self.infos: list[tuple[float, dict]] = []
        self.states: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._sub = cell.bus.subscribe(cell.keys.driver_state, self._on_state)
        self.slow: list[float] = []  # arrival times of the decimated copy [s, monotonic]
        self._slow = cell.bus.subscribe(cell.keys.driver_state_slow,
                                        lambda _s: self.slow.append(time.monotonic()))
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _on_state(self, sample) -> None:
        self.states.append((time.monotonic(), sample.payload.to_bytes()))

    def _poll(self) -> None:
        while not self._stop.wait(0.05):
            with contextlib.suppress(Exception):
                info = fake_script.call(self.fake, "info", {}, timeout=2.0)
                self.infos.append((time.monotonic(), info))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
        self.cell.bus.unsubscribe(self._sub)
        self.cell.bus.unsubscribe(self._slow)

    def slow_gap_ms(self, t0: float, t1: float) -> float:
        """The longest silence of the decimated copy's arrivals here within [t0, t1) [ms]."""
        ts = [t for t in self.slow if t0 - 0.1 <= t < t1]
        return round(float(np.diff(ts).max()) * 1e3, 1) if len(ts) > 1 else float("nan")

    def info_at(self, t: float) -> dict:
        best = self.infos[0][1]
        for stamp, info in self.infos:
            if stamp > t:
                break
            best = info
        return best

    def phase(self, name: str, t0: float, t1: float) -> dict:
        a, b = self.info_at(t0), self.info_at(t1)
        robot = sorted(decode(p, DriverState).robot_time for t, p in list(self.states)
                       if t0 <= t < t1)
        gaps = np.diff(robot) if len(robot) > 1 else np.zeros(0)
        gap_runs = gaps / PERIOD - 1.0  # messages the driver never answered between two
        n_old = len(a["events"])
        return {
            "phase": name, "wall_s": round(t1 - t0, 2),
            "robot_s": round((b["seq"] - a["seq"]) * PERIOD, 2),
            "deadlines_missed": b["missed"] - a["missed"],
            "answers_late": b["late"] - a["late"],
            "fake_ticks_missed": b["timing"]["missed"] - a["timing"]["missed"],
            "driver_states": len(robot),
            "driver_gaps_over_25ms": int(np.sum(gaps > 0.025 + 1e-6)),
            "driver_gap_max_ms": round(float(gaps.max()) * 1e3, 1) if gaps.size else None,
            "driver_unanswered_max_run": int(round(gap_runs.max())) if gaps.size else None,
            "sessions": [e[1] for e in b["events"][n_old:] if "->" in e[1]],
        }


def _recover(cell: Cell, timeout: float = 30.0) -> bool:
    """After a fault, as an operator does: clear the driver's fault once the session is back,
    acknowledge the supervisor's; True once both are clear."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(CdmpError):
            if cell.state().status is DriverStatus.FAULT:
                cell.bus.request(cell.keys.driver("clear_fault"), SimRequest(op="clear_fault"))
            if cell.status().mode is Mode.FAULT:
                cell.ack()
            if (cell.state().status is not DriverStatus.FAULT
                    and cell.status().mode is not Mode.FAULT):
                return True
        time.sleep(0.2)
    return False


def _try(cell: Cell, faults: list, what: str, fn, *args, **kw) -> None:
    try:
        fn(*args, **kw)
    except CdmpError as e:
        faults.append((time.monotonic(), what, str(e)))
        _recover(cell)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transport", default="native", choices=["native", "pyfri"])
    ap.add_argument("--startup", type=float, default=8.0)
    ap.add_argument("--idle", type=float, default=10.0)
    ap.add_argument("--toggles", type=int, default=6)
    ap.add_argument("--teaches", type=int, default=4)
    ap.add_argument("--switches", type=int, default=10)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()

    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port), "PYTHONUNBUFFERED": "1"}
    fri_port = quiet_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        fake_address = s.getsockname()
    tmp = Path(tempfile.mkdtemp(prefix="fri_teach_stall_"))
    cli = [sys.executable, "-m", "cdmp.apps.cli"]
    procs = []
    with open(tmp / "fake.log", "w") as flog, open(tmp / "launch.log", "w") as llog:
        procs.append(subprocess.Popen(
            [*cli, "fri", "fake-controller", "--port", str(fri_port), "--send-period",
             str(PERIOD), "--client-command-mode", "torque", "--status-every", "0",
             "--bind-port", str(fake_address[1])], env=env, stdout=flog,
            stderr=subprocess.STDOUT))
        procs.append(subprocess.Popen(
            [*cli, "launch", "--driver", "fri", "--transport", a.transport, "--host",
             "127.0.0.1", "--port", str(fri_port), "--send-period", str(PERIOD),
             "--command-mode", "torque", "--library", str(tmp / "library"), "--on-failure",
             "stop", "--rate", "200", "--command-timeout", "0.25"], env=env, stdout=llog,
            stderr=subprocess.STDOUT))
        rows = []
        try:
            with Cell.attach(port=port, ready_timeout=150.0) as cell:
                watch = _Watch(cell, fake_address)
                time.sleep(0.3)
                t = time.monotonic()
                time.sleep(a.startup)
                rows.append(("startup", t, time.monotonic()))
                t = time.monotonic()
                time.sleep(a.idle)
                rows.append(("idle", t, time.monotonic()))
                marks = []
                t = time.monotonic()
                faults: list = []
                for _ in range(a.toggles):
                    marks.append(time.monotonic())
                    _try(cell, faults, "toggle", cell.mode, Mode.HAND_GUIDANCE)
                    time.sleep(1.0)
                    marks.append(time.monotonic())
                    _try(cell, faults, "toggle", cell.mode, Mode.IDLE)
                    time.sleep(1.0)
                rows.append(("toggle", t, time.monotonic()))
                t = time.monotonic()
                for i in range(a.teaches):
                    def teach(i=i):
                        cell.mode(Mode.HAND_GUIDANCE)
                        cell.teach_start(f"d{i}", label="stall probe")
                        cell.sim.wrench("tcp", [0.0, 3.0 * (-1) ** i, 0.0, 0.0, 0.0, 0.0],
                                        duration=0.8)
                        time.sleep(1.5)
                        cell.teach_stop()
                        cell.mode(Mode.IDLE)
                    _try(cell, faults, "teach", teach)
                    time.sleep(1.0)
                rows.append(("teach", t, time.monotonic()))
                # the supervisor's switch, in this process: declare / undeclare a subscriber
                # on the driver's per-cycle state; the call's own time and the decimated
                # copy's longest silence here in the 0.5 s after it (baseline: before it)
                probe = []
                for _ in range(a.switches):
                    base = watch.slow_gap_ms(time.monotonic() - 0.5, time.monotonic())
                    t_call = time.monotonic()
                    sub = cell.bus.subscribe(cell.keys.driver_state, lambda _s: None)
                    took = time.monotonic() - t_call
                    time.sleep(0.5)
                    after = watch.slow_gap_ms(t_call, t_call + 0.5)
                    t_call = time.monotonic()
                    cell.bus.unsubscribe(sub)
                    took_un = time.monotonic() - t_call
                    time.sleep(0.5)
                    probe.append((took * 1e3, took_un * 1e3, base,
                                  after, watch.slow_gap_ms(t_call, t_call + 0.5)))
                time.sleep(0.2)
                watch.close()
                report = [watch.phase(*r) for r in rows]
                around = [watch.phase("0.5 s after a mode switch", m, m + 0.5)
                          for m in marks]
                cfg = watch.infos[-1][1]["config"]
        finally:
            for p in reversed(procs):
                p.send_signal(signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    switch = {"phase": "each 0.5 s after a mode switch (sum)", "n": len(around),
              "deadlines_missed": sum(r["deadlines_missed"] for r in around),
              "fake_ticks_missed": sum(r["fake_ticks_missed"] for r in around),
              "driver_gap_max_ms": max((r["driver_gap_max_ms"] or 0) for r in around),
              "driver_unanswered_max_run": max((r["driver_unanswered_max_run"] or 0)
                                               for r in around)}
    out = {"transport": a.transport, "loadavg": os.getloadavg(),
           "tolerance": {k: cfg[k] for k in ("torque_timeout", "quality_window",
                                             "loss_limits")},
           "phases": report, "switches": switch,
           "switch_probe": {
               "subscribe_ms_max": round(max(p[0] for p in probe), 2),
               "unsubscribe_ms_max": round(max(p[1] for p in probe), 2),
               "slow_gap_ms_before_max": max(p[2] for p in probe),
               "slow_gap_ms_after_subscribe_max": max(p[3] for p in probe),
               "slow_gap_ms_after_unsubscribe_max": max(p[4] for p in probe)},
           "faults": [(round(t - rows[0][1], 2), w, e) for t, w, e in faults]}
    for r in [*report, switch]:
        print(json.dumps(r))
    print(json.dumps({k: out[k] for k in ("transport", "loadavg", "tolerance", "switch_probe",
                                          "faults")}))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

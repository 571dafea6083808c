"""Issue 15 item 2: where the driver's cycle and the generator's pass spend their CPU time,
in one process, without the bus or scheduling (``cdmp bench loop`` reports the whole figure
per process, Zenoh's threads included; this script splits the loop thread's part by stage).

The real :class:`~drivers.mujoco.driver.SimBackend` and :class:`~drivers.contract.DriverCore`
of the driver, and the real :class:`~generator.core.GeneratorCore`, are stepped in lockstep
against each other through the real codec: each DriverState the driver encodes is the
payload the generator receives, and each JointCommand the generator returns, encoded, is
the payload the driver offers to its guard. Per stage, the CPU time (``thread_time``) per
cycle, best of 5 rounds of 2000 cycles after a warm-up round, idle (holding) and while
running a 2 s joint-space primitive back and forth:

- driver: ``offer`` (decode + guard + accept), ``update`` (watchdog, extrapolation),
  ``physics`` (the backend's cycle: scripted hand, impedance law, MuJoCo step, the
  measurement), ``state`` (the DriverState built), ``encode``;
- generator: ``receive`` (decode + take the state), ``step`` (the tick: DMP, command,
  telemetry, status), ``encode`` (the command, and the telemetry/status/statistics when
  due).

    nice -n 10 .venv/bin/python scripts/measure/loop_stage_cpu.py [--rounds 5] [--cycles 2000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cdmp.protocol import ClockMode, GeneratorControl, GeneratorOp, GeneratorState, encode
from drivers.contract import DriverCore
from drivers.mujoco.driver import SimBackend
from generator import fit
from generator.core import GeneratorCore

_T = time.thread_time


def _swing(q0: np.ndarray) -> dict:
    """The 2 s joint-space swing ``cdmp bench loop`` runs (same shape, its own copy)."""
    t = np.linspace(0.0, 2.0, 2001)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    y = q0 + s[:, None] * np.array([0.4, 0.3, 0.3, -0.3, 0.0, 0.0, 0.0])
    return fit(t, y, n_kernels=30, groups={"joints": 7}).to_dict()


class _Pair:
    """A driver and a generator stepped one cycle each, in lockstep, every stage timed."""

    def __init__(self) -> None:
        self.backend = SimBackend()
        self.measured = self.backend.open()
        self.driver = DriverCore(dt=self.backend.dt, clock=ClockMode.LOCKSTEP)
        self.driver.start(self.measured)
        self.gen = GeneratorCore(rate_hz=1000.0)
        self.gen.machine.kinematics  # load Pinocchio now  # noqa: B018
        self.payload: bytes | None = None  # the last command, encoded
        self.now = 0.0  # the generator's monotonic clock [s]
        self.t: dict[str, float] = {}

    def cycle(self) -> None:
        t, d, m = _T, self.driver, self.measured
        rt = m.robot_time
        t0 = t()
        if self.payload is not None:
            d.offer(self.payload, rt, m)
        t1 = t()
        sp = d.update(rt, m)
        t2 = t()
        m = self.measured = self.backend.cycle(sp)
        t3 = t()
        st = d.state(m)
        t4 = t()
        state = encode(st)
        t5 = t()
        self.now += 0.001
        self.gen.receive(state, self.now)
        t6 = t()
        out = self.gen.step(self.now, time.time())
        t7 = t()
        if out.command is not None:
            self.payload = encode(out.command)
        for msg in (out.telemetry, out.status, out.stats, *out.events):
            if msg is not None:
                encode(msg)
        t8 = t()
        acc = self.t
        for k, v in (("driver_offer", t1 - t0), ("driver_update", t2 - t1),
                     ("driver_physics", t3 - t2), ("driver_state", t4 - t3),
                     ("driver_encode", t5 - t4), ("generator_receive", t6 - t5),
                     ("generator_step", t7 - t6), ("generator_encode", t8 - t7)):
            acc[k] = acc.get(k, 0.0) + v

    def request(self, **kw) -> dict:
        return self.gen.handle(GeneratorControl(**kw), self.now)


def _rounds(pair: _Pair, rounds: int, cycles: int, motion: bool) -> dict[str, float]:
    q0 = np.array(pair.measured.q)
    forward = True
    per_round = []
    for r in range(rounds + 1):  # the first round warms up
        pair.t = {}
        for _ in range(cycles):
            if motion and pair.gen.state in (GeneratorState.IDLE, GeneratorState.DONE):
                pair.request(op=GeneratorOp.RUN, name="swing", goal=None if forward else q0)
                forward = not forward
            pair.cycle()
        if r:
            per_round.append({k: v / cycles * 1e6 for k, v in pair.t.items()})
    out = {k: round(min(x[k] for x in per_round), 1) for k in per_round[0]}  # least loaded
    for proc in ("driver", "generator"):
        out[f"{proc}_total"] = round(sum(v for k, v in out.items() if k.startswith(proc + "_")),
                                     1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args()
    pair = _Pair()
    for _ in range(5):  # the generator adopts the driver
        pair.cycle()
    idle = _rounds(pair, args.rounds, args.cycles, motion=False)
    pair.request(op=GeneratorOp.LOAD, name="swing", primitive=_swing(np.array(pair.measured.q)))
    moving = _rounds(pair, args.rounds, args.cycles, motion=True)
    print(json.dumps({"unit": "us of CPU per 1 ms cycle", "idle": idle, "running": moving,
                      "rejected": pair.driver.counters.values.get("rejected", 0),
                      "loadavg": Path("/proc/loadavg").read_text().split()[:3]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

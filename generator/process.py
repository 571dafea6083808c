"""The generator process: the DMP generator core wired to Zenoh, at a fixed rate.

The node around :class:`~generator.core.GeneratorCore`. Each pass takes the newest
DriverState from the bus, answers the queued control requests, steps the core and publishes
what it returned (command, telemetry, events, status, process statistics). The decisions
(the clock, the resend, the sequence floor, every refusal) are the core's; this module
only moves bytes and keeps time.

For watchers it also puts every Nth telemetry sample, the same bytes, on
``<ns>/telemetry/generator/slow`` (:data:`~cdmp.protocol.SLOW_HZ`), and hands the core's plan
requests (a RUN, a GOAL) to a :class:`~generator.plan.Planner` thread, which publishes the
running primitive's planned path on ``<ns>/generator/plan`` off the loop.

The statistics (``<ns>/telemetry/generator_stats``, once a second) carry the process's CPU
time per pass over that second (:class:`~cdmp.rt.CycleCpu`: ``cpu_us_p50``, ``cpu_us_p99``,
``cpu_us_mean`` [us], ``cpu_cycles``), every thread of it counted.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import resource
import threading
import time

from cdmp.bus import Bus, RequestQueue
from cdmp.errors import CdmpError
from cdmp.protocol import SLOW_HZ, GeneratorControl, encode
from cdmp.rate import Rate
from cdmp.robot.kinematics import Kinematics
from cdmp.rt import CycleCpu, freeze_heap, install_stop_signals, realtime_priority, tune_gil

from .core import GeneratorCore
from .plan import Planner

__all__ = ["run", "main"]

log = logging.getLogger(__name__)

LOCKSTEP_WAIT = 0.05
"""How long a lockstep pass waits for the driver's next state before a pass anyway [s]."""


def _rss_mb() -> float:
    """Peak resident memory of this process [MiB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(bus: Bus, stop: threading.Event, *, rate_hz: float = 1000.0,
        core: GeneratorCore | None = None, plans: bool = True) -> None:
    """Run the generator loop on ``bus`` until ``stop`` is set (``plans``: publish the
    running primitive's plan; off only to measure what it costs the loop).

    The clock follows the driver: in real time a :class:`~cdmp.rate.Rate` at ``rate_hz``;
    with a lockstep driver, one pass per new DriverState (waiting at most ``LOCKSTEP_WAIT``).

    In real time the loop keeps its fixed-rate grid of absolute deadlines (dt is always the
    nominal period) but is phase-locked to the driver: each tick starts as soon as a new
    DriverState arrives within its slot, or at its deadline when none came
    (``Rate.sleep(wake=states)``). Each command then answers the newest state at once instead
    of waiting up to a period for the next grid point; the loop still never waits for the bus
    past its deadline, so a silent driver changes nothing but the wake-up reason (and the
    driver's watchdog and the staleness check work as before).
    """
    loop = GeneratorLoop(bus, rate_hz=rate_hz, core=core, plans=plans)
    loop.start()
    try:
        while not stop.is_set():
            loop.iterate()
    finally:
        loop.finish()


class GeneratorLoop:
    """The generator's loop in three parts: :meth:`start` (declare, serve, announce),
    :meth:`iterate` (one pass, and in real time the wait for the next) and :meth:`finish`.
    :func:`run` runs them in a thread of their own; the in-process pair
    (:mod:`cdmp.apps.pair`) turns it in one thread with the lockstep driver's cycle, with
    ``lossless`` telemetry (a watcher that falls behind slows the lockstep loop instead of
    missing samples: the driver's lockstep states do the same) and ``cpu`` off (the process's
    CPU per cycle is in the driver role's statistics: one clock read per tick, not two)."""

    def __init__(self, bus: Bus, *, rate_hz: float = 1000.0,
                 core: GeneratorCore | None = None, plans: bool = True,
                 lossless: bool = False, cpu: bool = True) -> None:
        self.bus = bus
        self.core = core or GeneratorCore(rate_hz=rate_hz, rss_mb=_rss_mb)
        self.rate_hz = rate_hz
        self._plans = plans
        self._lossless = lossless  # the telemetry blocks rather than drops (lockstep only)
        self._count_cpu = cpu  # False: the process's CPU per cycle is counted by another role

    def start(self) -> None:
        bus, core = self.bus, self.core
        keys = bus.keys
        self._cmd_pub = bus.control_publisher(keys.driver_command)
        self._status_pub = bus.event_publisher(keys.generator_status, hot_loop=True)
        self._telem_pub = bus.telemetry_publisher(keys.telemetry("generator"),
                                                  block=self._lossless)
        self._slow_pub = bus.telemetry_publisher(keys.telemetry_slow("generator"),
                                                 block=self._lossless)
        # telemetry samples per slow one
        self._slow_every = max(1, round(core.telemetry_hz / SLOW_HZ))
        self._telem_n = 0
        kin = core.machine.kinematics
        self._planner = planner = Planner(
            bus.event_publisher(keys.generator_plan).put,
            lambda: Kinematics(kin.model, tcp_frame=kin.tcp_frame)) if self._plans else None
        self._stats_pub = bus.telemetry_publisher(keys.telemetry("generator_stats"))
        self._events_pub = bus.event_publisher(keys.events_of("generator"), hot_loop=True)
        self.states = bus.latest(keys.driver_state)
        self._requests = requests = RequestQueue()
        svc_counters: dict[str, int] = {}
        core.service_counters = svc_counters
        bus.serve(keys.generator_control, GeneratorControl,
                  lambda req: requests.submit(req, timeout=5.0), svc_counters)
        bus.declare_alive("generator")
        self._rate = Rate(self.rate_hz)
        self._rate_stats = self._rate.stats
        self._cpu = CycleCpu()
        self._examined = 0
        if planner is not None:
            planner.open()
            core.service_counters = collections.ChainMap(svc_counters, planner.counters)

    def iterate(self) -> None:
        """One pass: the newest state in, the queued requests answered, the core stepped,
        its outputs put; in real time then the wait for the next tick."""
        core, states = self.core, self.states
        try:
            if core.lockstep:  # (stale too: never spin while a lockstep driver is gone)
                states.wait(LOCKSTEP_WAIT)
            if self._count_cpu:
                self._cpu.mark()  # a pass starts: the process's CPU time since the last one
            payload = states.take()
            if payload is not None:
                self._examined += 1  # states overwritten before a pass could look count too
            core.receive(payload, time.monotonic(), superseded=states.received - self._examined)
            now = time.monotonic()
            self._requests.drain(lambda req, now=now: core.handle(req, now))
            out = core.step(now, time.time(), stats=self._rate_stats)
            if out.command is not None:
                self._cmd_pub.put(encode(out.command))
            if out.telemetry is not None:
                telem = encode(out.telemetry)
                self._telem_pub.put(telem)
                self._telem_n += 1
                if self._telem_n >= self._slow_every:
                    self._telem_n = 0
                    self._slow_pub.put(telem)
            if out.plan is not None and self._planner is not None:
                self._planner.submit(out.plan)
            for event in out.events:
                self._events_pub.put(encode(event))
            if out.status is not None:
                self._status_pub.put(encode(out.status))
            if out.stats is not None:  # with this process's CPU per pass [us]
                self._stats_pub.put(encode(dataclasses.replace(out.stats, counters={
                    **out.stats.counters, **(self._cpu.report() if self._count_cpu else {})})))
            if not out.lockstep:
                self._rate.sleep(wake=states)
        except CdmpError:
            log.exception("generator loop failed")
            raise

    def finish(self) -> None:
        if self._planner is not None:
            self._planner.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp generator", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="tick rate [Hz] (default 1000)")
    ap.add_argument("--ns", default="iiwa", help="robot namespace (default iiwa)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run under SCHED_FIFO at priority N (1-99; default 0: normal)")
    ap.add_argument("--no-plan", action="store_true",
                    help="publish no plans on <ns>/generator/plan (to measure their cost)")
    args = ap.parse_args(argv)
    tune_gil()
    realtime_priority(args.rt_priority)  # before the session: Zenoh's threads inherit it
    stop = threading.Event()
    install_stop_signals(stop)
    with Bus("generator", ns=args.ns, config=args.zenoh_config) as bus:
        core = GeneratorCore(rate_hz=args.rate, rss_mb=_rss_mb)
        core.machine.kinematics  # load Pinocchio before the loop starts, not in a tick  # noqa: B018
        bus.watch_alive(core.on_alive)  # the supervisor's token (see GeneratorMachine)
        freeze_heap()
        run(bus, stop, rate_hz=args.rate, core=core, plans=not args.no_plan)
    return 0

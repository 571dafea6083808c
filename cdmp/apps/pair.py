"""``cdmp pair``: the lockstep sim driver and the generator in one process, turned by one thread.

A lockstep cell advances one robot cycle per command, so its speed is bounded by what one
driver-generator exchange costs. Between two processes that is a bus round trip through the
kernel's loopback and a thread wake-up at each end (about 0.3-0.5 ms on a 2-core machine:
``cdmp bench loop`` reports it), whatever the two loops compute. Here the two roles share one
Zenoh session (:meth:`cdmp.bus.Bus.share`): a ``put`` is delivered to the other role's
subscriber inside the call, with no network and no thread in between, and one thread turns
the generator's pass and the driver's cycle in turn. The code is the same as the two
processes run (:class:`drivers.runtime.DriverRuntime` and
:class:`generator.process.GeneratorLoop`, their keys, messages, encoding, decoding and
guard), and the rest of the cell sees the two roles on the bus as it sees two processes: the
driver's and the generator's keys, queryables and liveliness tokens, each role's statistics.

What differs from two processes:

- the two roles live and die together (a crash of one ends both, and the launcher restarts
  the pair under the driver's policy);
- the process's CPU per cycle, both roles together, is in the driver role's ProcessStats
  (``cpu_us_*``); the generator role's has none;
- in lockstep the driver's states (and here the generator's telemetry) block rather than drop
  when a watcher falls behind: at several times real time a recording of every state would
  otherwise miss some (the two processes' lockstep driver does the same);
- lockstep only: a real-time driver paces itself on its own clock, and its generator must
  keep its own thread (``cdmp driver`` and ``cdmp generator`` as two processes).

Usage: ``cdmp pair [--rate HZ] [--no-plan] [DRIVER OPTIONS] sim [SIM OPTIONS]``, the driver's
options as ``cdmp driver`` takes them (``--lockstep`` is implied).
"""

from __future__ import annotations

import argparse
import resource
import threading

from cdmp.bus import Bus
from cdmp.errors import ConfigError
from cdmp.rt import freeze_heap, install_stop_signals, realtime_priority, tune_gil
from drivers.cli import backend_of
from drivers.cli import parser as driver_parser
from drivers.runtime import DriverRuntime
from generator.core import GeneratorCore
from generator.process import GeneratorLoop

__all__ = ["main", "run_pair"]


def _rss_mb() -> float:
    """Peak resident memory of this process [MiB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_pair(driver: DriverRuntime, generator: GeneratorLoop, stop: threading.Event) -> None:
    """Turn a lockstep driver and a generator on a shared session until ``stop`` is set: the
    generator's pass answers the newest state, then the driver's cycle takes that command
    and puts the next state. Either one's waits (the generator's for a state, the driver's
    for a command, with its heartbeat) are those of the two processes; with both on one
    session they find what they wait for already there."""
    if not driver.lockstep:
        raise ConfigError("the in-process pair runs a lockstep driver only", value=False,
                          allowed=(True,))
    driver.start()
    try:
        generator.start()
        try:
            while not stop.is_set():
                generator.iterate()
                driver.iterate()
        finally:
            generator.finish()
    finally:
        driver.finish()


def _parser() -> argparse.ArgumentParser:
    drv = driver_parser("cdmp pair")
    sim = next(a for a in drv._actions if isinstance(a, argparse._SubParsersAction)).choices
    ap = argparse.ArgumentParser(
        prog="cdmp pair", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="The other arguments are the driver's (--lockstep is implied), e.g. `cdmp pair "
               "--rate 1000 --ns iiwa sim --burndy`:\n\n" + drv.format_help()
               + "\n" + sim["sim"].format_help())
    ap.add_argument("--rate", type=float, default=1000.0,
                    help="the generator's tick rate [Hz] (default 1000)")
    ap.add_argument("--no-plan", action="store_true",
                    help="publish no plans on <ns>/generator/plan (to measure their cost)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    own, rest = ap.parse_known_args(argv)
    dp = driver_parser("cdmp pair", "The driver's arguments of cdmp pair.")
    args = dp.parse_args(rest)
    if args.kind != "sim":
        raise ConfigError(f"cdmp pair runs the sim driver in lockstep, not {args.kind!r}",
                          value=args.kind, allowed=("sim",))
    args.lockstep = True
    backend, ops, _, heartbeat = backend_of(args)
    tune_gil()
    realtime_priority(args.rt_priority)  # before the session: Zenoh's threads inherit it
    stop = threading.Event()
    install_stop_signals(stop)
    bus = Bus("driver", ns=args.ns, config=args.zenoh_config).open()
    shared = bus.share("generator")
    try:
        core = GeneratorCore(rate_hz=own.rate, rss_mb=_rss_mb)
        core.machine.kinematics  # load Pinocchio before the loop starts  # noqa: B018
        shared.watch_alive(core.on_alive)  # the supervisor's token (see GeneratorMachine)
        freeze_heap()
        driver = DriverRuntime(backend, bus, lockstep=True, command_timeout=args.command_timeout,
                               sim_ops=ops, heartbeat=heartbeat,
                               extrapolate_cycles=args.extrapolate_cycles)
        run_pair(driver, GeneratorLoop(shared, rate_hz=own.rate, core=core,
                                       plans=not own.no_plan, lossless=True, cpu=False),
                 stop)
    finally:
        bus.close()  # the session first: the shared bus's serving threads end with it
        shared.close()
    return 0

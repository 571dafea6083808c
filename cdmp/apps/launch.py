"""``cdmp launch``: start the process group and keep it running; Ctrl-C stops them all, cleanly.

The children start driver first (``subprocess``, fork + exec). A generator, supervisor or
library that crashes is restarted (backoff 0.2 s doubling to 5 s, at most 5 restarts within
60 s, then it is given up and the others keep running); a driver that dies is restarted with
ERROR events (the supervisor, when one runs, stays in FAULT until ``ack``; the events say
which; ``--no-driver-restart`` leaves it down). Every exit and restart is an event on
``<ns>/events/launcher`` and shows in ``cdmp status`` (see :mod:`cdmp.apps.launcher`).
``--config FILE`` takes the processes, the namespace, the bus and the restart policy from a
cell file (:mod:`cdmp.config`).

``--driver fri`` drives a KUKA Sunrise controller over FRI; its options map onto the cell
file's ``driver.fri.*`` keys: ``--transport`` (``fake``, the default, is self-contained: the
driver starts a fake controller on loopback; with ``native`` or ``pyfri`` the robot is
whatever sends FRI to ``--port``, a real controller or a separately started
``cdmp fri fake-controller``), ``--host``, ``--port``, ``--send-period`` and
``--command-mode``::

    cdmp fri fake-controller --client-command-mode torque --send-period 0.002 &
    cdmp launch --driver fri --transport native --send-period 0.002 --command-mode torque

Only SIGINT / SIGTERM stop everything (or, with ``--on-failure stop``, for scripts, the first
exit): each child gets SIGTERM (it closes its session in a ``finally`` and the driver leaves
the robot holding) and is killed if still there after ``--grace`` seconds.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from cdmp.apps.launcher import (
    Launcher,
    OnFailure,
    ProcessGroup,
    RestartPolicy,
    Spec,
)
from cdmp.config import CellConfig, load_cell, override
from cdmp.errors import ConfigError

__all__ = ["ProcessGroup", "Spec", "Launcher", "process_specs", "launcher_from_args", "main"]


def _cdmp(*args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", "cdmp.apps.cli", *args)


def process_specs(args: argparse.Namespace) -> list[Spec]:
    """The processes of a launch without a cell file, in start order (driver first): the
    default cell with the command line's options over it (:meth:`CellConfig.process_argv`);
    the library and the supervisor only where their packages are installed.

    Raises:
        ConfigError: an option the cell does not allow (names the key).
    """
    supervised = not args.no_supervisor
    cell = override(CellConfig(), {
        "namespace": args.ns, "bus.zenoh_config": args.zenoh_config or "",
        "driver.kind": args.driver, "driver.sim.lockstep": bool(args.lockstep),
        "driver.sim.pair": bool(getattr(args, "pair", False)),
        **({} if getattr(args, "command_timeout", None) is None else {
            "driver.command_timeout": args.command_timeout}),
        "driver.sim.viewer": bool(args.viewer), "generator.rate": args.rate,
        "sensing.ideal": bool(getattr(args, "ideal_sensing", False)),
        "library.root": args.library or "",
        "library.enabled": supervised, "supervisor.enabled": supervised,
        **_fri_keys(args)})
    nice = cell.niceness()
    return [Spec(name, argv, nice[name]) for name, argv in cell.process_argv(_cdmp()).items()]


_FRI_EPILOG = """\
On a KUKA cell (or against a fake controller started on its own), e.g. in TORQUE client
command mode at a 2 ms send period:
  cdmp fri fake-controller --client-command-mode torque --send-period 0.002 &
  cdmp launch --driver fri --transport native --send-period 0.002 --command-mode torque
--transport fake (the default) needs nothing else: the driver starts a fake controller.
"""

_FRI_KEYS = {"transport": "driver.fri.transport", "host": "driver.fri.host",
             "fri_port": "driver.fri.port", "send_period": "driver.fri.send_period",
             "command_mode": "driver.fri.command_mode"}
"""``cdmp launch``'s FRI options and the cell keys they set."""


def _fri_keys(args: argparse.Namespace) -> dict[str, object]:
    """The ``driver.fri.*`` keys the command line sets (only those given)."""
    return {k: getattr(args, a) for a, k in _FRI_KEYS.items()
            if getattr(args, a, None) is not None}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cdmp launch", description=__doc__.split("\n\n")[0],
                                 epilog=_FRI_EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, metavar="FILE",
                    help="a cell file (cdmp.config): the processes, namespace, bus and restart "
                         "policy; the process options below do not combine with it, the "
                         "restart options override it")
    ap.add_argument("--driver", choices=("sim", "fri"), default=None,
                    help="the robot: MuJoCo simulation (default) or the Sunrise FRI driver")
    ap.add_argument("--transport", choices=("fake", "native", "pyfri"), default=None,
                    help="fri only (driver.fri.transport): fake (default: the driver starts "
                         "a fake controller on loopback), native (this repository's FRI "
                         "client) or pyfri (KUKA's client SDK); with native or pyfri the "
                         "robot is whatever sends FRI to --port")
    ap.add_argument("--host", default=None,
                    help="fri only (driver.fri.host): the controller's address; only its "
                         "datagrams are taken (default: the transport's)")
    ap.add_argument("--port", dest="fri_port", type=int, default=None, metavar="PORT",
                    help="fri only (driver.fri.port): the client's FRI port, 30200-30209 "
                         "(30200)")
    ap.add_argument("--send-period", type=float, default=None,
                    help="fri only (driver.fri.send_period): the robot's FRI send period [s], "
                         "0.001, 0.002, 0.005 or 0.01 (0.002); must match the robot's")
    ap.add_argument("--command-mode", choices=("position", "torque"), default=None,
                    help="fri only (driver.fri.command_mode): the client command mode the "
                         "Sunrise application opened the session with")
    ap.add_argument("--lockstep", action="store_true", help="sim only: lockstep clock")
    ap.add_argument("--pair", action="store_true",
                    help="with --lockstep: the generator runs in the driver's process "
                         "(cdmp pair; several times faster, the two restart together)")
    ap.add_argument("--viewer", action="store_true", help="sim only: MuJoCo viewer")
    ap.add_argument("--ideal-sensing", action="store_true",
                    help="sim only: the exact external torque and TCP wrench, no sensor model")
    ap.add_argument("--rate", type=float, default=None, help="generator rate [Hz] (1000)")
    ap.add_argument("--command-timeout", type=float, default=None,
                    help="driver watchdog (driver.command_timeout): hold after this long "
                         "without a valid command [s] (0.02)")
    ap.add_argument("--ns", default=None, help="robot namespace (iiwa)")
    ap.add_argument("--library", default=None, help="library root folder")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--no-supervisor", action="store_true",
                    help="start only the driver and the generator")
    ap.add_argument("--grace", type=float, default=None, help="shutdown grace [s] (5)")
    ap.add_argument("--on-failure", choices=[p.value for p in OnFailure], default=None,
                    help="restart a process that died (default), or stop them all (scripts)")
    d = RestartPolicy()
    ap.add_argument("--backoff", type=float, default=None,
                    help=f"delay before a first restart, doubling with each further one [s] "
                         f"({d.backoff:g})")
    ap.add_argument("--backoff-max", type=float, default=None,
                    help=f"the restart delay's cap [s] ({d.backoff_max:g})")
    ap.add_argument("--max-restarts", type=int, default=None,
                    help=f"restarts allowed within --restart-window, then the process is "
                         f"given up ({d.max_restarts})")
    ap.add_argument("--restart-window", type=float, default=None,
                    help=f"window of --max-restarts [s] ({d.window:g})")
    ap.add_argument("--no-driver-restart", action="store_true",
                    help="leave a dead driver down (an ERROR event says so) instead of "
                         "restarting it")
    return ap


_PROCESS_OPTIONS = ("driver", "lockstep", "pair", "viewer", "ideal_sensing", "rate",
                    "command_timeout", "ns", "library", "zenoh_config", "no_supervisor", *_FRI_KEYS)


def _flag(option: str) -> str:
    """The command-line flag of an ``argparse`` destination."""
    return "--port" if option == "fri_port" else f"--{option.replace('_', '-')}"


def launcher_from_args(args: argparse.Namespace) -> Launcher:
    """The :class:`Launcher` of a ``cdmp launch`` command line (nothing started).

    Raises:
        ConfigError: a bad cell file (the message names the key), or process options given
            together with ``--config``.
    """
    restart = {"backoff": args.backoff, "backoff_max": args.backoff_max,
               "max_restarts": args.max_restarts, "window": args.restart_window}
    if args.config is not None:
        mixed = [_flag(o) for o in _PROCESS_OPTIONS if getattr(args, o) is not None
                 and getattr(args, o) is not False]
        if mixed:
            raise ConfigError(f"{' '.join(mixed)}: the cell file {args.config!r} describes the "
                              "processes; set them there", value=mixed)
        cell = load_cell(args.config)
        r = cell.launcher.restart
        policy = RestartPolicy(**{k: v if v is not None else default for (k, v), default in
                                  zip(restart.items(), (r.backoff, r.backoff_max, r.limit,
                                                         r.window), strict=True)})
        argvs = cell.process_argv(_cdmp(), cell_file=args.config)  # the supervisor reads it
        nice = cell.niceness()
        specs = [Spec(name, argv, nice[name]) for name, argv in argvs.items()]
        return Launcher(specs, ns=cell.namespace, zenoh_config=cell.bus.zenoh_config or None,
                        env={**os.environ, **cell.environment()},
                        on_failure=args.on_failure or r.on_failure, policy=policy,
                        restart_driver=not args.no_driver_restart,
                        stagger=cell.launcher.stagger,
                        grace=args.grace if args.grace is not None else cell.launcher.grace)
    if args.driver == "fri" and (args.lockstep or args.viewer or args.pair):
        raise ConfigError("--lockstep, --pair and --viewer are sim options", value="fri")
    fri = [_flag(a) for a in _FRI_KEYS if getattr(args, a, None) is not None]
    if fri and args.driver != "fri":
        raise ConfigError(f"{' '.join(fri)}: FRI options, but the driver is "
                          f"{args.driver or 'sim'!r}: add --driver fri", value=fri,
                          allowed="--driver fri")
    args = argparse.Namespace(**{**vars(args), "driver": args.driver or "sim",
                                 "rate": 1000.0 if args.rate is None else args.rate,
                                 "ns": args.ns or "iiwa"})
    policy = RestartPolicy(**{k: v for k, v in restart.items() if v is not None})
    return Launcher(process_specs(args), ns=args.ns, zenoh_config=args.zenoh_config,
                    on_failure=args.on_failure or OnFailure.RESTART, policy=policy,
                    restart_driver=not args.no_driver_restart,
                    grace=5.0 if args.grace is None else args.grace)


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.config is None and args.driver == "fri" and (args.lockstep or args.viewer
                                                          or args.pair):
        ap.error("--lockstep, --pair and --viewer are sim options")
    if args.config is None and args.pair and not args.lockstep:
        ap.error("--pair runs a lockstep cell: add --lockstep")
    launcher = launcher_from_args(args)
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        launcher.start()
        print("launched: " + ", ".join(f"{n} (pid {p})" for n, p in launcher.pids().items()),
              flush=True)
        rc = launcher.run(stop)
    finally:
        launcher.stop()
    print("stopped: " + ", ".join(f"{n}={c}" for n, c in launcher.exit_codes.items()),
          flush=True)
    return rc

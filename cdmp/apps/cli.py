"""``cdmp``: the command line of compliant-dmp.

Every subcommand has ``--help``; errors exit non-zero with one line saying what was wrong.
Subcommands import their module only when they run, so ``cdmp --help`` is instant, and a
command whose optional dependency is missing (``matplotlib`` for plots and reports,
``movement_primitives`` for ``cdmp bench dmp``, ``cryptography`` for ``cdmp certs``) says which
extra to install instead of failing with a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from cdmp.errors import CdmpError

__all__ = ["BENCHES", "CLIENT", "COMMANDS", "main"]

CLIENT = "controller.client"
"""The module of the operator commands: one request each to the supervisor."""

# name -> (module, one-line help). Each module has ``main(argv) -> int``.
COMMANDS: dict[str, tuple[str, str]] = {
    "driver": ("drivers.cli", "run a driver process (sim: MuJoCo iiwa; fri: Sunrise FRI stub)"),
    "fri": ("drivers.fri.cli", "FRI tools: fake-controller, a fake Sunrise controller on FRI's "
            "wire protocol"),
    "generator": ("generator.process", "run the fixed-rate DMP generator process"),
    "pair": ("cdmp.apps.pair", "the lockstep sim driver and the generator in one process "
             "(fast lockstep)"),
    "supervisor": ("controller.process", "run the supervisor process"),
    "library": ("library.service", "run the library service, or manage the library"),
    "launch": ("cdmp.apps.launch", "start driver, generator, supervisor and library together"),
    "mode": (CLIENT, "set the supervisor mode"),
    "teach": (CLIENT, "start or stop recording a hand-guided demonstration"),
    "learn": (CLIENT, "learn a stored demonstration into a labelled primitive"),
    "run": (CLIENT, "run a task file (or one primitive) in autonomous mode"),
    "goal": (CLIENT, "change the running primitive's goal online"),
    "pause": (CLIENT, "pause the running task (the arm holds on its path)"),
    "resume": (CLIENT, "resume after a pause, a collision retreat or a fault ack"),
    "skip": (CLIENT, "skip the held task step and go on with the next"),
    "abort": (CLIENT, "abort the task and hold"),
    "ack": (CLIENT, "acknowledge a fault (FAULT -> HOLD)"),
    "stop": (CLIENT, "stop motion and hold"),
    "status": (CLIENT, "print the status of every process"),
    "telemetry": ("cdmp.apps.telemetry", "show live telemetry; --record FILE writes MCAP"),
    "view": ("cdmp.apps.view", "a live 3D view in Foxglove fed from the bus; --replay FILE.mcap"),
    "plot": ("cdmp.apps.plot", "draw the standard figures from a recorded MCAP file"),
    "demo": ("cdmp.apps.demo", "headless end-to-end demo: teach, learn, run, collide, report"),
    "experiments": ("cdmp.apps.experiments", "reproduce the thesis's chapter-5 experiments"),
    "router": ("cdmp.apps.router", "a Zenoh router session for hosts without zenohd"),
    "certs": ("cdmp.apps.certs", "throwaway mTLS certificates and secure profiles for a cell"),
    "deploy": ("cdmp.apps.units", "a cell's systemd units, documented cell file, check"),
    "model": ("cdmp.apps.model", "the robot model in other formats: urdf [--gripper]"),
}
BENCHES: dict[str, tuple[str, str]] = {
    "bus": ("cdmp.apps.bench_bus", "round trip between two processes, ours vs raw Zenoh"),
    "dmp": ("cdmp.apps.bench_dmp", "DMP learning and stepping vs movement_primitives"),
    "loop": ("cdmp.apps.bench_loop", "the 1 kHz driver-generator loop: latency, jitter, memory"),
    "soak": ("cdmp.apps.bench_soak", "long real-time run with tasks and collisions"),
    "fri": ("cdmp.apps.bench_fri", "the FRI link: cycle timing and latency against the fake"),
    "contact": ("cdmp.apps.bench_contact", "unplanned contacts in lockstep: contact time, "
                "peak, force left; false collisions"),
}
# options the operator commands take before their name (``cdmp status --ns robot2``)
_CLIENT_VALUE_OPTIONS = ("--ns", "--zenoh-config")
_CLIENT_FLAGS = ("--json",)
# an optional dependency -> the extra that installs it
_EXTRAS = {"matplotlib": "tools", "movement_primitives": "bench", "pytransform3d": "bench",
           "scipy": "bench", "cryptography": "deploy",
           "foxglove": "view"}



def _parser(commands, benches) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="cdmp",
        description="compliant-dmp: teach, learn and run compliant DMP tasks on a KUKA iiwa.",
    )
    ap.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, text) in commands.items():
        sub.add_parser(name, help=text, add_help=False)
    bench = sub.add_parser("bench", help="benchmarks that print figures (assert nothing)")
    bsub = bench.add_subparsers(dest="bench", metavar="BENCH")
    for name, (_, text) in benches.items():
        bsub.add_parser(name, help=text, add_help=False)
    return ap


def _client_argv(op: str, rest: list[str]) -> list[str]:
    """``cdmp <op> [args] [--ns NS] [--zenoh-config F] [--json]`` as the client parses it:
    its session options stand before the operation's name, wherever the user wrote them."""
    front: list[str] = []
    back: list[str] = []
    i = 0
    while i < len(rest):
        arg = rest[i]
        if arg == "--":
            back += rest[i:]
            break
        if arg in _CLIENT_FLAGS or ("=" in arg and arg.split("=", 1)[0] in _CLIENT_VALUE_OPTIONS):
            front.append(arg)
        elif arg in _CLIENT_VALUE_OPTIONS and i + 1 < len(rest):
            front += rest[i:i + 2]
            i += 1
        else:
            back.append(arg)
        i += 1
    return [*front, op, *back]


def main(argv: list[str] | None = None) -> int:
    # one BLAS thread: on a 2-core robot PC a second one only fights the 1 kHz loops
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    commands, benches = COMMANDS, BENCHES
    ap = _parser(commands, benches)
    verbose = 0
    while argv[:1] and argv[0] in ("-v", "-vv", "--verbose"):  # global flags come first
        verbose += 2 if argv.pop(0) == "-vv" else 1
    if argv[:1] in (["-h"], ["--help"]) or not argv:
        ap.print_help()
        return 0 if argv else 2
    args, _ = ap.parse_known_args(argv[:2] if argv[:1] == ["bench"] else argv[:1])
    logging.basicConfig(
        level=logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    if args.command is None:
        ap.print_help()
        return 2
    if args.command == "bench":
        if args.bench is None:
            ap.parse_args(["bench", "--help"])
        module, rest_argv = benches[args.bench][0], argv[2:]
    else:
        module, rest_argv = commands[args.command][0], argv[1:]
        if module == CLIENT:
            rest_argv = _client_argv(args.command, rest_argv)
    name = " ".join(argv[:2] if args.command == "bench" else argv[:1])
    try:
        mod = importlib.import_module(module)
        return int(mod.main(rest_argv) or 0)
    except CdmpError as e:
        print(f"cdmp {name}: error: {e}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as e:
        missing = (e.name or "").split(".")[0]
        if missing not in _EXTRAS:
            raise
        print(f"cdmp {name}: error: needs the optional package {missing!r}: "
              f"pip install 'compliant-dmp[{_EXTRAS[missing]}]'", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

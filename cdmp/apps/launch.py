"""``cdmp launch``: start the process group; one Ctrl-C stops them all, cleanly.

The launcher never opens a Zenoh session itself (so starting children is always safe); it
starts each process with ``subprocess`` (fork + exec), driver first, and watches them. If one
exits, the others are stopped and the launcher exits non-zero, naming it. On SIGINT / SIGTERM it
sends SIGTERM to every child (each closes its session in a ``finally`` and the driver leaves
the robot holding), waits, and kills what is left after ``--grace`` seconds.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

__all__ = ["ProcessGroup", "process_specs", "main"]


@dataclass(frozen=True)
class Spec:
    name: str
    argv: tuple[str, ...]


def _cdmp(*args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", "cdmp.apps.cli", *args)


def process_specs(args: argparse.Namespace) -> list[Spec]:
    """The processes of a launch, in start order (driver first)."""
    common = ["--ns", args.ns] + (["--zenoh-config", args.zenoh_config]
                                  if args.zenoh_config else [])
    if args.driver == "sim":
        driver = ["driver", *common, "sim"] + (["--lockstep"] if args.lockstep else []) + (
            ["--viewer"] if args.viewer else [])
    else:
        driver = ["driver", *common, "fri"]
    specs = [Spec("driver", _cdmp(*driver)),
             Spec("generator", _cdmp("generator", *common, "--rate", str(args.rate)))]
    if not args.no_supervisor:
        from importlib.util import find_spec

        if find_spec("library.service") is not None:
            lib = ["library", "serve", *common] + (["--root", args.library] if args.library
                                                   else [])
            specs.append(Spec("library", _cdmp(*lib)))
        if find_spec("controller.process") is not None:
            specs.append(Spec("supervisor", _cdmp("supervisor", *common)))
    return specs


class ProcessGroup:
    """Children started in order and stopped together."""

    def __init__(self, specs: list[Spec], *, env: dict[str, str] | None = None) -> None:
        self.specs = specs
        self.env = dict(os.environ if env is None else env)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, *, stagger: float = 0.3) -> None:
        for spec in self.specs:
            self.procs[spec.name] = subprocess.Popen(spec.argv, env=self.env)
            time.sleep(stagger)

    def exited(self) -> tuple[str, int] | None:
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None:
                return name, rc
        return None

    def stop(self, grace: float = 5.0) -> dict[str, int]:
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp launch", description=__doc__.split("\n\n")[0])
    ap.add_argument("--driver", choices=("sim", "fri"), default="sim",
                    help="the robot: MuJoCo simulation or the Sunrise FRI driver")
    ap.add_argument("--lockstep", action="store_true", help="sim only: lockstep clock")
    ap.add_argument("--viewer", action="store_true", help="sim only: MuJoCo viewer")
    ap.add_argument("--rate", type=float, default=1000.0, help="generator rate [Hz]")
    ap.add_argument("--ns", default="iiwa", help="robot namespace")
    ap.add_argument("--library", default=None, help="library root folder")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--no-supervisor", action="store_true",
                    help="start only the driver and the generator")
    ap.add_argument("--grace", type=float, default=5.0, help="shutdown grace [s]")
    args = ap.parse_args(argv)
    if args.driver == "fri" and (args.lockstep or args.viewer):
        ap.error("--lockstep and --viewer are sim options")

    group = ProcessGroup(process_specs(args))
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    group.start()
    print("launched: " + ", ".join(f"{n} (pid {p.pid})" for n, p in group.procs.items()),
          flush=True)
    rc = 0
    while not stop.wait(0.2):
        gone = group.exited()
        if gone is not None:
            print(f"cdmp launch: {gone[0]} exited with code {gone[1]}; stopping the others",
                  file=sys.stderr)
            rc = 1
            break
    codes = group.stop(args.grace)
    print("stopped: " + ", ".join(f"{n}={c}" for n, c in codes.items()), flush=True)
    return rc

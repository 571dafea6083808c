"""``cdmp driver sim|fri``: run a driver process."""

from __future__ import annotations

import argparse
import json
import threading
from typing import Any

from cdmp.bus import Bus
from cdmp.config import SensingConfig
from cdmp.config.schema import build
from cdmp.errors import ConfigError
from cdmp.rt import install_stop_signals, realtime_priority, tune_gil
from drivers.contract import EXTRAPOLATE_CYCLES
from drivers.fri.driver import FRI_OPS, make_backend
from drivers.mujoco.driver import SIM_OPS, SimBackend
from drivers.runtime import DriverRuntime

__all__ = ["main", "parser", "backend_of"]


def parser(prog: str = "cdmp driver",
           description: str = "Run a driver process.") -> argparse.ArgumentParser:
    """The driver's command line (``cdmp pair`` takes the same after its own options)."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--ns", default="iiwa", help="robot namespace (default iiwa)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--command-timeout", type=float, default=0.02,
                    help="watchdog: hold after this long without a valid command [s]")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run under SCHED_FIFO at priority N (1-99; default 0: normal)")
    ap.add_argument("--extrapolate-cycles", type=int, default=EXTRAPOLATE_CYCLES, metavar="N",
                    help="a missing command is extrapolated for at most N cycles, then held "
                         f"(0: sample and hold; default {EXTRAPOLATE_CYCLES})")
    sub = ap.add_subparsers(dest="kind", required=True, metavar="KIND")
    sim = sub.add_parser("sim", help="the MuJoCo-simulated iiwa 14")
    sim.add_argument("--lockstep", action="store_true",
                     help="one driver cycle per received command (deterministic, fast)")
    sim.add_argument("--heartbeat", type=float, default=0.05,
                     help="lockstep: with no command for this long, publish the last state "
                          "again, so the generator re-sends a lost command [s] (default 0.05)")
    sim.add_argument("--cycle-ms", type=float, default=1.0,
                     help="driver cycle: one command and one state per this many ms of "
                          "physics (whole 1 ms steps, sample-and-hold; default 1)")
    sim.add_argument("--viewer", action="store_true", help="open the MuJoCo passive viewer")
    sim.add_argument("--scene", default=None, help="scene MJCF (default: packaged scene.xml)")
    sim.add_argument("--q0", default=None, help="start joints as a JSON list [rad]")
    sim.add_argument("--ideal-sensing", action="store_true",
                     help="publish the exact external torque and TCP wrench (no sensor model)")
    sim.add_argument("--sensing-seed", type=int, default=0, metavar="N",
                     help="seed of the sensor model's bias, mass errors, drift and noise "
                          "(default 0)")
    sim.add_argument("--sensing", default=None, metavar="JSON",
                     help="sensor model parameters as a JSON table of the cell file's "
                          "[sensing] keys (noise, bias, drift, drift_time, mass_error, "
                          "friction, friction_velocity, cutoff); default the cell's defaults")
    sim.add_argument("--burndy", nargs="*", type=float, metavar="X Y Z [YAW]", default=None,
                     help="the burndy-connector scene (thesis 5.8), optionally with the "
                          "connector's position [m] and yaw [rad]")
    fri = sub.add_parser("fri", help="the Sunrise FRI driver (fake controller by default)")
    fri.add_argument("--host", default=None, help="FRI controller host")
    fri.add_argument("--port", type=int, default=None, help="FRI port (30200-30209)")
    fri.add_argument("--send-period", type=float, default=None, help="FRI send period [s]")
    fri.add_argument("--transport", choices=("fake", "native", "pyfri"), default="fake",
                     help="native: this repository's FRI client (pure Python); pyfri: KUKA's "
                          "client SDK; fake (default): native, starting a fake controller "
                          "on loopback when none is sending")
    fri.add_argument("--command-mode", choices=("position", "torque"), default=None,
                     help="FRI client command mode: position (default: Sunrise's joint "
                          "impedance, setpoint stiffness ignored) or torque (the joint "
                          "impedance law of each setpoint computed every FRI cycle; Sunrise "
                          "at joint impedance stiffness 0)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    backend, ops, lockstep, heartbeat = backend_of(args)
    tune_gil()
    realtime_priority(args.rt_priority)  # before the session: Zenoh's threads inherit it
    stop = threading.Event()
    install_stop_signals(stop)
    with Bus("driver", ns=args.ns, config=args.zenoh_config) as bus:
        DriverRuntime(backend, bus, lockstep=lockstep, command_timeout=args.command_timeout,
                      sim_ops=ops, heartbeat=heartbeat,
                      extrapolate_cycles=args.extrapolate_cycles).run(stop)
    return 0


def backend_of(args: argparse.Namespace) -> tuple[Any, tuple[str, ...], bool, float]:
    """The backend of parsed :func:`parser` arguments, with its control-surface operations,
    lockstep and heartbeat [s].

    Raises:
        ConfigError: a flag out of its range (named).
    """
    if not 0.002 <= args.command_timeout <= 1.0:
        raise ConfigError(f"--command-timeout {args.command_timeout} outside [0.002, 1] s")
    if not 0 <= args.extrapolate_cycles <= 20:
        raise ConfigError(f"--extrapolate-cycles {args.extrapolate_cycles} outside [0, 20]",
                          value=args.extrapolate_cycles, allowed=(0, 20))
    if args.kind == "sim":
        q0 = json.loads(args.q0) if args.q0 else None
        burndy = None
        if args.burndy is not None:
            if len(args.burndy) not in (0, 3, 4):
                raise ConfigError("--burndy takes nothing, X Y Z, or X Y Z YAW",
                                  value=args.burndy)
            burndy = {"pos": args.burndy[:3] or None,
                      "yaw": args.burndy[3] if len(args.burndy) > 3 else None}
        if not 0.005 <= args.heartbeat <= 5.0:
            raise ConfigError(f"--heartbeat {args.heartbeat} outside [0.005, 5] s",
                              value=args.heartbeat, allowed=(0.005, 5.0))
        if args.command_timeout <= 2e-3 * args.cycle_ms:
            raise ConfigError(f"--command-timeout {args.command_timeout} s must exceed two "
                              f"driver cycles ({args.cycle_ms:g} ms)")
        backend = SimBackend(args.scene, q0=q0, viewer=args.viewer, burndy=burndy,
                             cycle_ms=args.cycle_ms, sensing=_sensing(args))
        return backend, SIM_OPS, args.lockstep, args.heartbeat
    return make_backend(args), FRI_OPS, False, 0.05


def _sensing(args: argparse.Namespace) -> SensingConfig:
    """The sensor model of the sim driver's flags (checked as the cell file's keys are).

    Raises:
        ConfigError: ``--sensing`` is not a JSON table, names an unknown key or a bad value
            (the message names ``sensing.<key>``), or a bad ``--sensing-seed``.
    """
    table: dict = {}
    if args.sensing is not None:
        try:
            table = json.loads(args.sensing)
        except ValueError as e:
            raise ConfigError(f"--sensing is not JSON: {e}", value=args.sensing) from None
        if not isinstance(table, dict) or {"ideal", "seed"} & set(table):
            raise ConfigError("--sensing takes a JSON table of the model's keys (ideal and "
                              "seed are --ideal-sensing and --sensing-seed)",
                              value=args.sensing)
    return build(SensingConfig, {**table, "ideal": args.ideal_sensing,
                                 "seed": args.sensing_seed}, SensingConfig.PATH)

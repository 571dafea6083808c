"""Operator commands: ``cdmp mode|teach|learn|run|stop|status`` (and goal, pause, resume,
skip, abort, ack), each one request to the supervisor over the bus.

Every command prints the supervisor's answer and exits 0, or prints its error and exits 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from cdmp.bus import Bus
from cdmp.errors import BusError, ConfigError, ProtocolError
from cdmp.protocol import DriverInfo, Mode, SimRequest, SupervisorRequest, decode
from drivers.capabilities import Capabilities
from library.task import load_task

__all__ = ["main", "request", "launcher_status", "driver_capabilities"]


def request(bus: Bus, op: str, args: dict | None = None, *, timeout: float = 30.0) -> dict:
    """One supervisor request; returns its data or raises SupervisorError-like BusError."""
    reply = bus.request(bus.keys.supervisor(op), SupervisorRequest(
        op=op, stamp=time.time(), args=args or {}), timeout=timeout)
    if not reply.ok:
        raise BusError(f"supervisor refused {op}: {reply.error}", value=reply.error)
    return reply.data or {}


def launcher_status(bus: Bus, *, wait: float = 1.0) -> dict | None:
    """The view of ``cdmp launch`` (``<ns>/launcher/status``: per process pid, state,
    restarts, last exit), or ``None`` when no launcher answers within ``wait`` [s] (processes
    started one by one). A new session finds the launcher through gossip, so an unanswered
    query is tried again until ``wait`` runs out."""
    deadline = time.monotonic() + wait
    while True:
        try:
            reply = bus.request(bus.keys.launcher_status, SimRequest(op="status"), timeout=2.0)
        except BusError:
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.1)
            continue
        if not reply.ok:
            raise BusError(f"launcher refused status: {reply.error}", value=reply.error)
        return reply.data or {}


def driver_capabilities(bus: Bus, *, wait: float = 2.0) -> dict | None:
    """What the running driver announces on ``<ns>/driver/info``
    (:meth:`~drivers.capabilities.Capabilities.summary`), or ``None`` when no driver answers
    within ``wait`` [s].

    Raises:
        BusError: the driver's answer is not a valid DriverInfo.
    """
    deadline = time.monotonic() + wait
    while True:
        for r in bus.session.get(bus.keys.driver_info, timeout=max(0.2, min(1.0, wait))):
            if r.ok is None:
                continue
            try:
                info = decode(r.ok.payload, DriverInfo)
            except ProtocolError as e:
                raise BusError(f"unreadable DriverInfo: {e}", value=str(e)) from None
            return Capabilities.from_info(info).summary()
        if time.monotonic() >= deadline:  # a new session finds the driver through gossip
            return None
        time.sleep(0.1)


def _print_driver(view: dict | None) -> None:
    if not view:
        print("driver: capabilities not announced (no driver running?)")
        return
    print(f"driver: {view.get('driver')} ({view.get('detail')})")
    print(f"  honours: {', '.join(view.get('capabilities') or []) or 'nothing optional'}")
    for cap, why in (view.get("lacking") or {}).items():
        print(f"  lacks:   {cap}: the {view.get('driver')} driver {why}")
    if view.get("fixed_stiffness") is not None:
        print(f"  fixed joint stiffness: {view['fixed_stiffness']} N m/rad")


def _print_launcher(view: dict | None) -> None:
    if view is None:
        print("launcher: none answered (processes started one by one?)")
        return
    pol = view.get("policy", {})
    print(f"launcher: pid {view.get('pid')}, on failure: {view.get('on_failure')} (at most "
          f"{pol.get('max_restarts')} restarts in {pol.get('window_s')} s, backoff "
          f"{pol.get('backoff_s')}-{pol.get('backoff_max_s')} s)")
    for name, p in (view.get("processes") or {}).items():
        line = (f"  {name:<11} {p.get('state', '?'):<10} pid {p.get('pid')!s:<7} "
                f"restarts {p.get('restarts')}")
        if p.get("last_exit") is not None or p.get("last_exit_ago_s") is not None:
            code = p.get("last_signal") or f"code {p.get('last_exit')}"
            line += f"  last exit: {code}, {p.get('last_exit_ago_s')} s ago"
        print(line)


def _floats(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        values = json.loads(text) if text.strip().startswith("[") else [
            float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"expected comma-separated numbers, got {text!r}") from None
    return [float(v) for v in values]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cdmp", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ns", default="iiwa", help="robot namespace")
    ap.add_argument("--zenoh-config", default=None)
    ap.add_argument("--json", action="store_true", help="print the answer as JSON")
    sub = ap.add_subparsers(dest="op", required=True)
    p = sub.add_parser("mode", help="set the mode")
    p.add_argument("mode", choices=[m.value for m in (Mode.IDLE, Mode.HAND_GUIDANCE,
                                                      Mode.ROBOT_GUIDANCE, Mode.HOLD)])
    p.add_argument("--primitive", help="ROBOT_GUIDANCE: the primitive to guide along")
    p.add_argument("--space", choices=("joint", "task"), default="task")
    p = sub.add_parser("teach", help="record a demonstration in HAND_GUIDANCE")
    p.add_argument("action", choices=("start", "stop"))
    p.add_argument("--name", help="demonstration name (start)")
    p.add_argument("--label", default="", help="label (start)")
    p = sub.add_parser("learn", help="learn a demonstration into a primitive")
    p.add_argument("demo")
    p.add_argument("--name", help="primitive name (default: the demo's)")
    p.add_argument("--label", default="")
    p.add_argument("--n-kernels", type=int, default=50)
    p.add_argument("--regressor", choices=("ridge", "lwr"), default=None)
    p = sub.add_parser("run", help="run a task (library name or TOML file) or a primitive")
    p.add_argument("task", help="task name in the library, a .toml file, or a primitive name")
    p.add_argument("--primitive", action="store_true", help="TASK names one primitive")
    p.add_argument("--space", choices=("joint", "task"), default=None)
    p.add_argument("--goal", default=None, help="goal override, comma-separated")
    p.add_argument("--tau", type=float, default=None)
    p.add_argument("--start-at", type=float, default=None, metavar="T",
                   help="the first step, a primitive, starts at robot time T [s] (held "
                        "until then; a lockstep run that starts at a set time after a sim "
                        "reset repeats)")
    p = sub.add_parser("goal", help="change the running primitive's goal online")
    p.add_argument("goal", help="comma-separated values (joint rad, or task x,y,z[,quat])")
    for name, text in (("pause", "pause the running task"), ("resume", "resume after a "
                       "pause, retreat or timeout"), ("skip", "skip the held step"),
                       ("abort", "abort the task"), ("stop", "stop motion and hold"),
                       ("ack", "acknowledge a fault"), ("status", "print the status")):
        sub.add_parser(name, help=text)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    op, payload = args.op, {}
    if op == "mode":
        payload = {"mode": args.mode}
        if args.primitive:
            payload.update(primitive=args.primitive, space=args.space)
    elif op == "teach":
        payload = {"action": args.action}
        if args.name:
            payload["name"] = args.name
        if args.label:
            payload["label"] = args.label
    elif op == "learn":
        payload = {"demo": args.demo, "n_kernels": args.n_kernels, "label": args.label}
        if args.name:
            payload["name"] = args.name
        if args.regressor:
            payload["regressor"] = args.regressor
    elif op == "run":
        path = Path(args.task)
        if args.primitive:
            payload = {"primitive": args.task}
        elif path.suffix == ".toml" and path.is_file():
            payload = {"task_body": load_task(path).to_dict()}
        else:
            payload = {"task": args.task}
        for key in ("space", "tau", "start_at"):
            if getattr(args, key) is not None:
                payload[key] = getattr(args, key)
        if args.goal is not None:
            payload["goal"] = _floats(args.goal)
    elif op == "goal":
        payload = {"goal": _floats(args.goal)}
    with Bus(None, ns=args.ns, config=args.zenoh_config) as bus:
        if op != "status":
            data = request(bus, op, payload)
        else:  # the supervisor's status, and the launcher's view even if the former is gone
            try:
                data, refused = request(bus, op, payload), None
            except BusError as e:
                data, refused = {}, e
            if not data.get("driver"):  # the supervisor has none: ask the driver itself
                data["driver"] = driver_capabilities(bus)
            data["launcher"] = launcher_status(bus)
            if refused is not None:
                if args.json:
                    print(json.dumps(data, default=str))
                else:
                    _print_driver(data["driver"])
                    _print_launcher(data["launcher"])
                raise refused
    if args.json:
        print(json.dumps(data, default=str))
    else:
        for k, v in data.items():
            if k == "launcher":
                _print_launcher(v)
            elif k == "driver":  # what the driver can do: shown by status only
                if op == "status":
                    _print_driver(v)
            else:
                print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

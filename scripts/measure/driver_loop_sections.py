"""Where the loop thread of a running real-time sim driver spends its CPU time, by section,
with a real generator answering it over the bus: the gap between the driver's cycle warm in
one process (``loop_stage_cpu.py``) and the same code in the cell.

Runs :class:`~drivers.runtime.DriverRuntime` on a real :class:`~drivers.mujoco.driver.
SimBackend` in this process (a real Zenoh session, a ``cdmp generator`` process on a private
port) with each section wrapped in a ``thread_time`` accumulator: the backend's cycle
(physics and measurement), the guard's ``offer``, the state built, its encoding, the state
``put``, the rate's sleep and the command ``take``. After 12 s it measures a 10 s window
and prints, per driver cycle, the CPU time of each section [us] and of the whole process.
The wrapping adds about a microsecond per section.

    nice -n 10 .venv/bin/python scripts/measure/driver_loop_sections.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cdmp.rate as rate_mod
import drivers.runtime as runtime_mod
from cdmp.bus import Bus, Latest, free_base_port
from cdmp.rt import tune_gil
from drivers.mujoco.driver import SIM_OPS, SimBackend

_T = time.thread_time
_ACC: dict[str, float] = {}


def _timed(name, f):
    def timed(*args, **kw):
        t0 = _T()
        try:
            return f(*args, **kw)
        finally:
            _ACC[name] = _ACC.get(name, 0.0) + _T() - t0

    return timed


def main() -> int:
    port = free_base_port()
    os.environ["CDMP_BUS_PORT"] = str(port)
    gen = subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", "generator"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rate_mod.Rate.sleep = _timed("rate_sleep", rate_mod.Rate.sleep)
    Latest.take_stamped = _timed("take", Latest.take_stamped)
    runtime_mod.encode = _timed("encode", runtime_mod.encode)
    tune_gil()  # as `cdmp driver` does
    stop = threading.Event()
    cycles = [0]
    window: dict = {}
    try:
        with Bus("driver") as bus:
            control = bus.control_publisher

            def control_publisher(key):
                pub = control(key)

                class _Pub:
                    put = staticmethod(_timed("state_put", pub.put))

                return _Pub()

            bus.control_publisher = control_publisher
            backend = SimBackend()
            backend.cycle = _timed("backend_cycle", backend.cycle)
            rt = runtime_mod.DriverRuntime(backend, bus, sim_ops=SIM_OPS,
                                           on_cycle=lambda m: cycles.__setitem__(0,
                                                                                 cycles[0] + 1))
            rt.core.offer = _timed("offer", rt.core.offer)
            rt.core.state = _timed("state", rt.core.state)

            def measure() -> None:
                time.sleep(12.0)
                _ACC.clear()
                n0, p0, w0 = cycles[0], time.process_time(), time.monotonic()
                time.sleep(10.0)
                window.update(n=cycles[0] - n0, cpu=time.process_time() - p0,
                              wall=time.monotonic() - w0, acc=dict(_ACC))
                stop.set()

            threading.Thread(target=measure, daemon=True).start()
            rt.run(stop)
    finally:
        gen.terminate()
        gen.wait(20)
    n = max(window["n"], 1)
    print(json.dumps({
        "cycles": window["n"], "wall_s": round(window["wall"], 2),
        "process_us_per_cycle": round(window["cpu"] / n * 1e6, 1),
        "loop_sections_us_per_cycle": {k: round(v / n * 1e6, 1) for k, v in sorted(
            window["acc"].items(), key=lambda kv: -kv[1])},
        "loadavg": Path("/proc/loadavg").read_text().split()[:3]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

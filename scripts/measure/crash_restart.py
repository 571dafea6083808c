"""Issue 16 item 3: SIGKILL each restartable process of a real ``cdmp launch`` cell mid-task.

For each of generator, supervisor and library: start ``cdmp launch --driver sim`` on a free
loopback port, teach a seeded random reach by the scripted hand, learn it, run it, kill the
process 30-60 % of the way along, then answer as an operator at the command line (``cdmp ack``,
``cdmp resume``) and wait for the task. One JSON line per process:

- ``hold_robot_s``: robot time from the kill until the arm is held (generator: the driver's
  HOLD; supervisor: the generator's PAUSED; library: the primitive in flight DONE);
  ``None`` in lockstep for the generator (the robot clock stops with it);
- ``back_wall_s``: wall time from the kill to the new pid with its liveliness token;
- the supervisor's mode after the kill, whether the other pids are unchanged, the task's end.

    .venv/bin/python scripts/measure/crash_restart.py SEED [--lockstep]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.bus import Bus, free_base_port
from cdmp.protocol import DriverStatus, GeneratorState, Mode, Space
from controller.client import launcher_status

CLI = (sys.executable, "-m", "cdmp.apps.cli")


def pids(port: int) -> dict[str, int]:
    with Bus(None, port=port) as bus:
        return {n: p["pid"] for n, p in launcher_status(bus, wait=5.0)["processes"].items()}


def kill_one(victim: str, rng, lockstep: bool) -> dict:
    port, lib = free_base_port(), tempfile.mkdtemp()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    argv = [*CLI, "launch", "--driver", "sim", "--library", lib, *(
        ["--lockstep"] if lockstep else [])]
    launch = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        with Cell.attach(port=port, ready_timeout=90, record=True) as cell:  # every state
            off = tuple(rng.uniform([0.04, -0.12, -0.10], [0.12, 0.12, -0.03]))
            dur = float(rng.uniform(2.5, 3.5))
            cell.mode(Mode.HAND_GUIDANCE)
            cell.teach("reach", cell.path_from_here([off, off], [dur, 1.0]))
            taught_end = np.array(cell.state().tcp_pose[:3])
            cell.learn("reach")
            cell.mode(Mode.IDLE)
            cell.sim.reset()
            cell.wait_robot(0.3)
            cell.run(primitive="reach", space=Space.TASK, threshold=0.005)
            cell.wait_mode(Mode.AUTONOMOUS)
            cell.wait_robot(float(rng.uniform(0.3, 0.6)) * dur)
            before = pids(port)
            t_robot0, t0 = cell.robot_time(), time.monotonic()
            os.kill(before[victim], signal.SIGKILL)
            hold = back = None
            while time.monotonic() < t0 + 20 and (hold is None or back is None):
                s, g = cell.state(), cell.generator()
                if hold is None and (
                        (victim == "generator" and s.status is DriverStatus.HOLD)
                        or (victim == "supervisor" and g and g.state is GeneratorState.PAUSED)
                        or (victim == "library" and g and g.state in (
                            GeneratorState.DONE, GeneratorState.IDLE))):
                    hold = s.robot_time - t_robot0
                if back is None:
                    with Bus(None, port=port) as bus:
                        view = launcher_status(bus, wait=0.5)
                        if (view and view["processes"][victim]["pid"] not in (
                                None, before[victim]) and victim in bus.alive_processes(0.5)):
                            back = time.monotonic() - t0
                time.sleep(0.002)
            try:
                mode = cell.wait_mode(Mode.FAULT, timeout=10).mode
            except Exception:  # the library: a one-step task may just end
                mode = cell.status().mode
            after = pids(port)
            if mode is Mode.FAULT:
                time.sleep(1.0)
                for op in ("ack", "resume"):
                    subprocess.run([*CLI, op], env=env, capture_output=True, timeout=60,
                                   check=True)
            cell.wait_mode(Mode.IDLE, timeout=120)
            end = np.array(cell.state().tcp_pose[:3])
            return {"victim": victim, "lockstep": lockstep, "hold_robot_s": hold,
                    "back_wall_s": back, "mode_after_kill": mode.value,
                    "others_untouched": all(after[n] == before[n] for n in before
                                            if n != victim),
                    "task_done": "task_done" in [e.kind for e in cell.events()],
                    "end_from_taught_mm": float(np.linalg.norm(end - taught_end) * 1e3)}
    finally:
        launch.send_signal(signal.SIGINT)
        try:
            launch.wait(20)
        except subprocess.TimeoutExpired:
            launch.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seed", type=int)
    ap.add_argument("--lockstep", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    for victim in ("generator", "supervisor", "library"):
        print(json.dumps(kill_one(victim, rng, args.lockstep)), flush=True)


if __name__ == "__main__":
    main()

"""The operator at the command line: ``cdmp goal``, ``pause``, ``resume``, ``skip``, ``abort``
and ``ack`` (each a real ``python -m cdmp.apps.cli`` process) on a running lockstep cell
(driver sim, generator, library, supervisor). What happened is judged on the supervisor's
status and events and on the driver's states, in robot time."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from support import next_generator_status

from cdmp.apps.cell import Cell
from cdmp.protocol import GeneratorState, Mode
from generator import fit

pytestmark = pytest.mark.scenario

DT = 0.001
SWING = np.array([0.35, -0.25, -0.3, 0.35, 0.3, 0.3, 0.4])  # keeps the TCP above the table
T_SWING = 4.0  # [s] long enough for a command-line process to land mid-motion
RAMP_S = 0.3  # [s] the generator's pause ramp (0.2 s) and some
TASK = {"name": "out-and-back", "steps": [
    {"kind": "primitive", "primitive": "out", "space": "joint", "threshold": 0.01},
    {"kind": "primitive", "primitive": "back", "space": "joint", "threshold": 0.01},
]}


def cdmp(procs, *args: str, ok: bool = True) -> dict | str:
    """Run ``cdmp OP --json ARGS`` on the cell's bus; its answer (or, with ``ok=False``, the
    error it printed: the command must have failed)."""
    op, *rest = args
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", op, "--json", *rest],
                          env=procs.env, capture_output=True, text=True, timeout=120)
    took = f"after {time.monotonic() - t0:.1f} s"
    if not ok:
        assert done.returncode == 1, f"cdmp {' '.join(args)} did not fail {took}: {done.stdout}"
        return done.stderr
    assert done.returncode == 0, f"cdmp {' '.join(args)} failed {took}: {done.stderr}"
    return json.loads(done.stdout)


def _cell(procs, client, tmp_path, *, pair: bool) -> Cell:
    op = Cell.attach(bus=client, record=True, ready_timeout=None)
    if pair:  # the lockstep driver and the generator in one process (cdmp pair)
        procs.start("pair", "pair", "sim")
    else:
        procs.start("driver", "driver", "sim", "--lockstep")
        procs.start("generator", "generator")
    procs.start("library", "library", "serve", "--root", str(tmp_path / "library"))
    procs.start("supervisor", "supervisor")
    op.wait_ready()
    op.wait_mode(Mode.IDLE, timeout=30)
    return op


@pytest.fixture
def cell(procs, client, tmp_path):
    return _cell(procs, client, tmp_path, pair=True)


@pytest.fixture
def cell_of_processes(procs, client, tmp_path):
    """The driver and the generator as two processes (one of them is killed)."""
    return _cell(procs, client, tmp_path, pair=False)


def _swing(q_from: np.ndarray, q_to: np.ndarray) -> dict:
    t = np.linspace(0.0, T_SWING, int(T_SWING / DT) + 1)
    s = 0.5 - 0.5 * np.cos(np.pi * t / T_SWING)
    return fit(t, q_from + s[:, None] * (q_to - q_from), n_kernels=40,
               groups={"joints": 7}).to_dict()


def _start_out_and_back(op: Cell) -> np.ndarray:
    """Store out (q0 -> q0 + SWING) and back, start the task; returns q0 [rad]."""
    q0 = np.array(op.state().q_cmd)
    op.library.put("primitive", "out", _swing(q0, q0 + SWING))
    op.library.put("primitive", "back", _swing(q0 + SWING, q0))
    op.events()
    op.run(TASK)
    return q0


def _running(op: Cell, primitive: str, below: float = 1.0) -> float:
    """Wait until ``primitive`` runs with its phase below ``below``; returns the phase."""
    return op.wait(lambda: (g := op.generator()) is not None and g.state is (
        GeneratorState.RUNNING) and g.primitive == primitive and g.phase < below and g.phase,
        timeout=60, what=f"{primitive!r} running below phase {below}")


def _kinds(events) -> list[str]:
    return [e.kind for e in events]


def _steps_done(events) -> list[str]:
    return [e.message.split("'")[1] for e in events if e.kind == "step_done"]


def test_goal_pause_and_resume_from_the_command_line_finish_the_task_at_the_new_goal(
        cell, procs):
    op = cell
    mark = op.mark()
    q0 = _start_out_and_back(op)
    _running(op, "out", below=0.95)
    new_goal = q0 + 0.6 * SWING
    answer = cdmp(procs, "goal", "--", ",".join(f"{v:.6f}" for v in new_goal))
    assert answer["mode"] == Mode.AUTONOMOUS.value, answer
    # pause: HOLD; once the speed has ramped down (0.2 s) the phase stands still for half a
    # second of robot time, and the setpoint with it
    answer = cdmp(procs, "pause")
    assert answer["mode"] == Mode.HOLD.value, answer
    op.wait_generator(GeneratorState.PAUSED, timeout=30)
    op.wait_robot(RAMP_S)
    paused = next_generator_status(op)
    held_from = op.mark()
    op.wait_robot(0.5)
    still = next_generator_status(op)
    assert still.state is GeneratorState.PAUSED and abs(still.phase - paused.phase) < 1e-9
    q_held = np.array([s.q_cmd for s in op.recorded(held_from).states])
    assert np.abs(q_held - q_held[0]).max() < 1e-6, "the setpoint moved while paused"
    assert op.status().mode is Mode.HOLD
    # resume: the same motion goes on from there (the phase keeps falling), the task ends
    assert cdmp(procs, "resume")["mode"] == Mode.AUTONOMOUS.value
    # (the CLI's processes take wall time while the lockstep cell runs several times faster:
    # the pause may land near the end of "out", so the phase falls by up to half what is left,
    # or "out" ends; a fresh-clone CI run timed out waiting for 0.05 more)
    drop = min(0.05, 0.5 * paused.phase)
    op.wait(lambda: (g := op.generator()) is not None and (
        g.primitive != "out" or g.phase < paused.phase - drop),
        timeout=60, what="the phase moving on after resume")
    op.wait_mode(Mode.IDLE, timeout=180)
    events = op.events()
    assert "task_done" in _kinds(events) and "goal_change" in _kinds(events), _kinds(events)
    assert _steps_done(events) == ["out", "back"]
    # "out" went to the new goal, never to its learned one; "back" brought the arm home
    q = np.array([s.q for s in op.recorded(mark).states])
    to_new = np.abs(q - new_goal).max(axis=1).min()
    to_old = np.abs(q - (q0 + SWING)).max(axis=1).min()
    assert to_new < 0.02, f"the arm came no closer than {to_new:.4f} rad to the new goal"
    assert to_old > 0.1, f"the arm came within {to_old:.4f} rad of the learned goal"
    op.wait_robot(0.3)
    assert np.abs(np.array(op.state().q) - q0).max() < 0.01


def test_skip_goes_on_with_the_next_step_and_abort_ends_the_task(cell, procs):
    op = cell
    # nothing to resume, skip or acknowledge while IDLE: refused, with the reason
    assert "resume needs HOLD" in cdmp(procs, "resume", ok=False)
    assert "skip needs HOLD" in cdmp(procs, "skip", ok=False)
    assert "no fault to acknowledge" in cdmp(procs, "ack", ok=False)
    q0 = _start_out_and_back(op)
    _running(op, "out", below=0.9)
    assert cdmp(procs, "pause")["mode"] == Mode.HOLD.value
    op.wait_generator(GeneratorState.PAUSED, timeout=30)
    # skip the held "out": "back" runs next, from where the arm stands
    assert cdmp(procs, "skip")["mode"] == Mode.AUTONOMOUS.value
    _running(op, "back", below=0.9)
    assert cdmp(procs, "abort")["mode"] == Mode.IDLE.value
    op.wait_mode(Mode.IDLE, timeout=30)
    op.wait_robot(RAMP_S)  # the generator ramps the speed down
    stopped = op.mark()
    op.wait_robot(1.0)
    events = op.events()
    assert "task_done" not in _kinds(events) and _steps_done(events) == [], _kinds(events)
    status = op.status()
    assert status.mode is Mode.IDLE and status.task == "", status
    # the arm stays where the abort left it: mid-way, not home and not at the swing's end
    q = np.array([s.q_cmd for s in op.recorded(stopped).states])
    assert np.abs(q - q[-1]).max() < 1e-3, "the arm kept moving after abort"
    assert np.abs(q[-1] - q0).max() > 0.02 and np.abs(q[-1] - (q0 + SWING)).max() > 0.02


def test_after_a_collision_the_supervisor_waits_and_cdmp_resume_finishes_the_task(
        cell, procs):
    op = cell
    op.mode(Mode.HAND_GUIDANCE)
    way = op.path_from_here([(0.0, 0.125, 0.0), (0.0, 0.125, 0.0)], [1.2, 1.2])
    op.teach("reach", way)
    op.learn("reach", name="reach")
    op.mode(Mode.IDLE)
    demo_end = np.array(op.state().tcp_pose[:3])
    op.sim.reset()
    op.wait_robot(0.3)
    p = np.array(op.state().tcp_pose[:3])
    op.sim.obstacle_add("wall", size=[0.1, 0.02, 0.15], pos=[p[0], p[1] + 0.14, p[2]],
                        clearance=0.02)
    op.events()
    op.run({"name": "reach-and-wait", "steps": [
        {"kind": "primitive", "primitive": "reach", "space": "task", "threshold": 0.005},
        {"kind": "wait", "seconds": 0.2},
    ]})
    op.wait_mode(Mode.RETREAT, timeout=60)
    held = op.wait_mode(Mode.HOLD, timeout=60)
    assert "waiting for the operator" in held.message, held.message
    assert held.step == 0 and held.n_steps == 2, held
    op.wait_robot(0.5)
    assert op.status().mode is Mode.HOLD  # it waits: nothing happens without the operator
    assert "collision" in _kinds(op.events())
    op.sim.obstacle_remove("wall")
    assert cdmp(procs, "resume")["mode"] == Mode.AUTONOMOUS.value
    op.wait_mode(Mode.IDLE, timeout=180)
    events = op.events()
    assert "task_done" in _kinds(events), _kinds(events)
    assert _steps_done(events) == ["reach"]
    assert np.linalg.norm(np.array(op.state().tcp_pose[:3]) - demo_end) < 0.015


def test_cdmp_ack_clears_the_fault_of_a_killed_generator_and_resume_finishes(cell_of_processes,
                                                                            procs):
    op = cell_of_processes
    q0 = _start_out_and_back(op)
    _running(op, "out", below=0.6)
    procs.kill("generator", signal.SIGKILL)
    status = op.wait_mode(Mode.FAULT, timeout=30)
    assert "generator" in status.fault, status.fault
    assert "resume needs HOLD" in cdmp(procs, "resume", ok=False)
    procs.start("generator-2", "generator")
    op.wait(lambda: (g := op.generator()) is not None and g.state is GeneratorState.IDLE,
            timeout=60, what="the restarted generator")
    op.wait_robot(0.3)
    assert op.status().mode is Mode.FAULT  # nothing clears on its own
    assert cdmp(procs, "ack")["mode"] == Mode.HOLD.value
    assert cdmp(procs, "resume")["mode"] == Mode.AUTONOMOUS.value
    op.wait_mode(Mode.IDLE, timeout=180)
    events = op.events()
    assert "task_done" in _kinds(events), _kinds(events)
    op.wait_robot(0.3)
    assert np.abs(np.array(op.state().q) - q0).max() < 0.01

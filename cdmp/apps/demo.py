"""``cdmp demo``: the whole product, headless, in one command (thesis 5.8, in simulation).

1. Launch driver (MuJoCo iiwa 14 with the burndy-connector scene, lockstep clock), generator,
   library (a temporary folder) and supervisor as separate processes on a private loopback bus.
2. Teach the three primitives of the thesis's validation task by scripted hand guidance:
   ``reach-object-vicinity`` (taught towards another goal, as in the thesis),
   ``go-down-extended-pose`` and ``turn-and-pull``; learn each into a labelled primitive.
3. Run the task: open, reach (with its goal moved to above the connector, Table 5.11's change),
   go down, grasp, turn and pull. Success: the connector is out of its socket.
4. Run it again; a crate appears in the reach path while the arm moves (like the operator's
   stopping hand of 5.7, clear of the arm): the robot slows, detects the collision, retreats
   and holds; the crate is removed and the operator resumes: the task completes.
5. Print a summary table and write a report (markdown, PNG figures, offscreen MuJoCo renders).

Exits 0 only if both task runs succeeded.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.apps.collision_frame import FORCE_SCALE, render_collision
from cdmp.apps.report import write_demo_report
from cdmp.errors import CdmpError
from cdmp.protocol import GripperAction, Mode, RetreatPolicy, Space
from cdmp.robot.kinematics import Kinematics

__all__ = ["main", "run_demo", "launch_cell", "teach_all", "teach_one", "task_for",
           "run_task", "reach_waypoints", "PRIMITIVES", "TASK_REACH_OFFSET", "PULL_FORCE_LIMIT",
           "GRASP_FORCE_LIMIT"]

PRIMITIVES = ("reach-object-vicinity", "go-down-extended-pose", "turn-and-pull")
PULL_FORCE_LIMIT = 100.0
"""Turning and pulling the connector is planned contact: the TCP force it may take before it
counts as a collision at once [N] (the task step's ``force_limit``; the thesis's force-gated
law still watches it). Turning against the end stop reads over 27 N at the TCP."""
GRASP_FORCE_LIMIT = 20.0
"""Going down around the connector, the open fingers may brush it: planned contact [N]."""


def _say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def _pose(v) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, float)
    return v[:3], v[3:7]


def _ik_q(pos, quat, q0=None) -> list[float]:
    kin = Kinematics.from_mjcf()
    q, _ = kin.ik(kin.q_home if q0 is None else np.asarray(q0), pos, quat)
    return np.asarray(q).tolist()


# Where the demonstration of reach-object-vicinity ends, relative to the approach pose the task
# moves its goal to [m]: nearer the robot, beyond the approach on the housing's side and above.
# A modified DMP whose goal moves by dg bends its path by about dg (1 - s), most of it early (s
# falls exponentially), while the arm is still beside the housing. A demonstration ending at
# approach + [-0.10, +0.14, +0.06] (nearer the centre plane y = 0) made the run's goal move
# towards the housing's side, and the palm swung into the housing's flank for connector poses
# a few cm nearer the centre plane than nominal (4 of 10 randomised 5.8 runs). From this offset
# the goal moves away from the flank and down instead, and the path bends away from the housing.
TASK_REACH_OFFSET = (-0.06, -0.08, 0.12)


def reach_waypoints(cell: Cell, poses: dict, *,
                    offset=TASK_REACH_OFFSET) -> np.ndarray:
    """The hand's path for ``reach-object-vicinity`` from the current TCP pose: up and back,
    clear of the housing, to ``approach + offset``, a point near the device (not the object
    itself, as in the thesis). Rows ``[t, x, y, z, qw, qx, qy, qz]``."""
    approach_p, approach_q = _pose(poses["approach"])
    home = np.array(cell.state().tcp_pose)
    offset = np.array(offset, dtype=float)
    if approach_p[1] > 0.0:  # a connector left of the centre plane: its housing is mirrored
        offset[1] = -offset[1]
    taught_goal = approach_p + offset
    lift = np.array([home[0] - 0.14, home[1] + 0.02, approach_p[2] + 0.16])
    return np.array([
        [0.0, *home[:3], *home[3:]],
        [2.0, *lift, *approach_q],
        [4.5, *taught_goal, *approach_q],
    ])


def teach_all(cell: Cell, poses: dict, *, say: Callable[[str], None] = _say) -> dict:
    """Hand-guide the three demonstrations and learn them. Returns per-primitive reports."""
    approach_p, approach_q = _pose(poses["approach"])
    grasp_p, grasp_q = _pose(poses["grasp"])
    pulled_p, pulled_q = _pose(poses["pulled"])
    reports = {}

    # 1. reach-object-vicinity, taught to a point in front of the device
    way = reach_waypoints(cell, poses)
    reports[PRIMITIVES[0]] = teach_one(cell, PRIMITIVES[0], way, "reach the connector's area",
                                       say=say)

    # 2. go-down-extended-pose: the operator puts the arm above the connector and goes down
    cell.mode(Mode.IDLE)
    cell.sim.reset(_ik_q(approach_p, approach_q))
    cell.wait_robot(0.3)
    way = np.array([[0.0, *approach_p, *approach_q],
                    [1.5, *(approach_p + 0.55 * (grasp_p - approach_p)), *grasp_q],
                    [3.0, *grasp_p, *grasp_q]])
    reports[PRIMITIVES[1]] = teach_one(cell, PRIMITIVES[1], way, "go down to the connector",
                                       say=say)

    # 3. turn-and-pull: turn about the connector axis, then pull (taught slowly, thesis 5.8)
    turned_p = grasp_p
    turned_q = pulled_q
    way = np.array([[0.0, *grasp_p, *grasp_q],
                    [3.0, *turned_p, *turned_q],
                    [3.6, *turned_p, *turned_q],
                    [5.6, *pulled_p, *pulled_q]])
    reports[PRIMITIVES[2]] = teach_one(cell, PRIMITIVES[2], way, "turn and pull", say=say)
    cell.mode(Mode.IDLE)
    return reports


def teach_one(cell: Cell, name: str, way: np.ndarray, label: str, *,
              say: Callable[[str], None] = _say, **learn_params) -> dict:
    """Hand-guide one demonstration along ``way`` and learn it (``learn_params``: the
    supervisor's fit parameters)."""
    cell.mode(Mode.HAND_GUIDANCE)
    demo = cell.teach(name, way, label=label, hold=0.4)
    learned = cell.learn(name, name=name, label=label, **learn_params)
    end = np.array(cell.state().tcp_pose[:3])
    say(f"taught {name!r}: {demo['duration']:.2f} s, mean hand force "
        f"{demo['mean_tcp_force']:.2f} N; learned in {learned['learn_ms']:.1f} ms, "
        f"max RMSE {max(learned['rmse']):.2e}; TCP reached {np.round(end, 3).tolist()}")
    return {"demo": demo, "learned": learned, "demo_end": end.tolist()}


def task_for(poses: dict) -> dict:
    approach_p, _ = _pose(poses["approach"])
    return {"name": "burndy", "description": "thesis 5.8 in simulation", "steps": [
        {"kind": "gripper", "action": GripperAction.OPEN},
        {"kind": "primitive", "primitive": PRIMITIVES[0], "space": Space.TASK,
         "goal": approach_p.tolist(), "threshold": 0.006, "timeout": 40.0},
        {"kind": "primitive", "primitive": PRIMITIVES[1], "space": Space.TASK,
         "goal": list(poses["grasp"]), "threshold": 0.004, "timeout": 30.0,
         "force_limit": GRASP_FORCE_LIMIT},
        {"kind": "gripper", "action": GripperAction.GRASP},
        {"kind": "wait", "seconds": 0.3},
        {"kind": "primitive", "primitive": PRIMITIVES[2], "space": Space.TASK,
         "goal": list(poses["pulled"]), "threshold": 0.008, "timeout": 60.0,
         "retreat": RetreatPolicy.RETRACE, "force_limit": PULL_FORCE_LIMIT},
    ]}


def run_task(cell: Cell, task: dict, *,
             obstacle: dict | PathObstacle | None = None,
             stop: threading.Event | None = None) -> dict:
    """Run ``task`` from the start pose and wait for its end. ``obstacle``: the sim's
    ``obstacle add`` arguments (placed before the run) or a :class:`PathObstacle` (appears
    while the robot moves); on the collision's HOLD the operator removes it and resumes.

    Raises:
        CdmpError: ``stop`` was set while the task ran (the caller is being stopped).
    """
    appears = obstacle if isinstance(obstacle, PathObstacle) else None
    cell.mode(Mode.IDLE)
    cell.sim.reset()
    cell.wait_robot(0.3)
    if obstacle is not None and appears is None:
        cell.sim.obstacle_add(**obstacle)
    if appears is not None:
        appears.setup()
    name = None if obstacle is None else appears.name if appears else obstacle["name"]
    cell.events()
    marks = cell.mark()
    t0 = cell.robot_time()
    cell.run(task)
    # a status from after the run's reply: the newest one received may still be the IDLE
    # from before it, and the loop below took that for the task's end (5.8 failed a run "after
    # 0 of 3 primitives" in a loaded suite)
    cell.wait_mode(Mode.AUTONOMOUS, Mode.RETREAT, Mode.HOLD, Mode.IDLE, timeout=30,
                   after=time.time())
    collision = None
    result_extra: dict = {}
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        if stop is not None and stop.is_set():
            raise CdmpError("stopped while the task ran", value=task.get("name"))
        pending = appears is not None and appears.where is None
        if pending:
            appears()
        st = cell.status()
        if pending and st.mode in (Mode.RETREAT, Mode.HOLD, Mode.IDLE, Mode.FAULT):
            appears(final=True)  # where it is, before the mode is judged
        if st.mode is Mode.RETREAT and "contacts" not in result_extra:
            result_extra["contacts"] = cell.sim.contacts()
        placed = obstacle is not None and (appears is None or appears.where is not None)
        if st.mode is Mode.HOLD and placed and collision is None:
            collision = {"t": cell.robot_time() - t0, "step": st.step}
            _say(f"collision detected in step {st.step + 1}: the robot slowed, retreated and "
                 "holds; the operator removes the obstacle and resumes")
            cell.sim.obstacle_remove(name)
            cell.wait_robot(0.2)
            cell.resume()
            cell.wait_mode(Mode.AUTONOMOUS)
        elif st.mode is Mode.HOLD:
            break  # timed out step without a collision
        if st.mode in (Mode.IDLE, Mode.FAULT) and cell.robot_time() > t0 + 0.5:
            break
        time.sleep(0.01 if pending else 0.05)
    if appears is not None and appears.cue and appears.where is None and not appears.refused:
        appears.refused.append("the TCP never reached the window's points")
    events = cell.events()
    states, telem = cell.recorded(marks)
    burndy = cell.sim.burndy()
    done = [e for e in events if e.kind == "step_done"]
    ok = any(e.kind == "task_done" for e in events) and bool(burndy["disconnected"])
    result = {"ok": ok, "events": events, "states": states, "telemetry": telem,
              "burndy": burndy, "steps": [(e.message, (e.data or {}).get("duration"))
                                          for e in done],
              "duration": cell.robot_time() - t0, "t0": t0, "collision": collision,
              **result_extra}
    if appears is not None:
        result["obstacle"] = appears.spec()
        result["obstacle_at"] = appears.at  # the TCP's arc fraction when it appeared
        result["obstacle_refused"] = list(appears.refused)
    if collision is not None and cell.recording is True:  # figures of 1 ms states
        force = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in states])
        t = np.array([s.robot_time for s in states])
        window = t <= t0 + collision["t"]  # from the start to the hold after the retreat
        contact = (force > 5.0) & window
        result["peak_contact_force"] = float(force[window].max()) if window.any() else 0.0
        # the impact itself is a spike of a few cycles; the 10 ms mean says what was pressed
        smooth = np.convolve(force, np.ones(10) / 10.0, mode="same")
        result["peak_contact_force_10ms"] = float(smooth[window].max()) if window.any() else 0.0
        result["contact_duration"] = float(np.sum(np.diff(t)[contact[1:]])) if t.size > 1 else 0.0
    return result


OBSTACLE_SIZE = [0.04, 0.04, 0.04]  # the crate's half sizes [m]
CUE_POINTS = 26  # the points of its window a path obstacle tries to appear at (2 % apart)
CUE_RADIUS = 0.05  # ...once the TCP is this near one and past it along the path [m] (the
# path may be a plan the arm tracks centimetres off: 5.7's)
CUE_POLL_S = 0.05  # what its cue did is asked for at most this often, wall time [s]


class PathObstacle:
    """An obstacle that appears in a path while the robot runs along it: :meth:`setup` before
    the run, then call it on every poll; once the TCP is ``window[0]`` along ``path`` (by arc
    length), the simulator puts the obstacle on the path ``lead`` ahead of the TCP, at the
    first such point (up to ``window[1]``) where it finds it at least ``clearance`` from
    every link (an obstacle overlapping the arm would press on it at once, not be run into).
    A reach folds the arm back along its own forearm, so no point of its path is clear of the
    arm standing at the start: the obstacle can only come mid-motion.

    After the run: ``where`` (``None`` if it never found a place), ``at`` (the TCP's arc
    fraction then) and ``refused`` (the first few refusals, why).
    """

    def __init__(self, cell: Cell, path: np.ndarray, *, name: str = "crate",
                 size=OBSTACLE_SIZE, window: tuple[float, float] = (0.3, 0.8),
                 lead: float = 0.10, clearance: float = 0.01, cue: bool = True) -> None:
        self.cell, self.name, self.size = cell, name, list(size)
        self.cue = cue  # False: placed by this client when a poll sees the TCP (see __call__)
        self.window, self.lead, self.clearance = window, lead, clearance
        self.path = np.asarray(path, dtype=float).reshape(-1, 3)
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(seg)]) / max(float(seg.sum()), 1e-9)
        self.where: np.ndarray | None = None
        self.at = float("nan")
        self.refused: list[str] = []

    def setup(self) -> None:
        """Cue the obstacle in the simulator before the run (:meth:`SimControls.obstacle_cue`):
        it waits parked and, in the physics step the TCP reaches each of up to
        :data:`CUE_POINTS` points of the window in turn (within :data:`CUE_RADIUS` and past
        it along the path), tries the path point ``lead`` ahead of it. Placed by this client
        once a poll saw the TCP in the window, it appeared tens of milliseconds of robot time
        late, somewhere else every run."""
        self._cued, self._trigger = False, []
        if not self.cue:
            return
        if len(self.path) < 2:
            self.refused.append("no path to put the obstacle on")
            return
        lo, hi = np.searchsorted(self.arc, self.window)
        nears, starts, across = [], [], []
        last = len(self.path) - 1
        for i in np.unique(np.linspace(lo, min(hi, last), CUE_POINTS).astype(int)):
            ahead = np.flatnonzero(np.linalg.norm(self.path[i:] - self.path[i], axis=1)
                                   >= self.lead)
            tangent = self.path[min(i + 1, last)] - self.path[max(i - 1, 0)]
            if ahead.size and np.linalg.norm(tangent) > 1e-9:
                nears.append(self.path[i])
                starts.append(self.path[i + int(ahead[0])])
                across.append(tangent)
                self._trigger.append(float(self.arc[i]))
        if not starts:
            self.refused.append(f"no path point {self.lead} m ahead in the window")
            return
        try:
            self.cell.sim.obstacle_cue(self.name, size=self.size, near=np.array(nears),
                                       radius=CUE_RADIUS, starts=np.array(starts),
                                       ends=np.array(starts), speed=1.0,
                                       clearance=self.clearance, across=np.array(across))
            self._starts, self._cued = starts, True
        except CdmpError as e:
            self.refused.append(str(e))

    def __call__(self, *, final: bool = False) -> None:
        """What the cue did, once it has (``where``, ``at``, ``refused``); asked at most every
        :data:`CUE_POLL_S`, but when ``final``. Without ``cue``: placed here, once a poll
        sees the TCP in the window, ``lead`` ahead of the measured TCP on the path (for a
        path that is a plan the arm tracks centimetres off, where a cue on the plan's points
        would fire elsewhere: 5.7's)."""
        if not self.cue:
            self._poll()
            return
        if not hasattr(self, "_cued"):  # not set up before the run: cue it now
            self.setup()
        if self.where is not None or not self._cued or self.refused:
            return
        now = time.monotonic()
        if not final and now - getattr(self, "_asked", -math.inf) < CUE_POLL_S:
            return  # (a request the driver's loop serves: not on every 10 ms poll)
        self._asked = now
        report = self.cell.sim.obstacle_cues().get(self.name, {})
        if report.get("state") == "placed":
            k = int(report["start"])
            self.where, self.at = np.asarray(self._starts[k]), self._trigger[k]
        elif report.get("state", "waiting") != "waiting":
            self.refused.append(str(report.get("why", report.get("state"))))

    def _poll(self) -> None:
        if self.where is not None or len(self.path) < 2:
            return
        tcp = np.array(self.cell.state().tcp_pose[:3])
        i = int(np.argmin(np.linalg.norm(self.path - tcp, axis=1)))
        if not self.window[0] <= self.arc[i] <= self.window[1]:
            return
        ahead = np.flatnonzero(np.linalg.norm(self.path[i:] - tcp, axis=1) >= self.lead)
        if not ahead.size:
            return
        where = self.path[i + int(ahead[0])]
        try:
            self.cell.sim.obstacle_add(self.name, shape="box", size=self.size,
                                       pos=where.tolist(), clearance=self.clearance)
        except CdmpError as e:
            if len(self.refused) < 5:
                self.refused.append(f"{self.arc[i]:.2f}: {e}")
            return
        self.where, self.at = where, float(self.arc[i])

    def spec(self) -> dict:
        """The obstacle as the sim's ``obstacle add`` arguments (once placed)."""
        return {"name": self.name, "shape": "box", "size": self.size,
                "pos": None if self.where is None else self.where.tolist()}


def _reach_path(run: dict) -> np.ndarray:
    """TCP positions of a run's reach step (step 2 of the task), in order."""
    starts = [e.stamp for e in run["events"] if e.kind == "step_start" and "step 2/" in e.message]
    dones = [e.stamp for e in run["events"] if e.kind == "step_done" and "step 2:" in e.message]
    states = run["states"]
    if not (starts and dones and states):
        return np.zeros((0, 3))
    return np.array([s.tcp_pose[:3] for s in states if starts[0] <= s.stamp <= dones[0]])


def _snapshot(cell: Cell, out: Path, name: str) -> str | None:
    try:
        cell.sim.snapshot(str(out / name), camera="burndy", width=640, height=480, timeout=30)
        cell.wait_robot(0.2)  # the render paused the simulation: let the loop settle
        return name
    except CdmpError as e:
        _say(f"no render ({e})")
        return None


def _collision_picture(out: Path, run: dict, obstacle: dict, connector: dict) -> tuple | None:
    """The collision's picture (:func:`render_collision`) and its caption, or None."""
    name = "scene_collision.png"
    try:
        info = render_collision(out / name, run["states"], obstacle=obstacle,
                                connector=connector, t_end=run["t0"] + run["collision"]["t"])
    except Exception as e:  # noqa: BLE001 - a picture must never end the demo
        _say(f"no collision picture ({type(e).__name__}: {e})")
        return None
    caption = (f"The collision, re-posed from the recording at its peak sensed TCP force: "
               f"{info['force']:.1f} N at robot time {info['robot_time'] - run['t0']:.3f} s "
               f"into the run (red arrow, {FORCE_SCALE * 100:g} cm per N); the crate is "
               f"{info['clearance'] * 1e3:.1f} mm from {info['link']} at that pose")
    _say(caption)
    return name, caption


def launch_cell(*, burndy: list[float] | None = None, library: Path | None = None,
                say: Callable[[str], None] = _say, record: bool | str = True) -> Cell:
    """The demo's cell: lockstep sim with the burndy scene (at ``burndy`` = ``[x, y, z(,
    yaw)]``, or nominal), the generator in the driver's process (:mod:`cdmp.apps.pair`),
    recording (``record``: :class:`Cell`'s), on a free loopback port; ``library``: its root
    (default a temporary folder removed on close)."""
    return Cell.launch(lockstep=True, pair=True, burndy=True if burndy is None else burndy,
                       library=library, record=record, say=say)


def run_demo(out: Path, *, seed: int = 0, keep_library: bool = False) -> int:
    out.mkdir(parents=True, exist_ok=True)
    libdir = Path(tempfile.mkdtemp(prefix="cdmp-demo-lib-"))
    t_wall = time.monotonic()
    try:
        with launch_cell(library=libdir) as cell:
            poses = cell.sim.burndy()
            _say("system ready; connector at "
                 f"{np.round(poses['position'], 3).tolist()}")
            renders = [_snapshot(cell, out, "scene_start.png")]
            reports = teach_all(cell, poses)
            task = task_for(poses)
            _say("running the task with reach-object-vicinity's goal moved to the connector")
            run1 = run_task(cell, task)
            renders.append(_snapshot(cell, out, "scene_task_done.png"))
            if not run1["ok"]:
                for e in run1["events"]:
                    _say(f"  event {e.source}/{e.kind}: {e.message}")
                _say(f"  contacts at the collision: {run1.get('contacts')}")
            _say(f"task run: {'SUCCESS' if run1['ok'] else 'FAILED'} in "
                 f"{run1['duration']:.1f} s (connector disconnected: "
                 f"{run1['burndy']['disconnected']})")
            crate = PathObstacle(cell, _reach_path(run1), lead=0.2)
            _say("running again; a crate will appear in the reach path, 20 cm ahead of the "
                 "TCP once it is 30 % along")
            run2 = run_task(cell, task, obstacle=crate)
            renders.append(_snapshot(cell, out, "scene_after_collision_run.png"))
            if crate.where is not None:
                _say(f"the crate appeared at {np.round(crate.where, 3).tolist()} with the TCP "
                     f"{crate.at:.0%} along the reach path")
                if run2["collision"]:
                    renders.append(_collision_picture(out, run2, crate.spec(), poses))
            else:
                _say(f"the crate found no place clear of the arm: {crate.refused}")
            _say(f"obstacle run: {'SUCCESS' if run2['ok'] else 'FAILED'}"
                 + (f", peak contact force {run2.get('peak_contact_force', 0):.1f} N ("
                    f"{run2.get('peak_contact_force_10ms', 0):.1f} N over 10 ms), contact "
                    f"{run2.get('contact_duration', 0):.3f} s" if run2["collision"] else
                    " (no collision happened)"))
    finally:
        if not keep_library:
            shutil.rmtree(libdir, ignore_errors=True)

    summary = write_demo_report(out, reports=reports, runs={"task": run1, "obstacle": run2},
                                renders=[r for r in renders if r], wall=time.monotonic() - t_wall)
    print(summary, flush=True)
    _say(f"report: {out / 'report.md'}")
    ok = run1["ok"] and run2["ok"] and run2["collision"] is not None
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("demo-report"),
                    help="report folder (default ./demo-report)")
    ap.add_argument("--keep-library", action="store_true", help="keep the temporary library")
    args = ap.parse_args(argv)
    return run_demo(args.out, keep_library=args.keep_library)


if __name__ == "__main__":
    sys.exit(main())

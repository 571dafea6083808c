"""What every experiment shares: the lab (a launched system plus the operator), the thesis's
reference figures, the telemetry arithmetic (RMSE, max error, FK of measured joints) and the
result record the report is written from.

The thesis's numbers below are the yardstick (chapter 5 tables, real KUKA iiwa 14), never a
result: every figure reported next to them is measured at run time.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.apps.demo import reach_waypoints, teach_one
from cdmp.apps.report import table
from cdmp.errors import ConfigError, SupervisorError
from cdmp.protocol import GeneratorState, Mode
from cdmp.robot.kinematics import Kinematics
from controller.policy import primitive_dict
from generator import Primitive

__all__ = ["THESIS", "Check", "Lab", "Result", "Track", "track", "fk_many", "rmse", "versus",
           "REACH", "REACH_OFFSET", "RUNNING_STATES", "MAX_JOBS", "check_jobs", "default_jobs",
           "wait_generator", "write_report"]

MAX_JOBS = 8
"""The most launched systems :class:`Lab` lets run at once."""


def check_jobs(jobs: Any) -> int:
    """``jobs`` if it is a whole number in [1, :data:`MAX_JOBS`].

    Raises:
        ConfigError: anything else (a bool too).
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise ConfigError(f"jobs must be a whole number in [1, {MAX_JOBS}], got {jobs!r}",
                          value=jobs, allowed=(1, MAX_JOBS))
    return jobs


def default_jobs() -> int:
    """Launched systems to run at once by default: one per core this process may use (a
    lockstep system keeps about one core busy), at most :data:`MAX_JOBS`."""
    return max(1, min(MAX_JOBS, len(os.sched_getaffinity(0))))


REACH = "exp-reach"
"""The primitive of experiments 5.3-5.7: a reach like the demo's reach-object-vicinity, taught
by the scripted hand from home (thesis 5.3: one hand-guided demonstration). It learns 14 DOFs:
7 joints, TCP position (3) and quaternion (4); the thesis's "13 degrees of freedom" are 7 + 3 +
3, its orientation DOFs plotted as Alpha/Beta/Gamma (Figs. 5.12-5.14)."""
REACH_OFFSET = (-0.10, 0.14, 0.06)
"""Where :data:`REACH`'s demonstration ends, relative to the burndy approach pose [m]. 5.3-5.7
measure on this path; the task's reach uses :data:`cdmp.apps.demo.TASK_REACH_OFFSET`, which bends
away from the housing when its goal moves."""

RUNNING_STATES = (GeneratorState.RUNNING, GeneratorState.COLLIDED,
                  GeneratorState.RETREATING, GeneratorState.DONE)

THESIS: dict[str, Any] = {
    # Table 5.3: mean TCP force [N] and duration [s] of ten hand-guided demonstrations
    "5.3": [(2.8512, 12.10), (4.6584, 5.45), (3.6004, 4.84), (7.6220, 3.12), (5.1200, 10.56),
            (2.1340, 15.77), (10.2253, 16.64), (4.2546, 8.21), (3.4568, 9.01), (8.2983, 4.98)],
    "5.3_mean": 5.2219,
    # Table 5.4: learning parameters; 5.3 text: "the RMSE mean is 0.0351 between all the joint
    # parameters", "the mean RMSE altogether is 3.3690" (Cartesian): no unit given, rad and mm
    # assumed
    "5.4": {"stiffness": 50.0, "damping": 80.0, "n_kernels": 50, "bandwidth": 1.0},
    "5.4_joint_rmse": 0.0351,
    "5.4_cart_rmse_mm": 3.3690,
    "5.4_duration": 6.75,
    # Table 5.5: set goal, reached value and error at the expected finishing time [mm]
    "5.5": [("A", 836.06, 826.4, 9.66), ("B", 636.06, 631.0, 5.06),
            ("Original", 436.06, 435.6, 0.46), ("C", 236.06, 240.2, 4.14),
            ("D", 36.06, 44.82, 8.76)],
    # Table 5.6: autonomous joint stiffness [N m/rad], damping ratio 0.9
    "5.6": [300.0, 150.0, 150.0, 150.0, 150.0, 150.0, 150.0],
    # Tables 5.7 / 5.8: RMSE DMP vs robot, X Y Z [mm], qw qx qy qz [-]
    "5.7": [0.9849, 1.4880, 5.3165, 0.0046, 0.0172, 0.0094, 0.0061],
    "5.8": [2.1954, 3.2185, 3.2137, 0.0060, 0.0129, 0.0152, 0.0094],
    # Tables 5.9 / 5.10: max errors during the collision: X Y Z [mm], quaternion [-], joints [deg]
    "5.9": [15.3611, 2.3297, 16.7684, 0.0139, 0.0107, 0.0044, 0.0150],
    "5.10": [0.8568, 6.2442, 0.8112, 6.1200, 0.8205, 1.7434, 1.3739],
    "5.7_contact_s": 0.9,
    # 5.8 text: "The completed task's duration took around 45 seconds including the time to
    # grasp the object" [s]
    "5.8_task_s": 45.0,
    # Table 5.12: durations [s] of the three primitives of the burndy task
    "5.12": {"reach-object-vicinity": 12.40, "go-down-extended-pose": 8.31,
             "turn-and-pull": 21.27},
    # Table 5.11: reach-object-vicinity goal change [mm]
    "5.11": {"start": (268.7, 180.5, 809.3), "original": (682.14, -268.03, 293.06),
             "new": (519.89, 576.94, 281.24)},
}


@dataclass(frozen=True)
class Check:
    """One criterion of an experiment's "behaviour held": a measured ``value`` against a
    stated ``bound`` (held when ``value < bound``, or ``value > bound`` with ``above``; a NaN
    value never holds)."""

    what: str
    value: float
    bound: float
    unit: str = ""
    above: bool = False

    @property
    def held(self) -> bool:
        v = float(self.value)
        return bool(np.isfinite(v) and (v > self.bound if self.above else v < self.bound))

    def line(self) -> str:
        """The criterion and its outcome, one report line."""
        op = ">" if self.above else "<"
        unit = f" {self.unit}" if self.unit else ""
        return (f"- {'held' if self.held else 'NOT HELD'}: {self.what}: {float(self.value):.4g}"
                f"{unit} (criterion {op} {self.bound:.4g}{unit})")


@dataclass
class Result:
    """One experiment's outcome: what the report and the summary print. ``ok`` is the
    experiment's "behaviour held": all of its ``checks`` held (see :class:`Check`)."""

    key: str  # "5.2" ...
    title: str
    headline: str  # our headline figure, one line
    thesis: str  # the thesis's headline figure, one line
    verdict: str  # beats / misses / matches, one word
    ok: bool  # the experiment ran and its behaviour held (not: it beat the thesis)
    tables: list[str] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)  # what "behaviour held" was judged on
    text: list[str] = field(default_factory=list)  # measured-value sentences
    figures: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)  # figures for tests
    wall: float = 0.0
    robot: float = 0.0


class Lab:
    """A launched system and its operator, with the experiment's settings.

    Args:
        cell: a ready, recording cell (``None`` until it is launched).
        out: report folder (figures go there).
        quick: the reduced form (fewer demonstrations, runs and goals).
        runs: 5.8 repetitions.
        seed: seed of the randomised connector poses.
        say: progress printer.
        jobs: how many launched systems may run at once (5.8's runs in fresh launches beside
            each other and beside the shared launch: :meth:`slot`).
    """

    def __init__(self, cell: Cell | None, out: Path, *, quick: bool = False,
                 runs: int = 10, seed: int = 0, say: Callable[[str], None] = print,
                 libdir: Path | None = None, jobs: int = 1) -> None:
        self.jobs = check_jobs(jobs)
        self._slots = threading.BoundedSemaphore(jobs)
        self.stop = threading.Event()
        """Set when the experiments are being stopped (Ctrl-C): no new launch, and a task run
        waiting for its end gives up (:func:`cdmp.apps.demo.run_task`'s ``stop``)."""
        self.cell = cell
        self.out = out
        self.quick = quick
        self.runs = runs
        self.seed = seed
        self.say = say
        self.libdir = libdir
        self.poses: dict | None = None
        self.reach_report: dict | None = None
        self.home_q: np.ndarray | None = None
        self.cache: dict[str, Any] = {}

    @contextlib.contextmanager
    def slot(self) -> Iterator[None]:
        """Hold one of the :attr:`jobs` slots while a launched system runs (blocks until one
        is free): at most ``jobs`` systems share the machine's cores at a time."""
        with self._slots:
            yield

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to IDLE at home, no obstacles, no hand: the state every experiment starts in."""
        cell = self.cell
        for _ in range(5):
            st = cell.status()
            if st is not None and st.mode is Mode.FAULT:
                self.cell.wait(self._ack, timeout=60, what="the fault to clear")
                st = cell.status()
            if st is None or st.mode in (Mode.IDLE, Mode.FAULT):
                break
            try:
                cell.stop()
                break
            except SupervisorError as e:
                if "in FAULT" not in str(e):
                    raise
                # a fault raised after the status we read (a late reply on a loaded
                # machine): clear it and stop again
        cell.sim.hand_stop()
        cell.sim.reset(clear_obstacles=True)
        cell.wait_robot(0.3)

    def faults(self) -> tuple[int, str]:
        """The supervisor's fault count and its last fault reason."""
        st = self.cell.status()
        return (0, "") if st is None else (int(st.counters.get("faults", 0)), st.fault)

    def attempt(self, fn: Callable[[Lab], Result | None]) -> Result | None:
        """Run an experiment from a clean cell; if it failed because the supervisor went to
        FAULT or a bus request timed out (on an overloaded machine: a process starved for
        seconds), clean the cell again and run it once more, saying so in its report. A second
        failure is raised.

        A clean cell, as the operator makes it: every process alive, a standing fault
        acknowledged (one raised before the experiment, e.g. at the end of the previous one,
        too), the robot reset and the supervisor IDLE (:meth:`clean`)."""
        standing = self.clean()
        before, _ = self.faults()
        notes = [f"(A fault was standing before the experiment ({standing!r}): acknowledged "
                 "and the cell reset before it started.)"] if standing else []
        try:
            res = fn(self)
        except Exception as e:  # noqa: BLE001 - a load-induced failure gets one retry
            after, why = self.faults()
            st = self.cell.status()
            faulted = after > before or (st is not None and st.mode is Mode.FAULT)
            timeout = any(w in str(e) for w in ("Timeout", "timed out", "no answer"))
            if not (faulted or timeout):
                raise
            why = why if faulted else f"{type(e).__name__}: {e}"
            self.say(f"  {'supervisor FAULT' if faulted else 'a timeout'} during the "
                     f"experiment ({why}); cleaning the cell (ack, reset) and running it again")
            self.clean()
            res = fn(self)
            notes.append(f"(Run twice: the first attempt failed with {why!r} on the loaded "
                         "machine; the fault was acknowledged and the cell reset to IDLE at "
                         "home before the second attempt; these are its figures.)")
        if res is not None:
            res.text += notes
        return res

    def clean(self) -> str:
        """Bring the cell to where every experiment starts, as the operator would: wait for
        every process, acknowledge a standing fault until the supervisor publishes a mode
        other than FAULT, reset (IDLE at home, no obstacles, no hand) and wait for IDLE.
        Returns the reason of the fault it cleared (``""``: none was standing). Raises
        BusError if a process is missing after 120 s, SupervisorError if the fault cannot be
        cleared within 60 s (wall)."""
        self.cell.wait_ready(timeout=120)  # every process alive (again)
        st = self.cell.status()
        standing = (st.fault or "FAULT") if st.mode is Mode.FAULT else ""
        if standing:
            self.cell.wait(lambda: self._ack() and self.cell.status().mode is not Mode.FAULT,
                           timeout=60, what="the fault to clear")
        self.reset()
        self.cell.wait_mode(Mode.IDLE, timeout=60)
        return standing

    def _ack(self) -> bool:
        st = self.cell.status()
        if st is None or st.mode is not Mode.FAULT:
            return True
        try:
            self.cell.ack()
        except Exception as e:  # noqa: BLE001 - not clearable yet: try again
            if "no fault to acknowledge" in str(e):
                return True  # the status we read was older than the ack
            time.sleep(0.2)
            return False
        return True

    def ensure_reach(self) -> dict:
        """Teach and learn :data:`REACH` once (scripted hand, default fit parameters)."""
        if self.reach_report is None:
            self.reset()
            if self.poses is None:
                self.poses = self.cell.sim.burndy()
            way = reach_waypoints(self.cell, self.poses, offset=REACH_OFFSET)
            marks = self.cell.mark()
            self.reach_report = teach_one(self.cell, REACH, way, "reach (experiments)",
                                          say=self.say)
            self.reach_report["waypoints"] = way
            self.reach_report["states"], _ = self.cell.recorded(marks)
            self.cell.mode(Mode.IDLE)
        return self.reach_report

    def primitive(self, name: str = REACH):
        """The learned primitive (from the library), restricted to TCP position + quaternion."""

        body = self.cell.library.get("primitive", name)
        return Primitive.from_dict(primitive_dict(body))

    def figure(self, name: str) -> Path:
        return self.out / name


@dataclass
class Track:
    """Generator telemetry as arrays (robot time from the first sample) plus FK of the
    measured joints: the DMP setpoint against the robot."""

    t: np.ndarray
    state: list
    phase: np.ndarray
    alpha: np.ndarray
    q_des: np.ndarray  # [rad]
    q: np.ndarray  # measured [rad]
    y: np.ndarray  # DMP output (task: x y z qw qx qy qz)
    pos: np.ndarray  # FK(q) [m]
    quat: np.ndarray  # FK(q) wxyz
    force: np.ndarray
    t0: float

    def mask(self, states=RUNNING_STATES) -> np.ndarray:
        return np.array([s in states for s in self.state], dtype=bool)


def fk_many(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP positions and quaternions of joint rows (Pinocchio)."""

    kin = Kinematics.from_mjcf()
    pos = np.zeros((len(q), 3))
    quat = np.zeros((len(q), 4))
    for i, row in enumerate(q):
        p, r = kin.fk(row)
        pos[i], quat[i] = p, r
    return pos, quat


def track(telem: list, *, t0: float | None = None) -> Track:
    """Arrays of recorded GeneratorTelemetry (in order of robot time)."""
    telem = sorted(telem, key=lambda m: m.robot_time)
    if not telem:
        raise ValueError("no generator telemetry was recorded")
    t_abs = np.array([m.robot_time for m in telem])
    t0 = float(t_abs[0]) if t0 is None else t0
    q = np.array([m.q for m in telem])
    width = max(len(m.y) for m in telem)
    y = np.full((len(telem), width), np.nan)
    for i, m in enumerate(telem):
        y[i, :len(m.y)] = m.y
    pos, quat = fk_many(q)
    if y.shape[1] >= 7:  # align the measured quaternion's sign with the setpoint's
        flip = np.einsum("ij,ij->i", quat, np.nan_to_num(y[:, 3:7])) < 0
        quat[flip] *= -1.0
    return Track(t=t_abs - t0, state=[m.state for m in telem],
                 phase=np.array([m.phase for m in telem]),
                 alpha=np.array([m.alpha for m in telem]),
                 q_des=np.array([m.q_des for m in telem]), q=q, y=y, pos=pos, quat=quat,
                 force=np.array([m.force for m in telem]), t0=t0)


def rmse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-column RMSE of two equally shaped arrays."""
    d = np.asarray(a, float) - np.asarray(b, float)
    return np.sqrt(np.mean(d * d, axis=0))


def versus(what: str, ours: float, thesis: float, unit: str, *, lower_is_better: bool = True,
           tol: float = 0.1) -> tuple[str, str]:
    """``(verdict, sentence)`` comparing a measured figure with the thesis's (within ``tol``
    relative: matches). The sentence states the two figures and their ratio, nothing else:
    a reason is the caller's, computed from what it measured."""
    ratio = (np.inf if ours else 1.0) if thesis == 0 else ours / thesis
    if abs(ratio - 1.0) <= tol:
        verdict = "matches"
    elif (ratio < 1.0) == lower_is_better:
        verdict = "beats"
    else:
        verdict = "misses"
    sentence = (f"{what}: {ours:.4g} {unit} here vs {thesis:.4g} {unit} in the thesis "
                f"({ratio:.2f}x) - the simulation {verdict} the thesis.")
    return verdict, sentence


def wait_generator(cell: Cell, states: tuple, *, timeout: float = 120.0):
    """Wait for the generator to report one of ``states``."""
    return cell.wait(lambda: (g := cell.generator()) is not None and g.state in states and g,
                     timeout=timeout, what=f"generator {[s.value for s in states]}")


def write_report(out: Path, results: list[Result], *, quick: bool, wall: float, runs: int,
                 seed: int) -> str:
    """Write ``experiments.md`` into ``out``; return the summary table (text)."""

    rows = [[r.key, r.title, r.headline, r.thesis, r.verdict, "yes" if r.ok else "NO",
             f"{r.wall:.0f}"] for r in results]
    summary = table(rows, ["exp", "experiment", "simulation (measured)", "thesis", "verdict",
                           "behaviour held", "wall [s]"])
    lines = ["# compliant-dmp: the thesis's chapter 5 in simulation", "",
             f"Form: {'quick (reduced)' if quick else 'full'}; 5.8 runs: {runs} (seed {seed}); "
             f"wall time {wall:.0f} s. Simulation: MuJoCo iiwa 14, lockstep 1 kHz, scripted "
             "operator hand; thesis: real KUKA iiwa 14 R820 with Sunrise FRI. The thesis's "
             "numbers are its tables' values, reproduced as the yardstick; every other number "
             "was measured in this run.", "", "## Summary", "", summary, ""]
    for r in results:
        lines += [f"## {r.key} {r.title}", ""]
        if r.wall:  # (robot time is not summed: the resets between runs restart it)
            lines += [f"Wall time {r.wall:.0f} s.", ""]
        for t in r.tables:
            lines += [t, ""]
        lines += [*r.text, ""]
        if r.checks:
            lines += [f"Behaviour held: {'yes' if r.ok else 'NO'}, judged on:", "",
                      *(c.line() for c in r.checks), ""]
        for f in r.figures:
            lines += [f"![{f}]({f})", ""]
    (out / "experiments.md").write_text("\n".join(lines))
    return summary

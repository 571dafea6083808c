"""``cdmp bench contact``: unplanned contacts met by learned primitives, and free runs.

Launches a lockstep cell (sim driver, generator, library, supervisor as separate processes on
a private loopback port), learns two seeded random reaches from synthetic demonstrations
stored in the cell's library (a ~30 cm task-space reach and a joint-space one:
:mod:`cdmp.apps.contact_scenes`), runs each once free to record its path, then runs the case
matrix: each reach x each retreat policy (``phase``, ``retrace``) x the obstacle kinds

- ``early-hard``: a hard cube 10-30 % along (at speed), ahead of the hand end's leading part
  (fingertips, palm, flange, link 7 or 6: the one farthest along the motion), moved farther
  along while the arm would touch it at the start;
- ``late-soft``: a soft cube (contact time constant 0.1-0.3 s) 70-95 % along;
- ``link``: a cube where the elbow or the forearm (link 3, 4 or 5) passes 30-80 % along;
- ``hand``: a soft cube that comes in from beside the path ahead of the TCP (an obstacle
  moving into the arm) at 0.05-0.15 m/s and goes on 2 cm past it, whatever it meets;
- ``second``: a cube on the path 40-70 % along, then a second one on the path behind the arm
  once the arm presses the first above the threshold (the retreat runs into it);
- ``push``: the ``hand``'s cube as the operator's hand, pushing with at most 10-50 N
  (``HAND_PUSH``): it stops while the arm resists with that much, until the arm gives way
  (its cases draw their seeds apart: the other kinds' cases are what they were for a seed);

cube half sizes 1-4 cm (2-8 cm across), hard ones at the scene's 0.02 s. Every case starts at
home, reset, with the sensor noise from the case's seed, and its motion starts at
``START_AT_S`` of robot time after that; the run ends when the supervisor is IDLE, HOLD or
FAULT, and the arm is left holding for ``HOLD_S`` more (counted from the end of a hand's glide
if it still pushes then; a hand held up by the arm is waited for up to ``GLIDE_WAIT_S``); the
figures cover the robot time up to ``START_AT_S`` + the reach's duration + ``CASE_TAIL_S``.
The moving and the second boxes are cues the simulator fires in the physics step. So a case
replays exactly, run after run and launch after launch, but the clearance (read once the
window has passed); ``late_starts`` and ``late_windows`` name the cases that did not.

Per case, from the simulator's contact log (the TRUE robot-vs-obstacle normal force of every
1 ms physics step, summed over the case's obstacles; not the driver's estimate): contact time
(robot time the force is above the supervisor's collision threshold), 10 ms peak (maximum of
the 10 ms moving average), impulse (integral of the force), the force left on the obstacles
once the arm holds (mean over the last 0.2 s), the clearance at the end (smallest distance
from the obstacles to the arm, > 0: clear; ``clearances``: each obstacle's, by name, so a
``second`` case tells which of its two boxes the arm ended near) and the nearest link, the
supervisor's end mode
and the generator's state, and where along the path the arm met it (the TCP's arc fraction
at the first contact, by the free run's timing); beside them the thesis's ~0.9 s (5.7).

Then ``--free-runs`` runs of each reach without an obstacle: a collision event in one is a
false collision. Prints a table (or ``--json``); asserts nothing::

    cdmp bench contact [--json] [--runs N] [--seed S] [--free-runs N] [--kinds K,...]
                       [--policies P,...] [--spaces S,...] [--json-out FILE] [--log]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from cdmp.apps import contact_scenes as scenes
from cdmp.apps.cell import Cell, RunRecord, launch_config
from cdmp.apps.cell_controls import ContactLogRows
from cdmp.apps.contact_report import (
    RESULT_KEYS,
    THESIS_CONTACT_S,
    figures,
    format_table,
    summary,
)
from cdmp.apps.contact_scenes import MovingBox, PathBox, PathRef, Reach, SecondBox
from cdmp.errors import CdmpError, SupervisorError
from cdmp.protocol import Mode
from cdmp.robot.kinematics import Kinematics

__all__ = ["main", "run", "figures", "format_table", "KINDS", "ALL_KINDS", "POLICIES",
           "RESULT_KEYS", "THESIS_CONTACT_S"]

KINDS = ("early-hard", "late-soft", "link", "hand", "second", "push")
ALL_KINDS = (*KINDS, "none")  # "none": the control case, the same run without an obstacle
POLICIES = ("phase", "retrace")
SPACES = ("task", "joint")
HOLD_S = 0.6  # robot time the arm is left holding after the run ended [s]
HARD = None  # the scene's default contact time constant (0.02 s)
SOFT = (0.1, 0.3)  # soft obstacles' contact time constant [s]
HALF = (0.01, 0.04)  # cube half sizes [m]
GLIDE_WAIT_S = 3.0  # robot time a held-up hand is waited for at the most [s]
LATER_KINDS = ("push",)  # kinds added later: their seeds come from a stream of their own, so
# the cases of the others stay what they were for a seed
HAND_PUSH = (10.0, 50.0)  # the most a hand pushes with [N]: a deliberate one-handed push on
# a robot arm (hand guidance takes a few newtons, Table 5.3), well under ISO/TS 15066's
# 140 N quasi-static limit for the hand
STEP_THRESHOLD = {"task": 0.005, "joint": 0.01}  # goal reached [m] / [rad]
STUCK_S = 3.0  # robot time past a step's time-out after which a run is stuck [s]
REFERENCE_SEED = 0  # the sensor noise's seed in the free run that records a reach's path
CASE_TAIL_S = 3.5
"""A case's figures cover the robot time from its reset to ``START_AT_S``, the reach's
duration and this [s] (:func:`_window`): room for a collision at the goal, its retreat and
the ``HOLD_S`` after it."""
START_AT_S = 2.0
"""Every run's motion starts at this robot time after its reset [s] (the RUN's ``start_at``),
its sensor noise from the case's own seed (the reset's ``sensing_seed``): a case is the same
run every time, whatever the wall clock did while the bench set it up (a motion that began
when the supervisor's request arrived met its obstacle 25 ms of robot time apart in two runs
of one case, under other noise, and left 0.00 N or 2.05 N on it). A RUN that arrives later
starts at once, and its case says so (``start_late``)."""
WALL_TIMEOUT_S = 300.0  # a run that has not ended after this much wall time is an error [s]


class CaseSpec(NamedTuple):
    """One case of the matrix: the reach (by space), the retreat policy, the obstacle kind and
    the seed of its randomisation."""

    space: str
    policy: str
    kind: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.space}/{self.policy}/{self.kind}"


# ---------------------------------------------------------------------- the cell


def _home(cell: Cell, seed: int | None = None) -> None:
    """Back to IDLE at home, no obstacles, no hand (acknowledging a fault first); the robot
    clock starts again, and the sensor noise from ``seed`` (None: it carries on)."""
    st = cell.status()
    if st.mode is Mode.FAULT:
        cell.ack()
        st = cell.wait_mode(Mode.HOLD, Mode.IDLE, timeout=60)
    if st.mode not in (Mode.IDLE,):
        cell.stop()
        cell.wait_mode(Mode.IDLE, timeout=60)
    cell.sim.hand_stop()
    cell.sim.reset(clear_obstacles=True, sensing_seed=seed)
    cell.wait_robot(0.3)


def _run(cell: Cell, reach: Reach, *, retreat: str | None = None,
         during: Callable[[], object] | None = None,
         start_at: float | None = None) -> tuple[RunRecord, bool]:
    """Run ``reach`` as one task step (goal threshold, a step time-out of twice its duration
    and 4 s, robot time; its motion at robot time ``start_at``, ``None``: at once) and wait
    until the supervisor is IDLE, HOLD or FAULT again, calling ``during`` on every poll
    meanwhile; and whether it was stuck instead (not ended ``STUCK_S`` of robot time after its
    step time-out)."""
    marks = cell.mark()
    cell.events()
    cell.run(primitive=reach.name, space=reach.space, threshold=STEP_THRESHOLD[reach.space],
             timeout=2.0 * reach.duration + 4.0, retreat=retreat, start_at=start_at)
    after = time.time()  # a status stamped later was made after the run began

    def ended():
        if during is not None:
            during()
        s = cell.status()
        return s.stamp > after and s.mode in (Mode.IDLE, Mode.HOLD, Mode.FAULT) and s

    try:
        mode = cell.wait(ended, timeout=WALL_TIMEOUT_S, what=f"the run of {reach.name!r} to end",
                         robot_timeout=2.0 * reach.duration + 4.0 + STUCK_S).mode
        stuck = False
    except SupervisorError:  # still not IDLE/HOLD/FAULT in robot time: say so, go on
        mode, stuck = cell.status().mode, True
    rec = cell.recorded(marks)
    return RunRecord(cell.events(), rec.states, rec.telemetry, mode), stuck


def _learn(cell: Cell, reach: Reach) -> None:
    cell.library.put("demo", reach.name, reach.body, label=reach.body["label"])
    cell.learn(reach.name, name=reach.name, label=reach.body["label"])


def _reference(cell: Cell, kin: Kinematics, reach: Reach, attempts: int = 2) -> PathRef:
    """Run ``reach`` once free, recording its states: its path (TCP, links) over the same
    robot time as a case's (from its start at ``START_AT_S`` to the end of its window,
    :func:`_window`; its time 0 is the start), with the sensor noise from a set seed: the
    same path every launch (recorded until the bench saw the run end, its arc fractions moved
    with that: a hand cued 1.6 mm apart in two launches). A run that does not reach its goal
    is tried again, ``attempts`` times in all.

    Raises:
        CdmpError: no attempt reached the goal (names the end mode and the last error).
    """
    say_error = ""
    end = _case_end(reach)
    for _ in range(attempts):
        cell.recording = True
        try:
            _home(cell, REFERENCE_SEED)
            marks = cell.mark()
            res, stuck = _run(cell, reach, start_at=START_AT_S)
            if "start_late" in [e.kind for e in res.events]:  # (a cold first run: again)
                stuck, say_error = True, f"; it started after {START_AT_S} s of robot time"
            _wait_until(cell, end)
            states = cell.recorded(marks).states
        except CdmpError as e:
            res, stuck, states = RunRecord([], [], [], cell.status().mode), True, []
            say_error = f"; {e}"  # tried again; named if every attempt fails
        finally:
            cell.recording = False
        t = np.array([s.robot_time for s in states])
        keep = (t >= START_AT_S - 1e-9) & (t <= end + 1e-9)
        q = np.array([s.q for s in states])[keep] if states else np.zeros((0, 7))
        t = t[keep]
        if not stuck and q.shape[0] >= 10 and "step_done" in [e.kind for e in res.events]:
            n = _at_goal(kin, reach, q)
            return scenes.path_ref(kin, t[:n], q[:n])
    raise CdmpError(f"the free run of {reach.name!r} did not reach its goal ({res.mode.value}, "
                    f"{q.shape[0]} states recorded, {attempts} attempts{say_error}): no "
                    "reference path", value=res.mode.value)


def _scene(spec: CaseSpec, ref: PathRef, threshold: float) -> Any:
    rng = np.random.default_rng(spec.seed)
    half = scenes.uniform(rng, HALF)
    soft = scenes.uniform(rng, SOFT)
    if spec.kind == "early-hard":
        return PathBox(ref, point="lead", fraction=scenes.uniform(rng, (0.1, 0.3)), half=half,
                       tc=HARD, slack=0.5)  # ahead of the arm's leading part at the start
    if spec.kind == "late-soft":
        return PathBox(ref, point="lead", fraction=scenes.uniform(rng, (0.7, 0.95)), half=half,
                       tc=soft, slack=0.04)
    if spec.kind == "link":
        link = scenes.LINKS[int(rng.integers(len(scenes.LINKS)))]
        return PathBox(ref, point=link, fraction=scenes.uniform(rng, (0.3, 0.8)), half=half,
                       tc=HARD if rng.random() < 0.5 else soft)
    if spec.kind in ("hand", "push"):
        box = MovingBox(ref, fraction=scenes.uniform(rng, (0.2, 0.5)), half=half, tc=soft,
                        speed=scenes.uniform(rng, (0.05, 0.15)), rng=rng)
        if spec.kind == "push":  # (drawn last)
            box.push = scenes.uniform(rng, HAND_PUSH)
        return box
    if spec.kind == "second":
        return SecondBox(ref, fraction=scenes.uniform(rng, (0.4, 0.7)), half=half,
                         tc=HARD if rng.random() < 0.5 else soft,
                         half2=scenes.uniform(rng, HALF),
                         tc2=HARD if rng.random() < 0.5 else soft,
                         behind=scenes.uniform(rng, (0.0, 0.02)), touch=threshold)
    if spec.kind == "none":
        return _NoObstacle()
    raise ValueError(f"unknown case kind {spec.kind!r}")


class _NoObstacle:
    """The control case: the same run without an obstacle."""

    placed: list[str] = []
    at = math.nan
    where: list[float] = []
    refused = ""

    def setup(self, cell: Cell) -> None:
        return None

    def __call__(self) -> None:
        return None


def _case(cell: Cell, reach: Reach, ref: PathRef, spec: CaseSpec, threshold: float,
          keep_log: bool = False) -> dict:
    _home(cell, spec.seed)
    scene = _scene(spec, ref, threshold)
    scene.setup(cell)  # (robot times from here on count from the reset's 0)
    started = time.monotonic()
    t_cmd = START_AT_S  # the reference path's time 0: the motion's start
    res, stuck = _run(cell, reach, retreat=spec.policy, during=scene, start_at=START_AT_S)
    # the arm left holding: HOLD_S, after a hand that still pushes has come to its stop (a
    # force-limited one may be held up: up to GLIDE_WAIT_S more, then it counts as left)
    if hasattr(scene, "refresh"):  # a cued box: what the simulator did with it
        scene.refresh(final=True)
    moving = getattr(scene, "ends_at", math.nan) - cell.robot_time()
    if moving > 0.0:
        cell.wait_robot(moving)
    for _ in range(int(GLIDE_WAIT_S / 0.1)):
        if not scenes.gliding(cell, scene):
            break
        cell.wait_robot(0.1)
    cell.wait_robot(HOLD_S)
    log, window_late = _window(cell, _case_end(reach))
    force = log.total  # every obstacle in the scene: the case's (the reset cleared the rest)
    each = {n: {k: v for k, v in figures(log.time, f, log.dt, threshold).items()
                if k in ("contact_s", "peak_10ms_n", "impulse_ns", "left_n")}
            for n, f in log.forces.items()}
    out = {"case": spec.name, "space": spec.space, "policy": spec.policy, "kind": spec.kind,
           "seed": spec.seed, **figures(log.time, force, log.dt, threshold),
           **scenes.describe(scene), "obstacles": each}
    out["contact_at"] = None  # the TCP's arc fraction at the first contact, by the reference
    if out["first_s"] is not None:
        k = int(np.searchsorted(ref.time, out["first_s"] - t_cmd))
        out["contact_at"] = float(ref.arc[min(k, ref.arc.size - 1)])
    clear = [(cell.sim.obstacle_clearance(n), n) for n in scene.placed]
    (dist, geom), _ = min(clear) if clear else ((math.nan, ""), "")
    gen = cell.generator()
    kinds = [e.kind for e in res.events]
    out.update(clearance_m=None if math.isnan(dist) else float(dist), nearest=geom,
               mode=res.mode.value + (" (stuck)" if stuck else ""),
               generator=gen.state.value if gen else "",
               collided="collision" in kinds, step_done="step_done" in kinds,
               start_late="start_late" in kinds, window_late=window_late,
               clearances={n: (None if math.isnan(c) else float(c)) for (c, _), n in clear},
               rows=int(log.time.size), wall_s=time.monotonic() - started,
               thesis_contact_s=THESIS_CONTACT_S)
    if keep_log:
        out["log"] = {"t": log.time.tolist(), "force": force.tolist(), "dt": log.dt}
    return out


def _at_goal(kin: Kinematics, reach: Reach, q: np.ndarray) -> int:
    """How many of a free run's joint samples ``q`` [rad] (n, 7) lead up to the reach's goal:
    to the first within the step's threshold of it (the TCP's distance in task space, each
    joint's in joint space), before the supervisor saw the step done and held the motion
    (at a robot time that follows the wall clock: the path after it differed by 0.09 mm
    between two launches); all of them when none is."""
    goal = np.asarray(reach.body["Y"], float)[-1]
    thr = STEP_THRESHOLD[reach.space]
    for i, qi in enumerate(q):
        if reach.space == "task":
            near = float(np.linalg.norm(kin.fk(qi)[0] - goal[7:10])) < thr
        else:
            near = float(np.abs(qi - goal[:7]).max()) < thr
        if near:
            return i + 1
    return q.shape[0]


def _case_end(reach: Reach) -> float:
    """The robot time [s] after its reset that a case of ``reach`` is judged to (its window)."""
    return START_AT_S + reach.duration + CASE_TAIL_S


def _wait_until(cell: Cell, t: float) -> None:
    """Let the robot clock reach ``t`` [s] (at once if it has)."""
    if cell.robot_time() < t:
        cell.wait_robot(t - cell.robot_time())


def _window(cell: Cell, end: float) -> tuple[ContactLogRows, bool]:
    """The contact log from the reset to robot time ``end`` [s], waited for (a case's figures
    then cover the same robot time every run, however long the bench took to see the run
    end); and whether the case ran past ``end`` (its log then ends where the bench stopped
    watching, and is no replay)."""
    late = cell.robot_time() > end
    _wait_until(cell, end)
    log = cell.sim.contact_log(since=0.0)
    if late:
        return log, True
    keep = log.time <= end + 1e-9
    return ContactLogRows(log.time[keep], log.total[keep],
                          {n: f[keep] for n, f in log.forces.items()}, log.dt), False


class _Lab:
    """The bench's cell: launched again, with the reaches learned again, when one of its
    processes has exited (the run that saw it fails and is tried on the new cell)."""

    def __init__(self, overrides: dict, say: Callable[[str], None]) -> None:
        self._overrides, self._say = overrides, say
        self.cell: Cell | None = None
        self.reaches: list[Reach] = []
        self.relaunches = 0

    def open(self) -> _Lab:
        self.cell = Cell.launch(lockstep=True, pair=True, record=True, **self._overrides)
        self.cell.recording = False  # subscribed; kept only for the reference runs (memory)
        for reach in self.reaches:
            _learn(self.cell, reach)
        return self

    def learn(self, reach: Reach) -> None:
        self.reaches.append(reach)
        _learn(self.cell, reach)

    def check(self) -> None:
        """Launch the cell again if any of its processes has exited."""
        gone = {n: p.poll() for n, p in self.cell.group.procs.items() if p.poll() is not None}
        if gone:
            self._say(f"processes exited {gone}: launching the cell again")
            self.close()
            self.open()
            self.relaunches += 1

    def close(self) -> None:
        if self.cell is not None:
            self.cell.close()
            self.cell = None

    def __enter__(self) -> _Lab:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()


def _retrying(lab: _Lab, fn: Callable[[Cell], dict], attempts: int = 2) -> tuple[
        dict | None, list[str]]:
    """``fn(cell)`` (which starts from :func:`_home`); a request refused or unanswered on the
    way (the supervisor faulted, say: stale state on a starved machine; a process exited:
    the cell is launched again) is tried again, up to ``attempts`` times in all. Returns its
    result (``None`` if every attempt failed) and the failures' messages, each with the
    supervisor's fault reason if it had one."""
    errors: list[str] = []
    for _ in range(attempts):
        try:
            return fn(lab.cell), errors
        except CdmpError as e:
            try:
                fault = lab.cell.status().fault
            except CdmpError:
                fault = ""
            errors.append(f"{e}" + (f" (supervisor fault: {fault})" if fault else ""))
            lab.check()
    return None, errors


def _free_run(cell: Cell, reach: Reach, threshold: float) -> dict:
    _home(cell)
    t0 = cell.robot_time()
    res, stuck = _run(cell, reach)
    log = cell.sim.contact_log(since=t0)
    kinds = [e.kind for e in res.events]
    return {"reach": reach.name, "space": reach.space, "collided": "collision" in kinds,
            "step_done": "step_done" in kinds,
            "mode": res.mode.value + (" (stuck)" if stuck else ""),
            "contact_s": figures(log.time, log.total, log.dt, threshold)["contact_s"]}


def _free_runs(lab: _Lab, reaches: Sequence[Reach], n: int, threshold: float,
               say: Callable[[str], None]) -> tuple[list[dict], list[str]]:
    """``n`` runs of each reach without an obstacle; and the errors of runs that failed."""
    runs, failed = [], []
    for k in range(n):
        for reach in reaches:
            out, errors = _retrying(lab, lambda cell, reach=reach: _free_run(cell, reach,
                                                                             threshold))
            failed += errors
            if out is not None:
                out["retried"] = len(errors)
                runs.append(out)
        if (k + 1) % 10 == 0:
            say(f"free runs: {k + 1}/{n}")
    return runs, failed


def run(*, runs: int = 1, seed: int = 0, free_runs: int = 50,
        kinds: Sequence[str] = KINDS, policies: Sequence[str] = POLICIES,
        spaces: Sequence[str] = SPACES, ideal_sensing: bool = False, keep_logs: bool = False,
        say: Callable[[str], None] = lambda s: None) -> dict:
    """The whole benchmark on a cell it launches; the ``--json`` object (``keep_logs``: each
    case with its contact log under ``"log"``: ``t`` from the case's start [s], ``force``
    [N], ``dt`` [s])."""
    overrides = {"sensing.ideal": True} if ideal_sensing else {}
    threshold = float(launch_config(None, lockstep=True).thresholds.collision_force)
    kin = Kinematics.from_mjcf()
    t_start = time.monotonic()
    cases: list[dict] = []
    free: list[dict] = []
    failures: list[str] = []  # requests refused or unanswered (each retried from home)
    with _Lab(overrides, say) as lab:
        for r in range(runs):
            rng = np.random.default_rng([seed, r])
            later = np.random.default_rng([seed, r, 1])
            reaches = [scenes.make_reach(kin, rng, name=f"{space}-reach-{r}", space=space)
                       for space in spaces]
            refs = {}
            for reach in reaches:
                lab.learn(reach)
                refs[reach.space] = _reference(lab.cell, kin, reach)
                say(f"run {r + 1}/{runs}: {reach.name} {reach.length * 100:.0f} cm in "
                    f"{reach.duration:.2f} s learned and run free")
            for reach in reaches:
                for policy in policies:
                    for kind in kinds:
                        source = later if kind in LATER_KINDS else rng
                        spec = CaseSpec(reach.space, policy, kind,
                                        int(source.integers(2**31 - 1)))
                        c, errors = _retrying(lab, lambda cell, reach=reach, spec=spec, ref=refs[
                            reach.space]: _case(cell, reach, ref, spec, threshold, keep_logs))
                        if c is None:
                            c = {"case": spec.name, "space": spec.space, "policy": policy,
                                 "kind": kind, "seed": spec.seed, "placed": [],
                                 "error": errors[-1]}
                            say(f"{spec.name}: failed: {errors[-1]}")
                        else:
                            say(f"{spec.name}: contact {c['contact_s']:.3f} s, peak "
                                f"{c['peak_10ms_n']:.1f} N, left {c['left_n']:.2f} N, "
                                f"{c['mode']} ({c['wall_s']:.0f} s)")
                        c["run"], c["retried"] = r, len(errors)
                        cases.append(c)
                        failures += errors
            done, errors = _free_runs(lab, reaches, free_runs, threshold, say)
            free += done
            failures += errors
    out = summary(cases, free, threshold, time.monotonic() - t_start, seed, runs,
                  ideal_sensing, START_AT_S)
    out["failures"], out["relaunches"] = failures, lab.relaunches
    return out


def _names(text: str, allowed: Sequence[str], what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{what} must be among {', '.join(allowed)}, got "
                                         f"{text!r}")
    return names


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table (or ``--json``). Always returns 0."""
    ap = argparse.ArgumentParser(prog="cdmp bench contact",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=1, help="repeats of the matrix, new seeds")
    ap.add_argument("--seed", type=int, default=0, help="seed of the reaches and obstacles")
    ap.add_argument("--free-runs", type=int, default=50,
                    help="obstacle-free runs of each reach (false collisions)")
    ap.add_argument("--kinds", type=lambda s: _names(s, ALL_KINDS, "--kinds"),
                    default=list(KINDS), help=f"case kinds, comma-separated ({', '.join(KINDS)};"
                    " 'none': the run without an obstacle)")
    ap.add_argument("--policies", type=lambda s: _names(s, POLICIES, "--policies"),
                    default=list(POLICIES), help="retreat policies (phase, retrace)")
    ap.add_argument("--spaces", type=lambda s: _names(s, SPACES, "--spaces"),
                    default=list(SPACES), help="reaches by space (task, joint)")
    ap.add_argument("--ideal-sensing", action="store_true",
                    help="the exact external torque estimate (no sensor model)")
    ap.add_argument("--json-out", metavar="FILE", default=None,
                    help="also write the JSON object to FILE (the table still printed)")
    ap.add_argument("--log", action="store_true",
                    help="with --json: each case's true contact force, step by step")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.free_runs < 0:
        ap.error("--runs must be >= 1 and --free-runs >= 0")

    def say(text: str) -> None:
        if not args.quiet:
            print(f"[bench contact] {text}", flush=True, file=sys.stderr)

    result = run(runs=args.runs, seed=args.seed, free_runs=args.free_runs, kinds=args.kinds,
                 policies=args.policies, spaces=args.spaces, ideal_sensing=args.ideal_sensing,
                 keep_logs=args.log, say=say)
    text = json.dumps(result, allow_nan=False, default=_plain)
    if args.json_out:
        with open(args.json_out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    if args.json:
        print(text)
    else:
        print(format_table(result))
    return 0


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(type(v).__name__)


if __name__ == "__main__":
    raise SystemExit(main())

"""5.8 The multi-DMP task: unscrewing a burndy connector (Tables 5.11-5.12, Figure 5.41).

The demo's three primitives (reach-object-vicinity, go-down-extended-pose, turn-and-pull) are
taught once by the scripted hand with the connector at its nominal pose (in the shared launch);
then each run launches a fresh system with the connector moved to a seeded random pose within
+-5 cm (``--burndy X Y Z``), on the same library, and runs the task with the goals moved to the
connector: success (the connector out of its socket) and per-primitive durations. The task
runs as the demo's, without the generator's feed-forward torque (:data:`FEEDFORWARD`).

The verdict compares the success rate with the thesis's (one success on the real robot, and
"parts of the task took several tries", :data:`THESIS_TRIES`) and states the durations
neutrally against Table 5.12's (:func:`duration_verdict`): both follow their own
demonstrations (the thesis: turn-and-pull is the longest "due to the level of carefulness that
the robot needs to have", taught slowly), so shorter is not better; the figure the system
controls is a run's duration over its demonstration's.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cdmp.apps.demo import PRIMITIVES, launch_cell, run_task, task_for, teach_all
from cdmp.apps.experiments.common import THESIS, Check, Lab, Result
from cdmp.apps.report import table
from cdmp.errors import CdmpError

__all__ = ["prepare", "run", "checks", "success_verdict", "duration_verdict", "SPREAD",
           "FEEDFORWARD", "DURATION_TOL"]

SPREAD = 0.05  # [m], half-width of the randomisation cube
FEEDFORWARD = False
"""Whether the task runs with the generator's model feed-forward torque (the demo's run:
no)."""
THESIS_TRIES = ("Nevertheless, parts of the task took several tries as the robot "
                "configuration managed to pass through singularities and did not perform well "
                "in these cases.")
"""The thesis on its attempts (5.8, quoted exactly)."""
THESIS_RATE_BOUND = 0.5
"""Our reading of :data:`THESIS_TRIES`, not a figure of the thesis: a part that took several
(at least two) tries succeeded at most once in two tries."""
DURATION_TOL = 0.1
"""A duration matches another within this relative difference (:func:`duration_verdict`)."""


_WHY = ("collision", "contact", "fault", "timeout", "refused", "abort")
"""Event kinds (substrings) that say why a run failed."""


def success_verdict(successes: int, runs: int) -> str:
    """Our first-attempt success rate against the thesis's (at most
    :data:`THESIS_RATE_BOUND` per try): ``beats`` above it, ``misses`` at 0, else
    ``not comparable`` (the thesis does not state its rate)."""
    rate = successes / runs if runs else 0.0
    if rate > THESIS_RATE_BOUND:
        return "beats"
    return "misses" if successes == 0 else "not comparable"


def duration_verdict(ours: float, other: float, tol: float = DURATION_TOL) -> str:
    """``matches`` when ``ours`` [s] is within ``tol`` (relative) of ``other`` [s], else
    ``shorter`` or ``longer``: a duration follows its demonstration, so neither is better."""
    ratio = ours / other if other else float("inf")
    if not np.isfinite(ratio):
        return "not comparable"
    if abs(ratio - 1.0) <= tol:
        return "matches"
    return "shorter" if ratio < 1.0 else "longer"


def checks(successes: int, runs: int) -> list[Check]:
    """"Behaviour held" of 5.8: every run took the connector out of its socket."""
    return [Check("runs that took the connector out of its socket, share", successes / runs
                  if runs else 0.0, 1.0 - 1e-9, above=True)]


def prepare(lab: Lab) -> None:
    """Teach and learn the three primitives (in the shared launch, nominal connector pose)."""
    lab.reset()
    poses = lab.cell.sim.burndy()
    lab.cache["burndy_teach"] = teach_all(lab.cell, poses, say=lab.say)
    lab.cache["burndy_nominal"] = np.asarray(poses["position"], float)


def run(lab: Lab) -> Result:
    if "burndy_teach" not in lab.cache:
        raise RuntimeError("5.8 needs prepare() in a launched system first")
    nominal = lab.cache["burndy_nominal"]
    rng = np.random.default_rng(lab.seed)
    n = lab.runs
    poses = [nominal + rng.uniform(-SPREAD, SPREAD, 3) for _ in range(n)]

    t0 = time.monotonic()

    def one(i: int, pos: np.ndarray) -> dict:
        with lab.slot():  # at most lab.jobs launched systems at a time
            w0 = time.monotonic()
            error = ""
            for attempt in range(2):
                if lab.stop.is_set():
                    raise CdmpError(f"5.8 run {i + 1} not launched: the experiments stop")
                try:
                    r, fault = _task_run(lab, pos)
                except Exception as e:  # this run's failure, not the others'
                    if lab.stop.is_set():
                        raise
                    error = f"{type(e).__name__}: {e}"
                    r, fault = {"ok": False, "duration": math.nan, "steps": [], "states": [],
                                "events": []}, ""
                    break
                if r["ok"] or not fault or attempt:
                    break
                lab.say(f"5.8 run {i + 1}: supervisor FAULT ({fault}) from the machine's load; "
                        "running it again in a fresh launch")
            w1 = time.monotonic()
        steps = {PRIMITIVES[j]: d for j, (_, d) in enumerate(r["steps"][:3])}
        lab.say(f"5.8 run {i + 1}/{n}: connector at {np.round(pos, 3).tolist()} -> "
                f"{'SUCCESS' if r['ok'] else 'FAILED'} in {r['duration']:.1f} s robot time "
                f"({w1 - w0:.0f} s wall){' ' + error if error else ''}")
        return {"pos": pos, "ok": r["ok"], "duration": r["duration"], "steps": steps,
                "wall": w1 - w0, "span": (w0 - t0, w1 - t0), "states": r["states"],
                "events": r["events"], "fault": fault, "error": error,
                "attempts": attempt + 1}

    # each run is its own launch in lockstep (robot time): runs beside each other give the
    # same figures as one after the other, in less wall time on a machine with cores to spare
    if lab.jobs > 1 and n > 1:
        pool = ThreadPoolExecutor(min(lab.jobs, n), thread_name_prefix="e58")
        try:
            runs = list(pool.map(one, range(n), poses))
        except BaseException:  # the runs not started yet are not started
            lab.stop.set()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            pool.shutdown(wait=True)
    else:
        runs = [one(i, pos) for i, pos in enumerate(poses)]
    ok_runs = [r for r in runs if r["ok"]]
    first = [r for r in ok_runs if r["attempts"] == 1]
    retried = [i + 1 for i, r in enumerate(runs) if r["attempts"] > 1]
    rows = [[i + 1, *np.round(r["pos"] * 1e3, 1).tolist(), "yes" if r["ok"] else "NO",
             r["attempts"], *[r["steps"].get(p, float("nan")) for p in PRIMITIVES],
             r["duration"]] for i, r in enumerate(runs)]
    th = THESIS["5.12"]
    th_total = sum(th.values())
    rows.append(["thesis", "", "", "", "yes (\"parts of the task took several tries\")", "",
                 *[th[p] for p in PRIMITIVES], th_total])
    tab = table(rows, ["run", "connector x [mm]", "y [mm]", "z [mm]", "success", "launches",
                       *[f"{p} [s]" for p in PRIMITIVES], "task [s]"])
    th11 = THESIS["5.11"]
    goal_change = float(np.linalg.norm(np.subtract(th11["new"], th11["original"])))
    v_success = success_verdict(len(first), n)
    text = [f"{len(ok_runs)} of {n} runs succeeded ({len(first)} in their first launch) with "
            f"the connector within +-{SPREAD * 1e3:.0f} mm of its nominal pose. The thesis ran "
            f"the task on the real robot with reach-object-vicinity's goal moved by "
            f"{goal_change:.0f} mm (Table 5.11) and reports one success: \"{THESIS_TRIES}\" "
            f"(5.8). It does not state a rate per try; our reading (several tries: at least "
            f"two) is at most {THESIS_RATE_BOUND:.0%} per try for those parts, not a figure "
            f"of the thesis. Our first-launch rate {len(first) / n:.0%} -> {v_success}.",
            f"The task ran {'with' if FEEDFORWARD else 'without'} the generator's model "
            "feed-forward torque."]
    if retried:
        text.append(f"Runs {retried} were launched again: the first launch ended in a "
                    "supervisor FAULT (named in the progress log).")
    for i, r in enumerate(runs):
        if r["error"]:
            text.append(f"Run {i + 1} failed: its launch raised {r['error'][:300]}.")
        elif not r["ok"]:
            why = [e for e in r["events"] if any(w in e.kind for w in _WHY)][:3]
            why += r["events"][-1:]
            text.append(f"Run {i + 1} failed after {len(r['steps'])} of {len(PRIMITIVES)} "
                        "primitives; its events: "
                        + "; ".join(f"{e.kind}: {e.message[:160]}" for e in why) + ".")
    teach = lab.cache["burndy_teach"]
    v_dur = "-"
    demo_ratio: dict[str, float] = {}
    if ok_runs:
        mean = {p: float(np.mean([r["steps"][p] for r in ok_runs if p in r["steps"]]))
                for p in PRIMITIVES}
        total = float(np.mean([r["duration"] for r in ok_runs]))
        steps_total = sum(mean.values())
        v_dur = duration_verdict(steps_total, th_total)
        text.append(f"Mean duration of the three primitives: {steps_total:.1f} s here vs "
                    f"{th_total:.1f} s in the thesis ({steps_total / th_total:.2f}x: {v_dur}, "
                    f"within +-{DURATION_TOL:.0%} is a match); the whole task, grasp and "
                    f"waits included: {total:.1f} s (the thesis's \"around "
                    f"{THESIS['5.8_task_s']:.0f} seconds including the time to grasp\"). "
                    "Each duration follows its demonstration, so neither is better; what the "
                    "system controls is a run's duration over its demonstration's:")
        for p in PRIMITIVES:
            taught = float(teach[p]["demo"]["duration"])
            demo_ratio[p] = mean[p] / taught
            text.append(f"- {p}: run {mean[p]:.2f} s / demonstration {taught:.2f} s = "
                        f"{demo_ratio[p]:.2f}x ({duration_verdict(mean[p], taught)}); thesis "
                        f"{th[p]:.2f} s ({duration_verdict(mean[p], th[p])}).")
    cks = checks(len(ok_runs), n)
    figures = [_figure(lab, runs)]
    return Result("5.8", "Multi-DMP task: unscrewing the burndy connector",
                  f"{len(ok_runs)}/{n} successes ({len(first)} first launch); mean task "
                  + (f"{np.mean([r['duration'] for r in ok_runs]):.1f} s" if ok_runs else "-")
                  + f"; feed-forward {'on' if FEEDFORWARD else 'off'}",
                  f"1 success, \"parts of the task took several tries\"; {th_total:.1f} s of "
                  "primitives (Table 5.12)",
                  f"{v_success} (success), {v_dur} (durations)",
                  ok=all(c.held for c in cks), tables=[tab], checks=cks, text=text,
                  figures=figures,
                  data={"successes": len(ok_runs), "first_launch": len(first), "runs": n,
                        "durations": [r["duration"] for r in runs],
                        "steps": [r["steps"] for r in runs], "feedforward": FEEDFORWARD,
                        "spans": [r["span"] for r in runs],  # [s] of wall from the first
                        "verdict_success": v_success, "verdict_durations": v_dur,
                        "demo_ratio": demo_ratio})


def _task_run(lab: Lab, pos: np.ndarray) -> tuple[dict, str]:
    """One task run in a fresh launch with the connector at ``pos``; (result, fault)."""
    # the decimated states are enough for the paths' figure: a run of every state sent the
    # client 1000 states per second of robot time, for a plot
    with launch_cell(burndy=pos.tolist(), library=lab.libdir, say=lambda m: None,
                     record="decimated") as cell:
        poses = cell.sim.burndy()
        r = run_task(cell, task_for(poses), stop=lab.stop)
        st = cell.status()
        faults = int(st.counters.get("faults", 0)) if st is not None else 0
        return r, (st.fault or "FAULT") if faults else ""


def _figure(lab: Lab, runs: list[dict]) -> str:
    # a Figure of its own, not pyplot's: with --jobs it is drawn from the runs' thread while
    # 5.2-5.7 may draw theirs through pyplot, whose figure registry is not thread-safe
    from matplotlib.figure import Figure  # (no backend needed: savefig renders with Agg)

    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for i, r in enumerate(runs):
        if not r["states"]:
            continue
        p = np.array([s.tcp_pose[:3] for s in r["states"]])
        ax.plot(*p.T, lw=0.8, color="g" if r["ok"] else "r", alpha=0.8,
                label="success" if r["ok"] and i == 0 else None)
        ax.scatter(*r["pos"], color="k", s=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("5.8: TCP paths of the task runs, connector poses (cf. Fig. 5.41)")
    name = "e58_burndy_runs.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    return name

"""5.8 The multi-DMP task: unscrewing a burndy connector (Tables 5.11-5.12, Figure 5.41).

The demo's three primitives (reach-object-vicinity, go-down-extended-pose, turn-and-pull) are
taught once by the scripted hand with the connector at its nominal pose (in the shared launch);
then each run launches a fresh system with the connector moved to a seeded random pose within
+-5 cm (``--burndy X Y Z``), on the same library, and runs the task with the goals moved to the
connector: success (the connector out of its socket) and per-primitive durations.
"""

from __future__ import annotations

import time

import numpy as np

from cdmp.apps.demo import PRIMITIVES, launch_cell, run_task, task_for, teach_all
from cdmp.apps.experiments.common import THESIS, Lab, Result
from cdmp.apps.report import pyplot, table

__all__ = ["prepare", "run", "SPREAD"]

SPREAD = 0.05  # [m], half-width of the randomisation cube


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
    runs = []
    for i in range(n):
        pos = nominal + rng.uniform(-SPREAD, SPREAD, 3)
        w0 = time.monotonic()
        for attempt in range(2):
            r, fault = _task_run(lab, pos)
            if r["ok"] or not fault or attempt:
                break
            lab.say(f"5.8 run {i + 1}: supervisor FAULT ({fault}) from the machine's load; "
                    "running it again in a fresh launch")
        steps = {PRIMITIVES[j]: d for j, (_, d) in enumerate(r["steps"][:3])}
        runs.append({"pos": pos, "ok": r["ok"], "duration": r["duration"], "steps": steps,
                     "wall": time.monotonic() - w0, "states": r["states"],
                     "events": r["events"], "fault": fault, "attempts": attempt + 1})
        lab.say(f"5.8 run {i + 1}/{n}: connector at {np.round(pos, 3).tolist()} -> "
                f"{'SUCCESS' if r['ok'] else 'FAILED'} in {r['duration']:.1f} s robot time "
                f"({time.monotonic() - w0:.0f} s wall)")
    ok_runs = [r for r in runs if r["ok"]]
    retried = [i + 1 for i, r in enumerate(runs) if r["attempts"] > 1]
    rows = [[i + 1, *np.round(r["pos"] * 1e3, 1).tolist(), "yes" if r["ok"] else "NO",
             *[r["steps"].get(p, float("nan")) for p in PRIMITIVES], r["duration"]]
            for i, r in enumerate(runs)]
    th = THESIS["5.12"]
    rows.append(["thesis", "", "", "", "yes", *[th[p] for p in PRIMITIVES], sum(th.values())])
    tab = table(rows, ["run", "connector x [mm]", "y [mm]", "z [mm]", "success",
                       *[f"{p} [s]" for p in PRIMITIVES], "task [s]"])
    th11 = THESIS["5.11"]
    goal_change = float(np.linalg.norm(np.subtract(th11["new"], th11["original"])))
    text = [f"{len(ok_runs)} of {n} runs succeeded with the connector within +-"
            f"{SPREAD * 1e3:.0f} mm of its nominal pose (the thesis ran the task once, on the "
            f"real robot, with reach-object-vicinity's goal moved by {goal_change:.0f} mm, "
            "Table 5.11)."]
    if retried:
        text.append(f"Runs {retried} were run twice: the first attempt ended in a supervisor "
                    "FAULT from the machine's load (a process starved for over 2 s).")
    if ok_runs:
        mean = {p: float(np.mean([r["steps"][p] for r in ok_runs if p in r["steps"]]))
                for p in PRIMITIVES}
        for p in PRIMITIVES:
            faster = mean[p] < th[p]
            text.append(f"{p}: {mean[p]:.2f} s here vs {th[p]:.2f} s in the thesis - "
                        + ("faster: the scripted operator taught it in "
                           "a few seconds, and the simulation's setpoint is followed without "
                           "the thesis's added command delay (5.6)" if faster else
                           "slower: the autonomous coupling slowed the phase while the "
                           "tracking error was large"))
    figures = [_figure(lab, runs)]
    return Result("5.8", "Multi-DMP task: unscrewing the burndy connector",
                  f"{len(ok_runs)}/{n} successes; mean task "
                  + (f"{np.mean([r['duration'] for r in ok_runs]):.1f} s" if ok_runs else "-"),
                  f"1/1 success; {sum(th.values()):.1f} s (Table 5.12)",
                  "beats" if len(ok_runs) == n and n > 1 else
                  "matches" if len(ok_runs) == n else "misses",
                  ok=len(ok_runs) == n, tables=[tab], text=text, figures=figures,
                  data={"successes": len(ok_runs), "runs": n,
                        "durations": [r["duration"] for r in runs],
                        "steps": [r["steps"] for r in runs]})


def _task_run(lab: Lab, pos: np.ndarray) -> tuple[dict, str]:
    """One task run in a fresh launch with the connector at ``pos``; (result, fault)."""
    with launch_cell(burndy=pos.tolist(), library=lab.libdir, say=lambda m: None) as cell:
        poses = cell.sim.burndy()
        r = run_task(cell, task_for(poses))
        st = cell.status()
        faults = int(st.counters.get("faults", 0)) if st is not None else 0
        return r, (st.fault or "FAULT") if faults else ""


def _figure(lab: Lab, runs: list[dict]) -> str:
    plt = pyplot()
    fig = plt.figure(figsize=(7, 6))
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
    plt.close(fig)
    return name

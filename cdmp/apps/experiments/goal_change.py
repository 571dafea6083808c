"""5.4 Dynamic goal change (Table 5.5, Figures 5.15-5.17).

Static: the reach primitive runs in AUTONOMOUS (task space) with its goal moved along X in
steps of :data:`STEP`; the error of the DMP output at the expected finishing time (the
demonstration's duration) and the time it needs to settle within 1 mm. The thesis's own steps
(+-200 and +-400 mm, Table 5.5) are run as the thesis reports them, the DMP's prediction at
the expected finishing time: the primitive's position DOFs rolled out open loop (no robot),
with our steps beside them. Online: the goal is moved by one step
while the primitive runs; goal dynamics must keep the acceleration free of a step.
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import (
    REACH,
    THESIS,
    Check,
    Lab,
    Result,
    Track,
    track,
    versus,
)
from cdmp.apps.report import pyplot, table
from cdmp.protocol import GeneratorState, Mode, Space

__all__ = ["run", "checks", "open_loop", "STEP", "THESIS_STEPS"]

STEP = 0.05
"""Goal step along X [m]: the thesis used 200 mm on a ~460 mm motion; ours moves ~0.4 m in a
smaller free space around the device, so a quarter of the thesis's step."""
SETTLE = 0.001  # [m]
THESIS_STEPS = (0.4, 0.2, 0.0, -0.2, -0.4)
"""The thesis's goal offsets along X [m] (Table 5.5: A, B, original, C, D)."""
THRESHOLD = 0.002
"""The step's goal threshold [m]: the supervisor's ``step_done`` needs the robot's TCP within
it (a run that times out short of the goal never gets one)."""
FINAL_MM = 2.0  # the DMP must end within this of its goal [mm]
ROBOT_FINAL_MM = THRESHOLD * 1e3 + 0.5
"""The compliant robot must end within the step's threshold of its goal, and a half mm for the
hold settling on after the step is done [mm]: the supervisor ends the step once the robot is
within the threshold, and the compliant hold still moves after that (a fresh-clone CI saw
2.03 mm at the end against the 2 mm threshold); a run that timed out 3-9 mm short fails it."""
SETTLE_MARGIN = 1.0
"""The DMP must settle within 1 mm of its goal by this long after the expected finishing time
(the demonstration's duration) [s]; measured before it (4.9-5.0 s of 5.06 s, full run)."""
STEP_SHARE = 0.3  # the largest 10 ms change of acceleration, share of an instant goal jump


def checks(static: list[dict], online: dict, acc_jump: float, acc_step: float,
           duration: float) -> list[Check]:
    """"Behaviour held" of 5.4 from the measured runs: each static run reached ``step_done``
    (``step_done``: 1.0 / 0.0), its DMP settled within 1 mm of its goal by
    :data:`SETTLE_MARGIN` after ``duration`` [s] (``settle_s``), its DMP ended within
    :data:`FINAL_MM` of its goal and the robot within :data:`ROBOT_FINAL_MM`; the online run
    reached ``step_done`` and its DMP the new goal; the online change moved the DMP's
    acceleration by less than :data:`STEP_SHARE` of what an instantaneous goal jump would
    (``acc_jump`` against ``acc_step`` [m/s^2])."""
    out = []
    for a in static:
        off = f"goal {a['offset'] * 1e3:+.0f} mm"
        out += [Check(f"{off}: step_done reached", float(a["step_done"]), 0.5, above=True),
                Check(f"{off}: DMP within 1 mm of its goal after", a["settle_s"],
                      duration + SETTLE_MARGIN, "s"),
                Check(f"{off}: DMP final error", a["final_err_mm"], FINAL_MM, "mm"),
                Check(f"{off}: robot final error", a["robot_final_err_mm"], ROBOT_FINAL_MM,
                      "mm")]
    out += [Check("online change: step_done reached", float(online["step_done"]), 0.5,
                  above=True),
            Check("online change: DMP final error from the new goal", online["final_err_mm"],
                  FINAL_MM, "mm"),
            Check("online change: largest 10 ms change of the DMP acceleration, share of an "
                  "instant goal jump's", acc_jump / max(acc_step, 1e-12), STEP_SHARE)]
    return out


def open_loop(prim, offsets) -> list[dict]:
    """The position DOFs of ``prim`` rolled out open loop with the goal moved along X by each
    of ``offsets`` [m]: X at the expected finishing time (the demonstration's duration) and
    its error [mm], as Table 5.5."""
    pos = prim.select("position")
    g0 = np.asarray(pos.goal[:3], float)
    out = []
    for off in offsets:
        goal = g0 + np.array([off, 0.0, 0.0])
        roll = pos.rollout(goal=goal)
        x_t = float(roll.y[-1, 0])
        out.append({"offset": float(off), "goal_x": float(goal[0]), "x_at_T": x_t,
                    "err_x_T_mm": abs(x_t - goal[0]) * 1e3})
    return out


def _running(tr: Track) -> np.ndarray:
    return np.array([s in (GeneratorState.RUNNING, GeneratorState.DONE) for s in tr.state])


def _analyse(tr: Track, goal: np.ndarray, duration: float) -> dict:
    run = _running(tr)
    if not run.any():
        raise RuntimeError("the primitive never ran")
    i0 = int(np.argmax(run))
    t = tr.t - tr.t[i0]
    idx = np.flatnonzero(run)
    at_t = idx[np.argmin(np.abs(t[idx] - duration))]
    y = tr.y[:, :3]
    err = np.linalg.norm(y - goal, axis=1)
    inside = idx[err[idx] < SETTLE]
    settle = float(t[inside[0]]) if inside.size else float("nan")
    last = idx[-1]
    return {"t": t, "run": run, "i0": i0,
            "x_at_T": float(y[at_t, 0]), "err_x_T_mm": float(abs(y[at_t, 0] - goal[0]) * 1e3),
            "err_T_mm": float(err[at_t] * 1e3),
            "robot_err_T_mm": float(np.linalg.norm(tr.pos[at_t] - goal) * 1e3),
            "settle_s": settle, "final_err_mm": float(err[last] * 1e3),
            "phase_T": float(tr.phase[at_t]),
            "robot_final_err_mm": float(np.linalg.norm(tr.pos[last] - goal) * 1e3)}


def _acceleration(tr: Track, run: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t, y = tr.t[run], tr.y[run, :3]
    keep = np.concatenate([[True], np.diff(t) > 1e-6])
    t, y = t[keep], y[keep]
    if len(t) < 5:
        return t, np.zeros(len(t))
    v = np.gradient(y, t, axis=0)
    a = np.gradient(v, t, axis=0)
    return t, np.linalg.norm(a, axis=1)


def run(lab: Lab) -> Result:
    cell = lab.cell
    lab.ensure_reach()
    prim = lab.primitive().select("position", "quaternion")
    g0 = np.asarray(prim.goal[:3], float)
    duration = float(prim.duration)
    offsets = (1, 0) if lab.quick else (2, 1, 0, -1, -2)
    static, tracks = [], {}
    for k in offsets:
        lab.reset()
        goal = g0 + np.array([k * STEP, 0.0, 0.0])
        res = cell.run_primitive(REACH, space=Space.TASK, goal=goal.tolist(),
                                 threshold=THRESHOLD, timeout=40.0)
        tr = track(res.telemetry)
        a = _analyse(tr, goal, duration)
        a.update(offset=k * STEP, goal=goal, mode=res.mode.value,
                 step_done=any(e.kind == "step_done" for e in res.events))
        static.append(a)
        tracks[k] = tr
        lab.say(f"5.4 static goal {k * STEP:+.2f} m: error at T {a['err_T_mm']:.2f} mm, "
                f"settled within 1 mm after {a['settle_s']:.2f} s")
    # online: one step along +X at 35 % of the motion
    lab.reset()
    goal_new = g0 + np.array([STEP, 0.0, 0.0])
    marks = cell.mark()
    cell.events()
    cell.run(primitive=REACH, space=Space.TASK, threshold=THRESHOLD, timeout=40.0)
    cell.wait_mode(Mode.AUTONOMOUS, timeout=30)
    cell.wait_robot(0.35 * duration)
    g = cell.generator()
    s_change = float(g.phase) if g is not None else 0.0
    cell.goal(goal_new.tolist())
    cell.wait_mode(Mode.IDLE, Mode.HOLD, timeout=120)
    _, telem = cell.recorded(marks)
    events_on = cell.events()
    tr_on = track(telem)
    on = _analyse(tr_on, goal_new, duration)
    on["step_done"] = any(e.kind == "step_done" for e in events_on)
    _, acc_on = _acceleration(tr_on, _running(tr_on))
    _, acc_nom = _acceleration(tracks[0], _running(tracks[0]))
    peak_on, peak_nom = float(acc_on.max()), float(acc_nom.max())
    jump_on = float(np.abs(np.diff(acc_on)).max()) if acc_on.size > 1 else 0.0
    jump_nom = float(np.abs(np.diff(acc_nom)).max()) if acc_nom.size > 1 else 0.0
    # what an instantaneous goal jump would do to the acceleration of the modified form
    # (the goal enters with K (1 - s)): the yardstick for "no acceleration step"
    step_equiv = float(prim.stiffness) * (1.0 - s_change) * STEP
    lab.say(f"5.4 online goal change: largest 10 ms change of acceleration {jump_on:.3f} m/s^2 "
            f"(an instant goal jump: {step_equiv:.1f} m/s^2), peak {peak_on:.3f} m/s^2 "
            f"(unchanged run {peak_nom:.3f}), final error {on['final_err_mm']:.2f} mm")

    rows = [[f"{a['offset'] * 1e3:+.0f}", a["goal"][0] * 1e3, a["x_at_T"] * 1e3,
             a["err_x_T_mm"], a["err_T_mm"], a["robot_err_T_mm"], a["settle_s"],
             a["final_err_mm"], a["robot_final_err_mm"]] for a in static]
    tab = table(rows, ["goal offset X [mm]", "set goal X [mm]", "DMP X at T [mm]",
                       "X error at T [mm]", "3-D error at T [mm]", "robot error at T [mm]",
                       "settle <1 mm [s]", "DMP final error [mm]", "robot final error [mm]"])
    # the thesis's steps (and ours) as Table 5.5 reports them: the DMP's prediction at T
    thesis = {round((r[1] - 436.06) / 1e3, 3): r for r in THESIS["5.5"]}
    ours_steps = sorted({a["offset"] for a in static} - set(THESIS_STEPS), reverse=True)
    ol = open_loop(prim, [*THESIS_STEPS, *ours_steps])
    ol_rows = []
    for a in ol:
        th = thesis.get(round(a["offset"], 3))
        ol_rows.append([f"{a['offset'] * 1e3:+.0f}", a["goal_x"] * 1e3, a["x_at_T"] * 1e3,
                        a["err_x_T_mm"], th[0] if th else "", th[1] if th else "",
                        th[2] if th else "", th[3] if th else ""])
    tab_ol = table(ol_rows, ["goal offset X [mm]", "set goal X [mm]", "DMP X at T [mm]",
                             "X error at T [mm]", "thesis prediction", "thesis set goal [mm]",
                             "thesis reached [mm]", "thesis X error at T [mm]"])
    tab_on = table([["unchanged goal", peak_nom, jump_nom, static[offsets.index(0)]
                     ["final_err_mm"]],
                    [f"goal +{STEP * 1e3:.0f} mm at {0.35 * duration:.2f} s", peak_on, jump_on,
                     on["final_err_mm"]]],
                   ["run", "peak |a| DMP [m/s^2]", "max |a| change in 10 ms [m/s^2]",
                    "final DMP error [mm]"])
    by_off = {round(a["offset"], 3): a for a in ol}
    worst = by_off[max(THESIS_STEPS)]
    th_worst = thesis[max(THESIS_STEPS)]
    verdict, s1 = versus(f"DMP X error at the expected finishing time for the thesis's "
                         f"{max(THESIS_STEPS) * 1e3:+.0f} mm goal change (open loop)",
                         worst["err_x_T_mm"], th_worst[3], "mm")
    pairs = [(by_off[round(k, 3)]["err_x_T_mm"], thesis[round(k, 3)][3])
             for k in THESIS_STEPS if k != 0.0]
    n_lower = sum(o < th for o, th in pairs)
    s0 = (f"Over the thesis's four moved goals the open-loop error at T was lower than the "
          f"thesis's in {n_lower} of {len(pairs)}; with our goal {static[0]['offset'] * 1e3:+.0f}"
          f" mm the closed-loop DMP erred {static[0]['err_x_T_mm']:.2f} mm at T (its phase "
          f"there {static[0]['phase_T']:.3f}), the open-loop one "
          f"{by_off[round(static[0]['offset'], 3)]['err_x_T_mm']:.2f} mm (phase "
          f"{float(prim.phase_end):.3f}).")
    s2 = (f"Online change of {STEP * 1e3:.0f} mm at phase {s_change:.2f}: an instantaneous "
          f"goal jump would step the DMP acceleration by K (1 - s) dg = {step_equiv:.1f} m/s^2; "
          f"the largest change of acceleration within one 10 ms sample was {jump_on:.3f} "
          f"m/s^2 ({jump_on / step_equiv:.1%} of that; {jump_nom:.3f} m/s^2 without the "
          f"change). The peak acceleration was {peak_on:.3f} m/s^2 ({peak_nom:.3f} without "
          f"the change); the run ended {on['final_err_mm']:.2f} mm from the new goal (the "
          "thesis shows its online change in Fig. 5.17, without numbers).")
    cks = checks(static, on, jump_on, step_equiv, duration)
    figures = [_figure(lab, tracks, static, tr_on, on, goal_new)]
    settles = [a["settle_s"] for a in static]
    return Result("5.4", "Dynamic goal change: static and online",
                  f"X error at T {worst['err_x_T_mm']:.2f} mm for +400 mm (open loop); "
                  f"robot runs settle in <= {np.nanmax(settles):.2f} s; online max 10 ms "
                  f"change of acceleration {jump_on / step_equiv:.1%} of a step",
                  f"{th_worst[3]} mm for +400 mm (Table 5.5)", verdict,
                  ok=all(c.held for c in cks), tables=[tab, tab_ol, tab_on], checks=cks,
                  text=[s1, s0, s2], figures=figures,
                  data={"static": [{k: v for k, v in a.items() if k not in ("t", "run")}
                                   for a in static],
                        "online": {k: v for k, v in on.items() if k not in ("t", "run")},
                        "peak_acc_online": peak_on, "peak_acc_nominal": peak_nom,
                        "acc_jump_online": jump_on, "acc_jump_nominal": jump_nom,
                        "acc_step_equivalent": step_equiv, "open_loop": ol})


def _figure(lab, tracks, static, tr_on, on, goal_new) -> str:
    plt = pyplot()
    fig = plt.figure(figsize=(13, 4.5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax_x = fig.add_subplot(1, 3, 2)
    ax_on = fig.add_subplot(1, 3, 3)
    for (_k, tr), a in zip(tracks.items(), static, strict=True):
        m = _running(tr)
        ax3.plot(*tr.y[m, :3].T, lw=1.0, label=f"{a['offset'] * 1e3:+.0f} mm")
        ax3.scatter(*a["goal"], color="k", s=12)
        ax_x.plot(a["t"][m], tr.y[m, 0], lw=1.0, label=f"{a['offset'] * 1e3:+.0f} mm")
    first = next(iter(tracks.values()))
    ax3.scatter(*first.y[int(np.argmax(_running(first))), :3], color="r", s=20)
    ax3.set_title("paths (cf. Fig. 5.15)", fontsize=9)
    ax3.legend(fontsize=7)
    ax_x.set_xlabel("time [s]")
    ax_x.set_ylabel("DMP x [m]")
    ax_x.set_title("x vs time (cf. Fig. 5.16)", fontsize=9)
    m = _running(tr_on)
    ax_on.plot(tr_on.y[m, 0], tr_on.y[m, 2], lw=1.0, label="DMP (goal moved online)")
    ax_on.plot(tr_on.pos[m, 0], tr_on.pos[m, 2], lw=0.8, ls="--", label="robot TCP")
    ax_on.scatter([goal_new[0]], [goal_new[2]], color="k", s=12, label="new goal")
    ax_on.set_xlabel("x [m]")
    ax_on.set_ylabel("z [m]")
    ax_on.set_title("online goal change (cf. Fig. 5.17)", fontsize=9)
    ax_on.legend(fontsize=7)
    name = "e54_goal_change.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name

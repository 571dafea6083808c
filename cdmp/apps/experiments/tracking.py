"""5.6 Autonomous mode tracking at normal and half stiffness (Tables 5.6-5.8).

The reach primitive runs in task space at the thesis's joint impedance (Table 5.6, through the
supervisor) and again at half of it (sent to the generator directly: the supervisor keeps the
Table 5.6 values fixed). The figure is the RMSE between the DMP setpoint and the measured
robot: TCP position [mm] and quaternion (FK of the measured joints), and joints [deg].

Each of the three runs (normal stiffness at the taught speed, normal stiffness slowed with
``tau`` to the thesis's mean TCP speed, half stiffness) is made twice: without and with the
generator's model-based feed-forward torque (``feedforward``, :mod:`generator.feedforward`:
the inverse dynamics of the commanded motion, as KUKA's controller compensates its own
dynamics), at the same stiffness. The error is split into the IK part (the DMP's task
setpoint against FK of the joint setpoint made of it) and the servo part (that joint setpoint
against the measured joints).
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
    fk_many,
    rmse,
    track,
    versus,
    wait_generator,
)
from cdmp.apps.report import pyplot, table
from cdmp.protocol import GeneratorOp, GeneratorState, Space
from controller.policy import AUTONOMOUS_STIFFNESS, DAMPING, autonomous_coupling

__all__ = ["run", "measure", "checks", "RUNS", "TARGET_MM"]

NAMES = ["X [mm]", "Y [mm]", "Z [mm]", "qw", "qx", "qy", "qz"]

# The thesis's 5.6 primitive: [136.8, 292.7, 821] mm to [593.6, -222.2, 368.8] mm in 15.93 s,
# a mean speed of at least (straight line) 51.7 mm/s
THESIS_SPEED = float(np.linalg.norm(np.subtract([593.6, -222.2, 368.8], [136.8, 292.7, 821.0])
                                    )) / 15.93 * 1e-3  # [m/s]


def path_speed(tr: Track, mask: np.ndarray) -> float:
    """Mean TCP speed along the measured path while the primitive runs [m/s]."""
    p, t = tr.pos[mask], tr.t[mask]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() / max(t[-1] - t[0], 1e-9))


def measure(tr: Track) -> dict:
    """RMSE of the DMP setpoint against the robot while the primitive runs."""
    m = np.array([s is GeneratorState.RUNNING for s in tr.state])
    if m.sum() < 10:
        raise RuntimeError("the primitive did not run long enough to measure tracking")
    cart = np.concatenate([rmse(tr.y[m, :3], tr.pos[m]) * 1e3, rmse(tr.y[m, 3:7], tr.quat[m])])
    joints = np.degrees(rmse(tr.q_des[m], tr.q[m]))
    pos_des, _ = fk_many(tr.q_des[m])  # where the joint setpoint puts the TCP
    ik = rmse(tr.y[m, :3], pos_des) * 1e3
    servo = rmse(pos_des, tr.pos[m]) * 1e3
    return {"cart": cart, "joints": joints, "pos_mm": float(np.linalg.norm(cart[:3])),
            "ik_mm": ik, "servo_mm": servo, "mask": m}


TARGET_MM = 1.0
"""Issue 13's tracking target: TCP position RMSE with feed-forward, at Table 5.6 stiffness [mm]
(reported beside the behaviour, not part of it)."""

RUNS = ("normal", "slow", "half")
"""normal stiffness at the taught speed, normal stiffness at the thesis's speed, half."""


def checks(off: dict, on: dict) -> list[Check]:
    """"Behaviour held" of 5.6 from the measured TCP RMSE norms [mm] of each run in
    :data:`RUNS`, without (``off``) and with (``on``) feed-forward: halving the stiffness
    raised the error (precision traded for compliance: "If the impedance parameter is reduced
    by 50% of the initial used value, to have a more compliant behaviour, the resulting
    precision is reduced as shown in Table 5.8", 5.6; the tables' own norms, 5.61 then 5.05 mm,
    are 0.90x, their X and Y worse, Z better) and the feed-forward
    lowered it in every run made both ways (the quick form runs feed-forward at the taught
    speed only)."""
    out = [Check("half / normal stiffness TCP RMSE, no feed-forward",
                 off["half"] / max(off["normal"], 1e-12), 1.0, above=True)]
    out += [Check(f"{r}: TCP RMSE with / without feed-forward", on[r] / max(off[r], 1e-12),
                  1.0) for r in RUNS if r in on and r in off]
    return out


def _half(lab: Lab, feedforward: bool) -> Track:
    """The reach at half the Table 5.6 stiffness, straight to the generator (blended in before
    the motion starts; the supervisor keeps the Table 5.6 values fixed)."""
    cell = lab.cell
    lab.reset()
    k = np.array(AUTONOMOUS_STIFFNESS)
    marks = cell.mark()
    cell.generator_control(GeneratorOp.HOLD, stiffness=0.5 * k, damping_ratio=np.array(DAMPING))
    cell.wait_robot(0.6)
    cell.generator_control(GeneratorOp.RUN, name=REACH, space=Space.TASK, stiffness=0.5 * k,
                           damping_ratio=np.array(DAMPING), coupling=autonomous_coupling("task"),
                           options={"retreat": "phase", "feedforward": feedforward})
    wait_generator(cell, (GeneratorState.RUNNING, GeneratorState.DONE), timeout=30)
    wait_generator(cell, (GeneratorState.DONE, GeneratorState.STOPPED, GeneratorState.IDLE),
                   timeout=120)
    cell.wait_robot(0.1)
    cell.generator_control(GeneratorOp.HOLD, stiffness=k, damping_ratio=np.array(DAMPING))
    _, telem = cell.recorded(marks)
    return track(telem)


def _one(lab: Lab, run: str, feedforward: bool, tau: float) -> tuple[Track, dict]:
    if run == "half":
        tr = _half(lab, feedforward)
    else:
        lab.reset()
        res = lab.cell.run_primitive(REACH, space=Space.TASK, threshold=0.002,
                                     timeout=40.0 * tau, tau=None if run == "normal" else tau,
                                     feedforward=feedforward)
        tr = track(res.telemetry)
    m = measure(tr)
    m["speed"] = path_speed(tr, m["mask"])
    lab.say(f"5.6 {run}, feed-forward {'on' if feedforward else 'off'}: TCP RMSE "
            f"{np.round(m['cart'][:3], 3).tolist()} mm at {m['speed'] * 1e3:.1f} mm/s (IK "
            f"{np.round(m['ik_mm'], 3).tolist()}, joint servo "
            f"{np.round(m['servo_mm'], 3).tolist()})")
    return tr, m


def run(lab: Lab) -> Result:
    lab.ensure_reach()
    k = np.array(AUTONOMOUS_STIFFNESS)
    runs: dict[tuple[str, bool], dict] = {}
    tracks: dict[tuple[str, bool], Track] = {}
    tracks["normal", False], runs["normal", False] = _one(lab, "normal", False, 1.0)
    # the same primitive slowed (tau) to the thesis's mean speed: the impedance's lag grows
    # with speed, so this is the like-for-like comparison
    tau_slow = max(1.0, runs["normal", False]["speed"] / THESIS_SPEED)
    more = [("slow", False), ("half", False), ("normal", True)]
    if not lab.quick:
        more += [("slow", True), ("half", True)]
    for run, ff in more:
        tracks[run, ff], runs[run, ff] = _one(lab, run, ff, tau_slow)
    lab.reset()
    nan = {"cart": np.full(7, np.nan), "joints": np.full(7, np.nan), "ik_mm": np.full(3, np.nan),
           "servo_mm": np.full(3, np.nan), "speed": np.nan}
    made = list(runs)
    for r in RUNS:  # a run the quick form does not make: NaN in the tables
        runs.setdefault((r, True), nan)
    norm = {key: float(np.linalg.norm(m["cart"][:3])) for key, m in runs.items()}
    off = {r: norm[r, False] for r in RUNS}
    on = {r: norm[r, True] for r in RUNS if (r, True) in made}
    on_all = {r: norm[r, True] for r in RUNS}
    label = {"normal": "K (Table 5.6), taught speed", "slow": f"K, slowed (tau {tau_slow:.2f})",
             "half": "K / 2 (Table 5.8), taught speed"}
    rows = []
    for i, n in enumerate(NAMES):
        row = [n]
        for r in RUNS:
            row += [f"{runs[r, False]['cart'][i]:.4g}", f"{runs[r, True]['cart'][i]:.4g}"]
        rows.append(row + [f"{THESIS['5.7'][i]:.4g}", f"{THESIS['5.8'][i]:.4g}"])
    rows.append(["norm of X, Y, Z [mm]", *[f"{norm[r, ff]:.4g}" for r in RUNS
                                           for ff in (False, True)],
                 f"{np.linalg.norm(THESIS['5.7'][:3]):.4g}",
                 f"{np.linalg.norm(THESIS['5.8'][:3]):.4g}"])
    tab = table(rows, ["state variable", *[f"{r} {'ff on' if ff else 'no ff'}" for r in RUNS
                                           for ff in (False, True)],
                       "Table 5.7 (thesis)", "Table 5.8 (thesis)"])
    speed_tab = table([[label[r], "on" if ff else "off", runs[r, ff]["speed"] * 1e3,
                        *np.round(runs[r, ff]["ik_mm"], 3).tolist(),
                        *np.round(runs[r, ff]["servo_mm"], 3).tolist(), norm[r, ff]]
                       for r in RUNS for ff in (False, True)]
                      + [["thesis (Table 5.7)", "not stated (Sunrise joint impedance)",
                          f">= {THESIS_SPEED * 1e3:.1f}", "", "", "", "", "", "",
                          float(np.linalg.norm(THESIS["5.7"][:3]))]],
                      ["run", "feed-forward", "mean TCP speed [mm/s]", "IK X [mm]", "IK Y",
                       "IK Z", "servo X [mm]", "servo Y", "servo Z", "TCP RMSE (norm) [mm]"])
    jrows = [[f"A{j + 1}", k[j], *[runs[r, ff]["joints"][j] for r in RUNS
                                   for ff in (False, True)]] for j in range(7)]
    jtab = table(jrows, ["joint", "K [N m/rad]", *[f"RMSE [deg] {r} {'ff' if ff else 'no ff'}"
                                                    for r in RUNS for ff in (False, True)]])
    th_n = float(np.linalg.norm(THESIS["5.7"][:3]))
    th_h = float(np.linalg.norm(THESIS["5.8"][:3]))
    at = "slow" if "slow" in on else "normal"  # the quick form: the taught speed only
    v, s1 = versus(f"TCP position RMSE (norm of X, Y, Z) at Table 5.6 stiffness, "
                   f"{runs[at, True]['speed'] * 1e3:.0f} mm/s (the thesis >= "
                   f"{THESIS_SPEED * 1e3:.0f} mm/s), with feed-forward", on[at], th_n, "mm")
    _, s2 = versus("The same without feed-forward", off[at], th_n, "mm")
    _, s3 = versus("TCP position RMSE at half stiffness with feed-forward", on_all["half"],
                   th_h, "mm")
    text = [s1, s2] + ([s3] if "half" in on else [])
    for r in on:
        a, b = runs[r, False], runs[r, True]
        text.append(
            f"{label[r]}: feed-forward took the TCP RMSE from {off[r]:.2f} to {on[r]:.2f} mm; "
            f"of it the IK part (DMP task setpoint against FK of the joint setpoint) is "
            f"{np.linalg.norm(a['ik_mm']):.2f} -> {np.linalg.norm(b['ik_mm']):.2f} mm and "
            f"the servo part (joint setpoint against the measured joints) "
            f"{np.linalg.norm(a['servo_mm']):.2f} -> {np.linalg.norm(b['servo_mm']):.2f} mm.")
    worst_axis = {r: float(np.max(runs[r, True]["cart"][:3])) for r in on}
    met = {r: worst_axis[r] < TARGET_MM for r in worst_axis}
    text.append("Issue 13 target (TCP position RMSE < 1 mm per axis with feed-forward): "
                + "; ".join(f"{label[r]} {worst_axis[r]:.2f} mm "
                            f"({'met' if met[r] else 'NOT met'})" for r in worst_axis) + ".")
    ratio = off["half"] / max(off["normal"], 1e-12)
    ratio_ff = on_all["half"] / max(on_all["normal"], 1e-12)
    text.append(f"Without feed-forward, halving the stiffness changed the TCP RMSE {ratio:.2f}x "
                f"(thesis: {th_h / th_n:.2f}x); with it {ratio_ff:.2f}x.")
    cks = checks(off, on)
    figures = [_figure(lab, tracks["normal", False], runs["normal", False],
                       tracks["normal", True], runs["normal", True])]
    return Result("5.6", "Autonomous tracking at normal and half stiffness",
                  f"TCP RMSE with feed-forward {on_all['normal']:.2f} (K), "
                  f"{on_all['slow']:.2f} (K, thesis's speed), {on_all['half']:.2f} mm (K/2); "
                  f"without {off['normal']:.2f}, {off['slow']:.2f}, {off['half']:.2f} mm",
                  f"{th_n:.2f} mm (Table 5.7), {th_h:.2f} mm (Table 5.8)", v,
                  ok=all(c.held for c in cks), tables=[tab, speed_tab, jtab], checks=cks,
                  text=text, figures=figures,
                  data={"normal_mm": runs["normal", False]["cart"][:3].tolist(),
                        "half_mm": runs["half", False]["cart"][:3].tolist(),
                        "normal_norm": off["normal"], "half_norm": off["half"],
                        "normal_joint_deg": runs["normal", False]["joints"].tolist(),
                        "half_joint_deg": runs["half", False]["joints"].tolist(),
                        "slow_norm": off["slow"], "slow_tau": tau_slow,
                        "speed": runs["normal", False]["speed"],
                        "slow_speed": runs["slow", False]["speed"],
                        "ff_norm": on, "ff_mm": {r: runs[r, True]["cart"][:3].tolist()
                                                 for r in on},
                        "ff_speed": {r: runs[r, True]["speed"] for r in on}})


def _figure(lab, ntr, normal, htr, half) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex="col")
    for col, (tr, mm, label) in enumerate(((ntr, normal, "normal K, no feed-forward"),
                                           (htr, half, "normal K, feed-forward"))):
        m = mm["mask"]
        t = tr.t[m] - tr.t[m][0]
        for j, c in enumerate("xyz"):
            ax = axes[j, col]
            ax.plot(t, tr.y[m, j], color="r", lw=1.0, label="DMP")
            ax.plot(t, tr.pos[m, j], color="b", lw=0.8, label="robot")
            ax.set_ylabel(f"{c} [m]")
        axes[0, col].set_title(f"5.6 {label} (cf. Fig. 5.20)", fontsize=9)
        axes[-1, col].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7)
    name = "e56_tracking.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name

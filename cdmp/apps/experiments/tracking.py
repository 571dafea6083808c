"""5.6 Autonomous mode tracking at normal and half stiffness (Tables 5.6-5.8).

The reach primitive runs in task space at the thesis's joint impedance (Table 5.6, through the
supervisor) and again at half of it (sent to the generator directly: the supervisor keeps the
Table 5.6 values fixed). The figure is the RMSE between the DMP setpoint and the measured
robot: TCP position [mm] and quaternion (FK of the measured joints), and joints [deg].

The joint impedance damps the measured velocity, so the arm lags its setpoint by about
``2 zeta / omega_n`` times the speed; the reach is therefore run once more at normal stiffness,
slowed (``tau``) to the thesis's mean TCP speed, for the like-for-like figure.
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import (
    REACH,
    THESIS,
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

__all__ = ["run", "measure"]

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


def run(lab: Lab) -> Result:
    cell = lab.cell
    lab.ensure_reach()
    lab.reset()
    res = cell.run_primitive(REACH, space=Space.TASK, threshold=0.002, timeout=40.0)
    normal_tr = track(res.telemetry)
    normal = measure(normal_tr)
    lab.say(f"5.6 normal stiffness: TCP RMSE {np.round(normal['cart'][:3], 3).tolist()} mm "
            f"(IK {np.round(normal['ik_mm'], 3).tolist()}, joint servo "
            f"{np.round(normal['servo_mm'], 3).tolist()})")
    # the same primitive slowed (tau) to the thesis's mean speed: the lag of the joint
    # impedance grows with speed, so this is the like-for-like comparison
    speed = path_speed(normal_tr, normal["mask"])
    tau_slow = max(1.0, speed / THESIS_SPEED)
    lab.reset()
    res = cell.run_primitive(REACH, space=Space.TASK, threshold=0.002, timeout=90.0, tau=tau_slow)
    slow_tr = track(res.telemetry)
    slow = measure(slow_tr)
    slow_speed = path_speed(slow_tr, slow["mask"])
    lab.say(f"5.6 normal stiffness at tau {tau_slow:.2f} ({slow_speed * 1e3:.1f} mm/s, thesis "
            f">= {THESIS_SPEED * 1e3:.1f} mm/s): TCP RMSE {np.round(slow['cart'][:3], 3).tolist()}"
            " mm")
    # half stiffness, straight to the generator (blended in before the motion starts)
    lab.reset()
    k = np.array(AUTONOMOUS_STIFFNESS)
    marks = cell.mark()
    cell.generator_control(GeneratorOp.HOLD, stiffness=0.5 * k, damping_ratio=np.array(DAMPING))
    cell.wait_robot(0.6)
    cell.generator_control(GeneratorOp.RUN, name=REACH, space=Space.TASK, stiffness=0.5 * k,
                           damping_ratio=np.array(DAMPING), coupling=autonomous_coupling("task"),
                           options={"retreat": "phase"})
    wait_generator(cell, (GeneratorState.RUNNING, GeneratorState.DONE), timeout=30)
    wait_generator(cell, (GeneratorState.DONE, GeneratorState.STOPPED, GeneratorState.IDLE),
                   timeout=120)
    cell.wait_robot(0.1)
    cell.generator_control(GeneratorOp.HOLD, stiffness=k, damping_ratio=np.array(DAMPING))
    _, telem = cell.recorded(marks)
    half_tr = track(telem)
    half = measure(half_tr)
    lab.say(f"5.6 half stiffness: TCP RMSE {np.round(half['cart'][:3], 3).tolist()} mm "
            f"(IK {np.round(half['ik_mm'], 3).tolist()}, joint servo "
            f"{np.round(half['servo_mm'], 3).tolist()})")
    rows = [[n, *(f"{v:.4g}" for v in (normal["cart"][i], THESIS["5.7"][i], half["cart"][i],
                                        THESIS["5.8"][i]))] for i, n in enumerate(NAMES)]
    tab = table(rows, ["state variable", "RMSE normal K (ours)", "Table 5.7 (thesis)",
                       "RMSE half K (ours)", "Table 5.8 (thesis)"])
    jrows = [[f"A{j + 1}", k[j], normal["joints"][j], 0.5 * k[j], half["joints"][j]]
             for j in range(7)]
    jtab = table(jrows, ["joint", "K [N m/rad]", "RMSE [deg] normal", "K half",
                         "RMSE [deg] half"])
    ours_n = float(np.linalg.norm(normal["cart"][:3]))
    ours_h = float(np.linalg.norm(half["cart"][:3]))
    th_n = float(np.linalg.norm(THESIS["5.7"][:3]))
    th_h = float(np.linalg.norm(THESIS["5.8"][:3]))
    v, s1 = versus("TCP position RMSE (norm of X, Y, Z) at normal stiffness", ours_n, th_n,
                   "mm", why_better="the simulated arm has an exact model (the joint "
                   "impedance's gravity compensation is perfect) and no sensor noise, "
                   "friction or FRI latency, so the only error left is the dynamic lag",
                   why_worse="our primitive is faster than the thesis's 15.93 s one, and at "
                   "150 N m/rad the dynamic lag grows with speed")
    _, s2 = versus("TCP position RMSE at half stiffness", ours_h, th_h, "mm",
                   why_better="same reasons as at normal stiffness",
                   why_worse="halving K doubles the static deflection per newton and the lag")
    ours_s = float(np.linalg.norm(slow["cart"][:3]))
    v3, s5 = versus(f"TCP position RMSE at normal stiffness, slowed to the thesis's speed "
                    f"(tau {tau_slow:.2f}: {slow_speed * 1e3:.0f} mm/s along the path, the "
                    f"thesis >= {THESIS_SPEED * 1e3:.0f} mm/s)", ours_s, th_n, "mm",
                    why_better="at equal speed the simulated arm's exact gravity compensation "
                    "and noise-free sensing leave only the impedance's velocity lag",
                    why_worse="what is left is the joint servo's lag (the IK part is 0): it "
                    f"fell with the speed ({ours_n:.1f} -> {ours_s:.1f} mm at 1/{tau_slow:.2f} of "
                    "it) but stays larger per mm/s than on the real arm. The simulated "
                    "impedance damps the measured joint velocity (D = 2 zeta sqrt(K M_ii)), "
                    "a lag of about 2 zeta / omega_n times the speed, largest on A2; Sunrise's "
                    "controller may damp differently, which the thesis does not say")
    ratio = ours_h / max(ours_n, 1e-12)
    s3 = (f"Halving the stiffness raised our TCP RMSE {ratio:.2f}x (thesis: "
          f"{th_h / th_n:.2f}x; its Z error fell, which the thesis does not explain): "
          + ("precision traded for compliance, as expected." if ratio > 1 else
             "NOT the expected loss of precision."))
    split = table([[label, *np.round(d["ik_mm"], 3).tolist(), *np.round(d["servo_mm"], 3)
                    .tolist()] for label, d in (("normal K", normal), ("K / 2", half))],
                  ["run", "IK X [mm]", "IK Y", "IK Z", "servo X [mm]", "servo Y", "servo Z"])
    speed_rows = [["normal K, taught speed", "1.00", f"{speed * 1e3:.1f}", f"{ours_n:.2f}"],
                  ["normal K, slowed", f"{tau_slow:.2f}", f"{slow_speed * 1e3:.1f}",
                   f"{ours_s:.2f}"],
                  ["thesis (Table 5.7)", "", f">= {THESIS_SPEED * 1e3:.1f}", f"{th_n:.2f}"]]
    speed_tab = table(speed_rows, ["run", "tau", "mean TCP speed [mm/s]",
                                   "TCP RMSE (norm) [mm]"])
    s4 = ("Split of the TCP error: 'IK' is the DMP's task-space setpoint against FK of the "
          "joint setpoint the generator's IK made of it, 'servo' that joint setpoint against "
          "the measured joints (the impedance's lag and static deflection).")
    figures = [_figure(lab, normal_tr, normal, half_tr, half)]
    return Result("5.6", "Autonomous tracking at normal and half stiffness",
                  f"TCP RMSE {ours_n:.2f} mm (K), {ours_h:.2f} mm (K/2); {ours_s:.2f} mm (K) "
                  f"at the thesis's speed ({v3} it)",
                  f"{th_n:.2f} mm (Table 5.7), {th_h:.2f} mm (Table 5.8)", v,
                  ok=ratio > 1, tables=[tab, jtab, split, speed_tab],
                  text=[s1, s2, s5, s3, s4], figures=figures,
                  data={"normal_mm": normal["cart"][:3].tolist(),
                        "half_mm": half["cart"][:3].tolist(), "normal_norm": ours_n,
                        "half_norm": ours_h, "normal_joint_deg": normal["joints"].tolist(),
                        "half_joint_deg": half["joints"].tolist(),
                        "slow_norm": ours_s, "slow_tau": tau_slow, "speed": speed,
                        "slow_speed": slow_speed})


def _figure(lab, ntr, normal, htr, half) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex="col")
    for col, (tr, mm, label) in enumerate(((ntr, normal, "normal K"), (htr, half, "K / 2"))):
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

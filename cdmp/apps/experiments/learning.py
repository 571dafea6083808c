"""5.3 Learning DMPs from a demonstration (Table 5.4, Figures 5.8-5.14).

The hand-guided reach demonstration (13 DOFs: 7 joints, TCP position and quaternion) is
learned by the supervisor twice: with the thesis's Table 5.4 parameters (K 50, D 80, 50
kernels, bandwidth h 1.0) and with our defaults. Each primitive is read back from the library
and rolled out open loop; the figure is the RMSE between the demonstration and the
reproduction, joints [rad] and TCP position [mm].
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import REACH, THESIS, Lab, Result, rmse, versus
from cdmp.apps.report import pyplot, table

__all__ = ["run", "PARAMETER_SETS"]

PARAMETER_SETS = {
    "thesis (Table 5.4)": {"name": f"{REACH}-t54", **THESIS["5.4"]},
    "ours (defaults)": {"name": REACH},
}


def _reproduction(prim, demo: dict) -> tuple[np.ndarray, np.ndarray]:
    """Demo samples and the open-loop reproduction at the demo's sample times."""
    t = np.asarray(demo["t"], float)
    y = np.asarray(demo["Y"], float)
    roll = prim.rollout(dt=float(np.mean(np.diff(t))))
    n = min(len(roll.t), len(t))
    rep = np.array([np.interp(t[:n], roll.t, roll.y[:, j]) for j in range(roll.y.shape[1])]).T
    return y[:n], rep


def run(lab: Lab) -> Result:
    cell = lab.cell
    lab.ensure_reach()
    demo = cell.library.get("demo", REACH)
    rows, curves, figures = [], {}, []
    for label, params in PARAMETER_SETS.items():
        params = dict(params)
        name = params.pop("name")
        if name != REACH:
            learned = cell.learn(REACH, name=name, label=label, **params)
        else:
            learned = lab.reach_report["learned"]
        prim = lab.primitive(name)
        y, rep = _reproduction(prim, demo)
        err = rmse(y, rep)
        joint = float(err[:7].mean())
        cart_mm = float(err[7:10].mean() * 1e3)
        quat = float(err[10:14].mean())
        curves[label] = rep
        rows.append([label, f"K {prim.stiffness:g}, D {prim.damping:g}",
                     int(learned["n_kernels"]), params.get("bandwidth", "auto"),
                     learned["learn_ms"], joint, float(np.degrees(joint)), cart_mm, quat])
        lab.say(f"5.3 {label}: joint RMSE {joint:.4f} rad, Cartesian RMSE {cart_mm:.3f} mm, "
                f"learned in {learned['learn_ms']:.1f} ms")
    rows.append(["thesis (real robot)", "K 50, D 80", 50, 1.0, "", THESIS["5.4_joint_rmse"],
                 float(np.degrees(THESIS["5.4_joint_rmse"])), THESIS["5.4_cart_rmse_mm"], ""])
    tab = table(rows, ["fit", "transformation system", "kernels", "bandwidth h",
                       "learn [ms]", "joint RMSE [rad]", "[deg]", "TCP position RMSE [mm]",
                       "quaternion RMSE"])
    t54 = rows[0]
    ours = rows[1]
    v1, s1 = versus("Joint RMSE with Table 5.4's parameters", t54[5], THESIS["5.4_joint_rmse"],
                    "rad", why_better="our demonstration is shorter and smoother (a scripted "
                    "hand, no tremor) and the fit is a ridge regression on noise-free states",
                    why_worse="K 50 with D 80 is strongly overdamped (critical is D = 14.1): the "
                    "reproduction lags the demonstration and on a short motion the lag is a "
                    "large share of it")
    v2, s2 = versus("Cartesian RMSE with Table 5.4's parameters", t54[7],
                    THESIS["5.4_cart_rmse_mm"], "mm",
                    why_better="the scripted demonstration has no tremor to smooth away",
                    why_worse="the overdamped K 50 / D 80 system lags the demonstration; our "
                    "reach covers ~0.4 m in ~5 s (the thesis's 6.75 s), so the lag in "
                    "millimetres is larger")
    _, s3 = versus("Joint RMSE with our defaults", ours[5], THESIS["5.4_joint_rmse"], "rad",
                   why_better="K 400, D 40 (critically damped, 2 sqrt(K)) follows the "
                   "demonstration closely and the automatic bandwidth overlaps the kernels",
                   why_worse="the automatic kernel bandwidth is too narrow for this motion")
    figures.append(_figure(lab, demo, curves))
    verdict = v1 if v1 == v2 else f"{v1} (joints), {v2} (Cartesian)"
    return Result("5.3", "Learning DMPs from a demonstration",
                  f"joint {t54[5]:.4f} rad, TCP {t54[7]:.2f} mm (Table 5.4 params); "
                  f"{ours[5]:.2e} rad, {ours[7]:.3f} mm (ours)",
                  f"joint {THESIS['5.4_joint_rmse']} rad, TCP {THESIS['5.4_cart_rmse_mm']} mm",
                  verdict, ok=True, tables=[tab], text=[s1, s2, s3], figures=figures,
                  data={"joint_rmse_t54": t54[5], "cart_rmse_mm_t54": t54[7],
                        "joint_rmse": ours[5], "cart_rmse_mm": ours[7]})


def _figure(lab: Lab, demo: dict, curves: dict) -> str:
    plt = pyplot()
    t = np.asarray(demo["t"], float)
    y = np.asarray(demo["Y"], float)
    fig, axes = plt.subplots(5, 2, figsize=(10, 11), sharex=True)
    cols = [(j, f"A{j + 1} [rad]") for j in range(7)] + [(7, "x [m]"), (8, "y [m]"),
                                                         (9, "z [m]")]
    for ax, (j, label) in zip(axes.T.ravel(), cols, strict=True):
        ax.plot(t, y[:, j], color="k", lw=1.2, label="demonstration")
        for (name, rep), ls in zip(curves.items(), ("--", ":"), strict=False):
            n = len(rep)
            ax.plot(t[:n], rep[:, j], ls=ls, lw=1.0, label=name)
        ax.set_ylabel(label)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle("5.3: demonstration vs reproduction (cf. Figs. 5.8-5.11)")
    name = "e53_learning.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name

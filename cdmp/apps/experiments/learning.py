"""5.3 Learning DMPs from a demonstration (Table 5.4, Figures 5.8-5.14).

The hand-guided reach demonstration (14 DOFs: 7 joints, TCP position (3) and quaternion (4);
the thesis's 13 are 7 + 3 + 3, its orientation plotted as Alpha/Beta/Gamma in Figs. 5.12-5.14)
is learned by the supervisor twice: with the thesis's method (locally weighted regression, the
quaternion's four components as DOFs, Table 5.4's K 50, D 80, 50 kernels, bandwidth h 1.0)
and with our defaults (ridge regression, the quaternion's log map, K 400, D 40, automatic
bandwidth). Each primitive is read back from the library
and rolled out open loop; the figure is the RMSE between the demonstration and the
reproduction, joints [rad] and TCP position [mm] (the thesis gives no unit for its 0.0351 and
3.3690: rad and mm assumed).
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import REACH, THESIS, Check, Lab, Result, rmse, versus
from cdmp.apps.report import pyplot, table

__all__ = ["run", "checks", "PARAMETER_SETS", "END_MM"]

PARAMETER_SETS = {
    "thesis (LWR, quaternion components, Table 5.4)": {
        "name": f"{REACH}-t54", "regressor": "lwr", "orientation": "components",
        **THESIS["5.4"]},
    "ours (defaults)": {"name": REACH},
}
"""Fit label -> the supervisor's fit parameters (``name``: the primitive learned)."""

END_MM = 1.0
"""Our defaults' reproduction must end within this of the demonstration's end [mm]."""
JOINT_RMSE = 1e-3
"""Our defaults' joint RMSE bound [rad]: the measured regime's (3.4e-5 rad in the full run)
times about 30 and 35x under the thesis's 0.0351, which a fit far off the demonstration would
still meet: a bound that a regression of our fit can fail."""
CART_RMSE_MM = 0.1
"""Our defaults' TCP position RMSE bound [mm]: the measured regime's (0.014 mm in the full run)
times about 7, for the same reason as :data:`JOINT_RMSE` (the thesis's 3.369 mm is 34x)."""


def checks(ours: dict) -> list[Check]:
    """"Behaviour held" of 5.3 from our defaults' measured reproduction (``joint`` [rad],
    ``cart_mm`` and ``end_mm`` [mm]): within bounds of the measured regime (:data:`JOINT_RMSE`,
    :data:`CART_RMSE_MM`; the thesis's 0.0351 rad and 3.369 mm could not fail) and ending at
    the demonstration's end (:data:`END_MM`)."""
    return [Check("joint RMSE, our defaults", ours["joint"], JOINT_RMSE, "rad"),
            Check("TCP position RMSE, our defaults", ours["cart_mm"], CART_RMSE_MM, "mm"),
            Check("TCP position at the end, from the demonstration's end", ours["end_mm"],
                  END_MM, "mm")]


def _reproduction(prim, demo: dict) -> tuple[np.ndarray, np.ndarray]:
    """Demo samples and the open-loop reproduction at the demo's sample times."""
    t = np.asarray(demo["t"], float)
    y = np.asarray(demo["Y"], float)
    roll = prim.rollout(dt=float(np.mean(np.diff(t))))
    n = min(len(roll.t), len(t))
    rep = np.array([np.interp(t[:n], roll.t, roll.y[:, j]) for j in range(roll.y.shape[1])]).T
    return y[:n], rep


def _lag(t: np.ndarray, y: np.ndarray, rep: np.ndarray) -> tuple[float, float]:
    """The time shift [s] of the reproduction's TCP position against the demonstration's that
    minimises their RMSE (the mean over the axes; searched both ways up to a quarter of the
    motion: positive, the reproduction behind; negative, ahead), and that RMSE [mm]."""
    best = (0.0, float(rmse(y, rep).mean()) * 1e3)
    for k in range(1, len(t) // 4):
        for sign, e in ((1, rmse(y[:-k], rep[k:])), (-1, rmse(y[k:], rep[:-k]))):
            e = float(e.mean()) * 1e3
            if e < best[1]:
                best = (sign * float(t[k] - t[0]), e)
    return best


def run(lab: Lab) -> Result:
    cell = lab.cell
    lab.ensure_reach()
    demo = cell.library.get("demo", REACH)
    t = np.asarray(demo["t"], float)
    fits, curves, figures = {}, {}, []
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
        lag, lag_mm = _lag(t[:len(y)], y[:, 7:10], rep[:, 7:10])
        f = {"k": float(prim.stiffness), "d": float(prim.damping),
             "zeta": float(prim.damping) / (2.0 * np.sqrt(float(prim.stiffness))),
             "n_kernels": int(learned["n_kernels"]),
             "bandwidth": params.get("bandwidth", "auto"),
             "regressor": params.get("regressor", "ridge"),
             "orientation": params.get("orientation", "log"), "learn_ms": learned["learn_ms"],
             "joint": float(err[:7].mean()), "cart_mm": float(err[7:10].mean() * 1e3),
             "quat": float(err[10:14].mean()),
             "end_mm": float(np.linalg.norm(y[-1, 7:10] - rep[-1, 7:10]) * 1e3),
             "lag_s": lag, "lag_rmse_mm": lag_mm}
        fits[label] = f
        curves[label] = rep
        lab.say(f"5.3 {label}: joint RMSE {f['joint']:.4f} rad, Cartesian RMSE "
                f"{f['cart_mm']:.3f} mm, learned in {f['learn_ms']:.1f} ms")
    rows = [[label, f["regressor"], f["orientation"], f"K {f['k']:g}, D {f['d']:g}",
             f["zeta"], f["n_kernels"], f["bandwidth"], f["learn_ms"], f["joint"],
             float(np.degrees(f["joint"])), f["cart_mm"], f["quat"], f["end_mm"]]
            for label, f in fits.items()]
    rows.append(["thesis (real robot, 5.3)", "LWR", "components", "K 50, D 80",
                 80.0 / (2.0 * np.sqrt(50.0)), 50, 1.0, "", THESIS["5.4_joint_rmse"],
                 float(np.degrees(THESIS["5.4_joint_rmse"])), THESIS["5.4_cart_rmse_mm"], "",
                 ""])
    tab = table(rows, ["fit", "regressor", "orientation", "transformation system",
                       "damping ratio", "kernels", "bandwidth h", "learn [ms]",
                       "joint RMSE [rad]", "[deg]", "TCP position RMSE [mm]",
                       "quaternion RMSE", "TCP end error [mm]"])
    t54, ours = fits[next(iter(PARAMETER_SETS))], fits["ours (defaults)"]
    v1, s1 = versus("Joint RMSE with the thesis's method", t54["joint"],
                    THESIS["5.4_joint_rmse"], "rad")
    v2, s2 = versus("Cartesian RMSE with the thesis's method", t54["cart_mm"],
                    THESIS["5.4_cart_rmse_mm"], "mm")
    _, s3 = versus("Joint RMSE with our defaults", ours["joint"], THESIS["5.4_joint_rmse"],
                   "rad")
    dur = float(t[-1] - t[0])
    text = [s1, s2, s3, "(The thesis gives no unit for its 0.0351 and 3.3690: rad and mm "
            "assumed.)",
            f"Our demonstration lasted {dur:.2f} s (the thesis's {THESIS['5.4_duration']} s). "
            + " ".join(f"{label}: damping ratio {f['zeta']:.2f}; "
                       + (f"the reproduction's TCP position is closest to the demonstration "
                          f"{abs(f['lag_s']):.2f} s "
                          f"{'behind' if f['lag_s'] > 0 else 'ahead of'} it "
                          f"({f['lag_rmse_mm']:.2f} mm RMSE at that shift, "
                          f"{f['cart_mm']:.2f} mm without)" if f["lag_s"] else
                          "no time shift of the reproduction, either way (up to a quarter of "
                          "the motion), lowers its TCP RMSE")
                       + f"; it ends {f['end_mm']:.2f} mm from the demonstration's end."
                       for label, f in fits.items())]
    cks = checks(ours)
    figures.append(_figure(lab, demo, curves))
    verdict = v1 if v1 == v2 else f"{v1} (joints), {v2} (Cartesian)"
    return Result("5.3", "Learning DMPs from a demonstration",
                  f"joint {t54['joint']:.4f} rad, TCP {t54['cart_mm']:.2f} mm (thesis's "
                  f"method); {ours['joint']:.2e} rad, {ours['cart_mm']:.3f} mm (ours)",
                  f"joint {THESIS['5.4_joint_rmse']} rad, TCP {THESIS['5.4_cart_rmse_mm']} mm",
                  verdict, ok=all(c.held for c in cks), tables=[tab], checks=cks, text=text,
                  figures=figures,
                  data={"joint_rmse_t54": t54["joint"], "cart_rmse_mm_t54": t54["cart_mm"],
                        "joint_rmse": ours["joint"], "cart_rmse_mm": ours["cart_mm"],
                        "fits": fits})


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

"""5.5 Robot-guidance mode (Figures 5.18-5.19).

The reach primitive is loaded in ROBOT_GUIDANCE; the scripted hand pushes the TCP along the
primitive's path, then away from it (sideways) and holds there, lets go, and pushes along the
rest. The enhanced canonical system must advance only while the operator pushes along the
path and saturate at zero when pushed away: the phase never goes back.
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import REACH, Check, Lab, Result, track
from cdmp.apps.report import pyplot, table
from cdmp.protocol import Mode, Space

__all__ = ["run", "checks", "ADVANCE_SHARE"]


def _path(prim, frac: tuple[float, float], duration: float, n: int = 6) -> np.ndarray:
    """Hand waypoints along the primitive's TCP path between fractions of its duration."""
    roll = prim.rollout()
    ts = np.linspace(frac[0], frac[1], n) * prim.duration
    pos = np.array([np.interp(ts, roll.t, roll.y[:, j]) for j in range(3)]).T
    return np.column_stack([np.linspace(0.0, duration, n), pos])


ADVANCE_SHARE = 0.5
"""Pushed away and held (then let go), the phase may advance at most this share of what
pushing along the path advanced it."""
THESIS_SATURATION = "it is saturated at the value 0"
"""The thesis on alpha_s in robot guidance (5.5, quoted)."""


def checks(max_rise: float, min_alpha: float, adv_along: float,
           adv_away: float) -> list[Check]:
    """"Behaviour held" of 5.5: the phase never went back (its largest step up, ``max_rise``),
    the decay rate saturated at 0 (``min_alpha``, never negative) and pushing away from the
    path stopped the primitive: the phase advanced by ``adv_away`` while pushed away and held,
    under :data:`ADVANCE_SHARE` of ``adv_along``, its advance while pushed along."""
    return [Check("largest phase increase", max_rise, 1e-6),
            Check("smallest alpha_s", min_alpha, -1e-9, above=True),
            Check("phase advance pushed away, share of the advance pushed along",
                  adv_away / adv_along if adv_along > 0 else float("nan"), ADVANCE_SHARE)]


def run(lab: Lab) -> Result:
    cell = lab.cell
    lab.ensure_reach()
    prim = lab.primitive().select("position")
    lab.reset()
    marks = cell.mark()
    cell.mode(Mode.ROBOT_GUIDANCE, primitive=REACH, space=Space.TASK)
    t_start = cell.robot_time()
    phases = []

    def mark(label: str) -> None:
        g = cell.generator()
        phases.append((label, cell.robot_time() - t_start, g.phase if g else float("nan")))

    cell.wait_robot(0.5)
    mark("no force (0.5 s)")
    push = 1.6 if lab.quick else 2.5
    # 1. along the path, from where the robot is
    way = _path(prim, (0.0, 0.45), push)
    way[:, 1:] += np.array(cell.state().tcp_pose[:3]) - way[0, 1:]
    cell.sim.guide(way, max_force=15.0)
    mark("pushed along the path")
    # 2. away from the path: sideways (horizontal, normal to the path direction), and hold
    here = np.array(cell.state().tcp_pose[:3])
    d = np.diff(prim.rollout().y[:, :3], axis=0).sum(axis=0)
    side = np.cross(d, [0.0, 0.0, 1.0])
    side = side / (np.linalg.norm(side) + 1e-12)
    away = np.array([[0.0, *here], [1.0, *(here + 0.06 * side)], [2.0, *(here + 0.06 * side)]])
    cell.sim.guide(away, max_force=30.0)
    mark("pushed away and held")
    cell.wait_robot(1.0)
    mark("let go (1 s)")
    # 3. along the rest of the path
    g = cell.generator()
    s = min(max(g.phase if g else 0.5, prim.phase_end), 1.0)
    done = float(np.log(s) / np.log(prim.phase_end))  # fraction of the duration behind us
    rest = _path(prim, (min(0.95, done), 1.0), push)
    rest[:, 1:] += np.array(cell.state().tcp_pose[:3]) - rest[0, 1:]
    cell.sim.guide(rest, max_force=15.0)
    cell.wait_robot(0.5)
    mark("pushed along the rest")
    states, telem = cell.recorded(marks)
    cell.mode(Mode.IDLE)
    cell.wait_mode(Mode.IDLE)
    tr = track(telem, t0=t_start)
    guided = tr.t >= 0
    ph = tr.phase[guided]
    ph = ph[ph > 0]
    rises = np.diff(ph)
    max_rise = float(rises.max()) if rises.size else 0.0
    min_alpha = float(tr.alpha[guided].min()) if guided.any() else 0.0
    advance = [(phases[i][0], phases[i - 1][2] - phases[i][2]) for i in range(1, len(phases))]
    lab.say("5.5 phase advance per stage: " + ", ".join(f"{a}: {d:.3f}" for a, d in advance)
            + f"; largest phase increase {max_rise:.2e}, min alpha_s {min_alpha:.3f}")
    rows = [[label, t, p] for label, t, p in phases]
    tab = table(rows, ["stage", "robot time [s]", "phase s"])
    f = np.linalg.norm(np.array([s.wrench_tcp[:3] for s in states]), axis=1)
    ts = np.array([s.robot_time for s in states]) - t_start
    away_mask = (ts > phases[1][1]) & (ts <= phases[2][1])
    along_mask = (ts > phases[0][1]) & (ts <= phases[1][1])
    f_away = float(f[away_mask].max()) if away_mask.any() else 0.0
    f_along = float(np.mean(f[along_mask])) if along_mask.any() else 0.0
    f_other = float(f[~away_mask].max()) if (~away_mask).any() else 0.0
    adv_along = advance[0][1]  # "pushed along the path"
    adv_away = advance[1][1] + advance[2][1]  # "pushed away and held" + "let go"
    adv_rest = advance[3][1]
    cks = checks(max_rise, min_alpha, adv_along, adv_away)
    ok = all(c.held for c in cks)
    saturated = max_rise <= 1e-6 and min_alpha >= -1e-9
    text = [
        f"Pushing along the path advanced the phase by {adv_along:.3f} "
        f"(mean TCP force {f_along:.1f} N, the 'normal guidance force' of Fig. 5.18); pushing "
        f"away and holding advanced it by {adv_away:.3f}, with a peak force of {f_away:.1f} N "
        f"({'the highest' if f_away >= f_other else 'not the highest'} of the run's force; the "
        "thesis: this moment 'can be seen as the highest peaks of force', Fig. 5.18); "
        f"after letting go, pushing along again advanced it by {adv_rest:.3f}.",
        f"The phase {'never' if max_rise <= 1e-6 else 'DID'} increase (largest step "
        f"{max_rise:.2e}) and alpha_s stayed {'>= 0' if min_alpha >= -1e-9 else 'NEGATIVE'} "
        f"(min {min_alpha:.3f}): "
        + (f"as the thesis says of alpha_s in robot guidance, \"{THESIS_SATURATION}\"."
           if saturated else f"unlike the thesis (\"{THESIS_SATURATION}\"), it reversed."),
        "The thesis reports this experiment only as figures (no table); the comparison is "
        "qualitative.",
    ]
    figures = [_figure(lab, tr, ts, f, states, phases)]
    return Result("5.5", "Robot-guidance mode", f"phase max rise {max_rise:.1e}, min alpha_s "
                  f"{min_alpha:.3f}; advance along {adv_along:.2f} vs away {adv_away:.2f}",
                  "alpha_s saturates at 0, no reversal (Figs. 5.18-5.19)",
                  "matches" if ok else "misses", ok=ok,
                  tables=[tab], checks=cks, text=text, figures=figures,
                  data={"max_phase_rise": max_rise, "min_alpha": min_alpha,
                        "advance_along": adv_along, "advance_away": adv_away,
                        "advance_rest": adv_rest, "peak_force_away": f_away})


def _figure(lab, tr, ts, f, states, phases) -> str:
    plt = pyplot()
    pos = np.array([s.tcp_pose[:3] for s in states])
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(ts, f, lw=0.8)
    ax[0].set_ylabel("|F| TCP [N]")
    ax[0].set_title("5.5 robot guidance: TCP force (cf. Fig. 5.18), position (cf. Fig. 5.19)")
    for j, c in enumerate("xyz"):
        ax[1].plot(ts, pos[:, j], lw=0.9, label=f"robot {c}")
        ax[1].plot(tr.t, tr.y[:, j], lw=0.8, ls="--", label=f"DMP {c}")
    ax[1].legend(fontsize=7, ncol=3)
    ax[1].set_ylabel("TCP [m]")
    ax[2].plot(tr.t, tr.phase, label="phase s")
    ax[2].plot(tr.t, tr.alpha, label="alpha_s")
    ax[2].legend(fontsize=8)
    ax[2].set_xlabel("robot time [s]")
    for a in ax:
        for _, t, _ in phases:
            a.axvline(t, color="0.7", lw=0.5)
    ax[0].set_xlim(0, ts.max() if ts.size else 1)
    name = "e55_robot_guidance.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name

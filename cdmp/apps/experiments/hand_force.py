"""5.2 Hand-guidance mode, low-force interaction (Table 5.3, Figures 5.6-5.7).

The scripted hand moves the arm in HAND_GUIDANCE (Table 5.2 impedance) along several paths from
home while the supervisor records each demonstration; the figure is the mean TCP force the hand
needed per demonstration (the supervisor's recording: the measured TCP wrench).
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import THESIS, Lab, Result, versus
from cdmp.apps.report import pyplot, table
from cdmp.protocol import Mode

__all__ = ["run", "PATHS"]

PATHS: list[tuple[str, list, list]] = [
    # (label, cumulative offsets [m], durations [s]) from home; clear of the device at -y
    ("up and left", [(-0.05, 0.10, 0.10)], [2.5]),
    ("up, then back", [(0.0, 0.0, 0.12), (-0.12, 0.0, 0.0)], [1.5, 1.5]),
    ("left sweep, then back right", [(0.0, 0.15, 0.05), (0.0, -0.08, 0.05)], [2.0, 2.0]),
    ("short and fast", [(-0.08, 0.06, 0.08)], [1.0]),
    ("long and slow", [(-0.10, 0.10, 0.15), (-0.05, 0.10, 0.0)], [3.0, 3.0]),
]


def run(lab: Lab) -> Result:
    cell = lab.cell
    reach = lab.ensure_reach()
    rows = [("reach (demo's reach-object-vicinity)", reach["demo"], reach["states"])]
    paths = PATHS[:1] if lab.quick else PATHS
    for i, (label, offsets, durations) in enumerate(paths):
        lab.reset()
        cell.mode(Mode.HAND_GUIDANCE)
        marks = cell.mark()
        demo = cell.teach(f"exp-hand-{i + 2}", cell.path_from_here(offsets, durations),
                        label=label, hold=0.4)
        states, _ = cell.recorded(marks)
        rows.append((label, demo, states))
        lab.say(f"5.2 demonstration {len(rows)} ({label}): {demo['duration']:.2f} s, mean "
                f"TCP force {demo['mean_tcp_force']:.2f} N")
    cell.mode(Mode.IDLE)
    ref = THESIS["5.3"]
    cells = []
    for i, (label, demo, _) in enumerate(rows):
        th = ref[i] if i < len(ref) else ("", "")
        cells.append([i + 1, label, demo["mean_tcp_force"], demo["max_tcp_force"],
                      demo["duration"], th[0], th[1]])
    forces = np.array([d["mean_tcp_force"] for _, d, _ in rows])
    mean = float(forces.mean())
    cells.append(["mean", "", mean, "", float(np.mean([d["duration"] for _, d, _ in rows])),
                  THESIS["5.3_mean"], float(np.mean([r[1] for r in ref]))])
    tab = table(cells, ["#", "path (ours)", "mean TCP force [N]", "max [N]", "duration [s]",
                        "thesis mean force [N]", "thesis duration [s]"])
    verdict, sentence = versus(
        "Mean TCP force over the demonstrations", mean, THESIS["5.3_mean"], "N",
        why_better="the scripted hand pushes only at the TCP, along smooth paths, and the "
        "simulated joints have no friction beyond MuJoCo's damping; an operator hesitates, "
        "corrects and met a singularity (the thesis's demonstration 7: 10.2 N)",
        why_worse="the scripted hand's spring pulls the TCP along a timed path regardless of "
        "the arm's inertia, so fast segments need more force than a person would use")
    shortest = min((d for _, d, _ in rows), key=lambda d: d["duration"])
    spread = (f"Per demonstration the force ranged {forces.min():.2f}-{forces.max():.2f} N "
              f"(thesis 2.13-10.23 N); the shortest path ({shortest['duration']:.2f} s) needed "
              f"{shortest['mean_tcp_force']:.2f} N.")
    fig = _figure(lab, rows[0][2])
    return Result("5.2", "Hand-guidance mode: low-force interaction", f"{mean:.2f} N mean",
                  f"{THESIS['5.3_mean']:.2f} N mean (Table 5.3)", verdict, ok=len(rows) > 1,
                  tables=[tab], text=[sentence, spread], figures=fig,
                  data={"mean_force": mean, "forces": forces.tolist()})


def _figure(lab: Lab, states) -> list[str]:
    if not states:
        return []
    plt = pyplot()
    t = np.array([s.robot_time for s in states])
    t -= t[0]
    q = np.degrees(np.array([s.q for s in states]))
    f = np.linalg.norm(np.array([s.wrench_tcp[:3] for s in states]), axis=1)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for j in range(7):
        ax[0].plot(t, q[:, j], lw=0.8, label=f"A{j + 1}")
    ax[0].set_ylabel("joint [deg]")
    ax[0].legend(fontsize=7, ncol=7)
    ax[0].set_title("5.2: joints in hand guidance (cf. Fig. 5.6) and TCP force (cf. Fig. 5.7)")
    ax[1].plot(t, f, lw=0.8)
    ax[1].set_ylabel("|F| TCP [N]")
    ax[1].set_xlabel("robot time [s]")
    name = "e52_hand_guidance.png"
    fig.savefig(lab.figure(name), dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [name]

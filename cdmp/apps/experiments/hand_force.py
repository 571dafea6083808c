"""5.2 Hand-guidance mode, low-force interaction (Table 5.3, Figures 5.6-5.7).

The scripted hand moves the arm in HAND_GUIDANCE (Table 5.2 impedance) along several paths from
home while the supervisor records each demonstration; the figure is the mean TCP force the hand
needed per demonstration (the supervisor's recording: the measured TCP wrench).
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.experiments.common import THESIS, Check, Lab, Result
from cdmp.apps.report import pyplot, table
from cdmp.protocol import Mode

__all__ = ["run", "checks", "PATHS", "END_MM", "VERDICT"]

PATHS: list[tuple[str, list, list]] = [
    # (label, cumulative offsets [m], durations [s]) from home; clear of the device at -y
    ("up and left", [(-0.05, 0.10, 0.10)], [2.5]),
    ("up, then back", [(0.0, 0.0, 0.12), (-0.12, 0.0, 0.0)], [1.5, 1.5]),
    ("left sweep, then back right", [(0.0, 0.15, 0.05), (0.0, -0.08, 0.05)], [2.0, 2.0]),
    ("short and fast", [(-0.08, 0.06, 0.08)], [1.0]),
    ("long and slow", [(-0.10, 0.10, 0.15), (-0.05, 0.10, 0.0)], [3.0, 3.0]),
]


VERDICT = "not comparable"
"""5.2's verdict against the thesis: the force follows the hand's speed, ours chosen by us and
the thesis's operator's not stated."""

END_MM = 20.0
"""A demonstration followed the hand when its TCP ended within this of the hand's last
waypoint [mm] (the hand holds there 0.4 s)."""


def checks(demos: list[dict]) -> list[Check]:
    """"Behaviour held" of 5.2 from measured demonstrations (each: ``label``,
    ``mean_tcp_force`` [N], ``end_error_mm``): every demonstration's TCP followed the hand to
    its last waypoint (within :data:`END_MM`), and none needed more mean force than the
    thesis's hardest demonstration (Table 5.3's largest mean, 10.23 N)."""
    out = [Check(f"demonstration {i + 1} ({d['label']}): TCP end from the hand's last waypoint",
                 d["end_error_mm"], END_MM, "mm") for i, d in enumerate(demos)]
    # np.max keeps a NaN wherever it is (Python's max drops one that is not first)
    out.append(Check("largest mean TCP force of one demonstration",
                     float(np.max([d["mean_tcp_force"] for d in demos])),
                     max(f for f, _ in THESIS["5.3"]), "N"))
    return out


def _measured(label: str, demo: dict, states, way: np.ndarray) -> dict:
    """One demonstration's figures: its forces, duration, the hand path's length and speed
    and how far from the hand's last waypoint the TCP ended."""
    way = np.asarray(way, float)
    length = float(np.linalg.norm(np.diff(way[:, 1:4], axis=0), axis=1).sum())
    end = np.asarray(states[-1].tcp_pose[:3], float) if states else np.full(3, np.nan)
    return {"label": label, "mean_tcp_force": float(demo["mean_tcp_force"]),
            "max_tcp_force": float(demo["max_tcp_force"]), "duration": float(demo["duration"]),
            "length_m": length, "hand_speed": length / max(float(way[-1, 0] - way[0, 0]), 1e-9),
            "end_error_mm": float(np.linalg.norm(end - way[-1, 1:4]) * 1e3)}


def run(lab: Lab) -> Result:
    cell = lab.cell
    reach = lab.ensure_reach()
    demos = [_measured("reach (demo's reach-object-vicinity)", reach["demo"], reach["states"],
                       reach["waypoints"])]
    paths = PATHS[:1] if lab.quick else PATHS
    for i, (label, offsets, durations) in enumerate(paths):
        lab.reset()
        cell.mode(Mode.HAND_GUIDANCE)
        marks = cell.mark()
        way = cell.path_from_here(offsets, durations)
        demo = cell.teach(f"exp-hand-{i + 2}", way, label=label, hold=0.4)
        states, _ = cell.recorded(marks)
        demos.append(_measured(label, demo, states, way))
        lab.say(f"5.2 demonstration {len(demos)} ({label}): {demo['duration']:.2f} s, mean "
                f"TCP force {demo['mean_tcp_force']:.2f} N, TCP ended "
                f"{demos[-1]['end_error_mm']:.1f} mm from the hand's last waypoint")
    cell.mode(Mode.IDLE)
    tab = table([[i + 1, d["label"], d["length_m"] * 1e3, d["hand_speed"] * 1e3,
                  d["mean_tcp_force"], d["max_tcp_force"], d["duration"], d["end_error_mm"]]
                 for i, d in enumerate(demos)],
                ["#", "path (ours)", "hand path [mm]", "hand speed [mm/s]", "mean TCP force [N]",
                 "max [N]", "duration [s]", "TCP end error [mm]"])
    # the thesis's ten demonstrations are other motions by a person: compared as a set
    forces = np.array([d["mean_tcp_force"] for d in demos])
    dur = np.array([d["duration"] for d in demos])
    th_f = np.array([f for f, _ in THESIS["5.3"]])
    th_d = np.array([d for _, d in THESIS["5.3"]])
    summary = table([["ours (scripted hand)", len(forces), float(forces.mean()),
                      f"{forces.min():.2f}-{forces.max():.2f}", float(dur.mean())],
                     ["thesis (Table 5.3, an operator)", len(th_f), THESIS["5.3_mean"],
                      f"{th_f.min():.2f}-{th_f.max():.2f}", float(th_d.mean())]],
                    ["demonstrations", "n", "mean of the mean TCP forces [N]", "range [N]",
                     "mean duration [s]"])
    mean = float(forces.mean())
    text = [f"Mean TCP force over the demonstrations: {mean:.4g} N here vs "
            f"{THESIS['5.3_mean']:.4g} N in the thesis ({mean / THESIS['5.3_mean']:.2f}x).",
            f"Verdict: {VERDICT}. The mean force needed follows the hand's speed, which we chose "
            "(the full form measures the correlation over its demonstrations), and the "
            "thesis's operator moved at speeds it does not state (Table 5.3 gives durations, "
            "not path lengths), so the two cannot be put at a matched speed. The thesis's "
            "demonstrations are other motions than ours, compared as a set (the second "
            "table), not row by row."]
    if len(demos) > 2:
        r = float(np.corrcoef([d["hand_speed"] for d in demos], forces)[0, 1])
        text.append(f"Across our demonstrations the mean force's correlation with the hand's "
                    f"mean speed was r = {r:.2f}.")
    cks = checks(demos)
    fig = _figure(lab, reach["states"])
    return Result("5.2", "Hand-guidance mode: low-force interaction", f"{mean:.2f} N mean",
                  f"{THESIS['5.3_mean']:.2f} N mean (Table 5.3)", VERDICT,
                  ok=all(c.held for c in cks), tables=[tab, summary], checks=cks, text=text,
                  figures=fig, data={"mean_force": mean, "forces": forces.tolist(),
                                     "end_error_mm": [d["end_error_mm"] for d in demos]})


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

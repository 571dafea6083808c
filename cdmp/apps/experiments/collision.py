"""5.7 Enhanced canonical system: stop and retreat on a collision (Tables 5.9-5.10, Figures
5.22-5.35).

A box (the operator's stopping hand) appears in the reach primitive's path while it runs,
10 cm ahead of the TCP once it is 30 % along; the primitive runs in AUTONOMOUS with each
retreat policy in turn: ``phase`` (the thesis's latched negative decay rate, the DMP
runs backwards in phase) and ``retrace`` (back along the executed setpoints). Figures: the
maximum DMP-vs-robot errors from the contact on (TCP position [mm], quaternion, joints [deg]),
the contact duration and peak contact force, and how far the retreat brought the TCP back:
along the path it came (the largest distance of the retreat's TCP positions from the forward
path's polyline [m]), the share of that path it backed out of, and its clearance from the box
when holding [m].
"""

from __future__ import annotations

import numpy as np

from cdmp.apps.demo import PathObstacle
from cdmp.apps.experiments.common import REACH, THESIS, Check, Lab, Result, track, versus
from cdmp.apps.report import pyplot, table
from cdmp.protocol import Space

__all__ = ["run", "checks", "POLICIES", "CONTACT_N", "RETREAT_MM", "CLEARANCE_MM",
           "retreat_along_path"]

POLICIES = ("phase", "retrace")
CONTACT_N = 5.0  # |F| TCP above this counts as contact [N]
BOX = [0.04, 0.04, 0.04]  # half sizes [m]


CLEARANCE = 0.01  # the box appears at least this far from every link of the arm [m]
LEAD = 0.10  # ... and this far ahead of the TCP along the path [m]
WINDOW = (0.3, 0.8)  # the part of the path, by arc length, where the hand may appear


def _to_polyline(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``points`` (N x 3) [m], the distance to the polyline ``line`` (M x 3) [m]
    and the arc length [m] from the line's start to the nearest point on it."""
    a, b = line[:-1], line[1:]
    ab = b - a
    length = np.einsum("ij,ij->i", ab, ab)
    arc0 = np.concatenate([[0.0], np.cumsum(np.sqrt(length))])[:-1]
    dist = np.empty(len(points))
    arc = np.empty(len(points))
    for i, p in enumerate(points):
        u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(length, 1e-18), 0.0, 1.0)
        d = np.linalg.norm(a + u[:, None] * ab - p, axis=1)
        k = int(np.argmin(d))
        dist[i], arc[i] = d[k], arc0[k] + u[k] * np.sqrt(length[k])
    return dist, arc


def retreat_along_path(tcp: np.ndarray, i_contact: int) -> dict:
    """How the TCP positions ``tcp`` (N x 3, world [m], one per robot cycle) of a run backed
    out after a contact at sample ``i_contact``. The forward path is the polyline of the
    TCP's own positions up to the contact; each later position has a distance from it and a
    progress along it (the arc length to its nearest point on it). The retreat starts at the
    last position of the largest progress (after what the arm pressed on) and runs to the end.

    Returns ``path_deviation`` (the largest distance of a retreat position from the forward
    path [m]), ``forward_length`` (the path's arc length [m]), ``retreated`` (the progress
    given back, from the retreat's start to its end [m]) and ``retreat_fraction``
    (``retreated`` / ``forward_length``)."""
    tcp = np.asarray(tcp, dtype=float)
    forward = tcp[:i_contact + 1]
    line = np.vstack([forward[::5], forward[-1:]])  # 5 ms apart: far below the curvature
    after = tcp[i_contact:][::5]
    dist, arc = _to_polyline(after, line)
    k = len(arc) - 1 - int(np.argmax(arc[::-1] >= arc.max() - 1e-6))
    total = float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1)))
    retreated = float(arc[k] - arc[-1])
    return {"path_deviation": float(dist[k:].max()), "forward_length": total,
            "retreated": retreated, "retreat_fraction": retreated / max(total, 1e-9)}


class _Hand(PathObstacle):
    """The operator's stopping hand of thesis 5.7: a box that appears in the path while the
    reach runs, ``LEAD`` ahead of the TCP once it is ``WINDOW[0]`` along, at least
    ``CLEARANCE`` from every link (:class:`cdmp.apps.demo.PathObstacle`). Placed when a poll
    sees the TCP there, not cued: the path is the plan, which the arm tracks 6-7 cm off, and a
    cue on the plan's points fired at 57 % of it (the phase retreat then backed 6.2 mm)."""

    def __init__(self, lab: Lab, path: np.ndarray) -> None:
        super().__init__(lab.cell, path, name="hand", size=BOX, window=WINDOW, lead=LEAD,
                         clearance=CLEARANCE, cue=False)


def _one(lab: Lab, policy: str, path: np.ndarray) -> dict:
    cell = lab.cell
    lab.reset()
    start = np.array(cell.state().tcp_pose[:3])
    hand = _Hand(lab, path)
    res = cell.run_primitive(REACH, space=Space.TASK, retreat=policy, threshold=0.002, timeout=40.0,
                             during=hand)
    if hand.where is None:
        raise RuntimeError("the box found no place in the path clear of the arm: "
                           + "; ".join(hand.refused or ["the TCP never got into the window"]))
    where = hand.where
    states, events = res.states, res.events
    f = np.linalg.norm(np.array([s.wrench_tcp[:3] for s in states]), axis=1)
    t = np.array([s.robot_time for s in states])
    contact = f > CONTACT_N
    collided = any(e.kind == "collision" for e in events)
    out = {"policy": policy, "collided": collided, "mode": res.mode.value,
           "box": where.tolist(), "box_at": hand.at,
           "peak_force": float(f.max()) if f.size else 0.0,
           # the impact is a spike of a few cycles; the 10 ms mean says what was pressed
           "peak_force_10ms": float(np.convolve(f, np.ones(10) / 10.0, mode="same").max())
           if f.size >= 10 else 0.0,
           "contact_s": float(np.sum(np.diff(t)[contact[1:]])) if t.size > 1 else 0.0,
           "states": states, "events": events}
    tr = track(res.telemetry)
    out["track"] = tr
    if contact.any():
        t_contact = t[int(np.argmax(contact))]
        i_c = int(np.argmax(contact))
        win = tr.t + tr.t0 >= t_contact - 0.05
        d_pos = np.abs(tr.y[win, :3] - tr.pos[win]) * 1e3
        d_quat = np.abs(tr.y[win, 3:7] - tr.quat[win])
        d_q = np.degrees(np.abs(tr.q_des[win] - tr.q[win]))
        out.update(max_cart=np.concatenate([d_pos.max(axis=0), d_quat.max(axis=0)]),
                   max_joint=d_q.max(axis=0), t_contact=float(t_contact - t[0]))
        before = tr.mask() & (tr.t + tr.t0 < t_contact)  # forward: how far the arm lagged
        out["forward_lag"] = float(np.linalg.norm(tr.y[before, :3] - tr.pos[before], axis=1).max(
            initial=0.0))
        p = np.array([st.tcp_pose[:3] for st in states[i_c:]])
        d = np.linalg.norm(p - start, axis=1)
        out["to_start_at_contact"] = float(d[0])
        out["to_start_farthest"] = float(d.max())  # pressed on after the first touch
        out["to_start_at_end"] = float(d[-1])
        out["force_end"] = float(f[-50:].max())
        out.update(retreat_along_path(np.array([st.tcp_pose[:3] for st in states]), i_c))
    out["box_clearance"], out["box_nearest"] = cell.sim.obstacle_clearance(hand.name)
    cell.stop()
    return out


RETREAT_MM = 10.0
"""A retreat must give back at least this much of the path it came [mm]."""
CLEARANCE_MM = 5.0
"""Holding after the retreat, the arm must be at least this clear of the box [mm] (issue 13's
target)."""


def checks(results: dict[str, dict]) -> list[Check]:
    """"Behaviour held" of 5.7 from each policy's measured run: the collision was detected;
    the TCP backed out along the path it came (:func:`retreat_along_path`: at least
    :data:`RETREAT_MM` of it given back, no farther off it than twice the arm's lag behind
    its DMP on the way in; the distance from the start is no measure, the reach curls back
    near its end); it holds with under :data:`CONTACT_N` on the TCP, at least
    :data:`CLEARANCE_MM` clear of the box."""
    out = []
    for p, r in results.items():
        out += [Check(f"{p}: collision events", float(r["collided"]), 0.5, above=True),
                Check(f"{p}: path given back by the retreat", r.get("retreated", np.nan) * 1e3,
                      RETREAT_MM, "mm", above=True),
                Check(f"{p}: retreat's largest distance from the forward path, share of twice "
                      "the forward lag", r.get("path_deviation", np.nan)
                      / max(2.0 * r.get("forward_lag", np.nan), 1e-9), 1.0),
                Check(f"{p}: |F| TCP when holding", r.get("force_end", np.nan), CONTACT_N, "N"),
                Check(f"{p}: clearance from the box when holding", r["box_clearance"] * 1e3,
                      CLEARANCE_MM, "mm", above=True)]
    return out


def run(lab: Lab) -> Result:
    lab.ensure_reach()
    prim = lab.primitive().select("position")
    path = prim.rollout().y[:, :3]
    results = {}
    for policy in POLICIES:
        r = _one(lab, policy, path)
        results[policy] = r
        lab.say(f"5.7 retreat {policy!r}: collision {'detected' if r['collided'] else 'MISSED'}"
                f", peak force {r['peak_force']:.1f} N ({r['peak_force_10ms']:.1f} N over 10 ms)"
                f", contact {r['contact_s']:.3f} s, TCP "
                f"{r.get('to_start_at_contact', 0):.3f} m from start at contact, "
                f"{r.get('to_start_farthest', 0):.3f} m farthest, "
                f"{r.get('to_start_at_end', 0):.3f} m when holding (box at "
                f"{np.round(r['box'], 3).tolist()}, appeared with the TCP "
                f"{r['box_at']:.0%} along)")
    lab.reset()
    names = ["X [mm]", "Y [mm]", "Z [mm]", "qw", "qx", "qy", "qz"]
    rows = [[n] + [f"{results[p].get('max_cart', [np.nan] * 7)[i]:.4g}" for p in POLICIES]
            + [f"{THESIS['5.9'][i]:.4g}"] for i, n in enumerate(names)]
    tab_c = table(rows, ["coordinate"] + [f"max error ({p})" for p in POLICIES]
                  + ["Table 5.9 (thesis)"])
    rows = [[f"A{j + 1}"] + [results[p].get("max_joint", [np.nan] * 7)[j] for p in POLICIES]
            + [THESIS["5.10"][j]] for j in range(7)]
    tab_j = table(rows, ["joint [deg]"] + [f"max error ({p})" for p in POLICIES]
                  + ["Table 5.10 (thesis)"])
    rows = [[p, "yes" if r["collided"] else "NO", r["peak_force"], r["peak_force_10ms"],
             r["contact_s"], r.get("to_start_at_contact", np.nan),
             r.get("to_start_farthest", np.nan), r.get("to_start_at_end", np.nan),
             r.get("force_end", np.nan), r["mode"]] for p, r in results.items()]
    rows.append(["thesis", "yes", "", "", THESIS["5.7_contact_s"], "", "", "", "", ""])
    tab_s = table(rows, ["retreat", "collision detected", "peak |F| [N]",
                         "peak 10 ms mean [N]", "contact [s]", "TCP-start at contact [m]",
                         "farthest [m]", "holding [m]", "|F| holding [N]", "final mode"])
    ph = results["phase"]
    text = []
    verdict, s = versus("Contact duration (phase retreat)", ph["contact_s"],
                        THESIS["5.7_contact_s"], "s")
    text.append(s)
    if "max_cart" in ph:
        ours = float(np.max(ph["max_cart"][:3]))
        _, s = versus("Largest TCP position error during the collision (phase retreat)", ours,
                      max(THESIS["5.9"][:3]), "mm")
        text.append(s)
    for p, r in results.items():
        if "to_start_at_end" in r:
            back = r["to_start_farthest"] - r["to_start_at_end"]
            text.append(f"Retreat {p!r}: from its farthest point the TCP came {back * 1e3:.0f} mm "
                        f"back towards the start and held {r['to_start_at_end'] * 1e3:.0f} mm "
                        "from it with "
                        f"{r['force_end']:.1f} N on the TCP, "
                        f"{r['box_clearance'] * 1e3:.1f} mm clear of the box; it backed "
                        f"{r['retreated'] * 1e3:.0f} mm ({r['retreat_fraction']:.0%}) out of "
                        f"the {r['forward_length'] * 1e3:.0f} mm path it came, at most "
                        f"{r['path_deviation'] * 1e3:.1f} mm off it (the thesis reports the "
                        "retreat qualitatively).")
    figures = [_figure(lab, results)]
    cks = checks(results)
    ok = all(c.held for c in cks)
    return Result("5.7", "Collision stop and retreat",
                  f"contact {ph['contact_s']:.2f} s, peak {ph['peak_force_10ms']:.0f} N "
                  f"(10 ms) (phase); {results['retrace']['contact_s']:.2f} s, "
                  f"{results['retrace']['peak_force_10ms']:.0f} N (retrace)",
                  f"contact ~{THESIS['5.7_contact_s']} s; max X/Z error "
                  f"{THESIS['5.9'][0]:.1f}/{THESIS['5.9'][2]:.1f} mm",
                  verdict, ok=ok, tables=[tab_c, tab_j, tab_s], checks=cks, text=text,
                  figures=figures,
                  data={p: {k: v for k, v in r.items() if k not in ("states", "events", "track")}
                        for p, r in results.items()})


def _figure(lab, results) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(4, len(results), figsize=(11, 9), sharex="col")
    for col, (p, r) in enumerate(results.items()):
        tr = r["track"]
        for j, c in enumerate("xyz"):
            ax = axes[j, col]
            ax.plot(tr.t, tr.y[:, j], color="r", lw=1.0, label="DMP")
            ax.plot(tr.t, tr.pos[:, j], color="b", lw=0.8, label="robot")
            if "t_contact" in r:
                ax.axvline(r["t_contact"], color="k", lw=0.6, ls=":")
            ax.set_ylabel(f"{c} [m]")
        axes[3, col].plot(tr.t, tr.force, lw=0.8, label="|F| TCP [N]")
        axes[3, col].plot(tr.t, 10 * tr.phase, lw=0.8, label="10 x phase")
        axes[3, col].legend(fontsize=7)
        axes[3, col].set_xlabel("robot time [s]")
        axes[0, col].set_title(f"5.7 retreat {p!r} (cf. Figs. 5.22-5.24)", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    name = "e57_collision.png"
    fig.savefig(lab.figure(name), dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name

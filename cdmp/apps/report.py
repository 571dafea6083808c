"""Reports: a summary table and a markdown page with PNG figures (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_demo_report", "table", "pyplot"]


def table(rows: list[list[Any]], header: list[str]) -> str:
    """A markdown table (also readable as plain text)."""
    cells = [[str(c) for c in header]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(cells[0], widths, strict=True)) + " |",
             "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    for r in cells[1:]:
        lines.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))
                     + " |")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}"
    return str(v)


def pyplot():
    """matplotlib.pyplot on the headless Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _segments(states, events) -> list[tuple[float, str]]:
    """(wall stamp, label) of each step start, to colour the TCP path by primitive."""
    return [(e.stamp, e.message.split(":")[1].strip() if ":" in e.message else e.message)
            for e in events if e.kind == "step_start"]


def _run_figures(out: Path, tag: str, run: dict) -> list[str]:
    plt = pyplot()
    states, telem, events = run["states"], run["telemetry"], run["events"]
    if not states:
        return []
    files = []
    t = np.array([s.robot_time for s in states])
    t = t - t[0]
    stamp = np.array([s.stamp for s in states])
    pos = np.array([s.tcp_pose[:3] for s in states])
    force = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in states])
    q = np.array([s.q for s in states])
    q_cmd = np.array([s.q_cmd for s in states])
    seg = _segments(states, events)

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    bounds = [s for s, _ in seg] + [np.inf]
    colors = plt.cm.tab10.colors
    for i, (start, label) in enumerate(seg):
        m = (stamp >= start) & (stamp < bounds[i + 1])
        if m.sum() > 1:
            ax.plot(*pos[m].T, color=colors[i % 10], label=label[:40])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"TCP path by step ({tag})")
    ax.legend(fontsize=7, loc="upper left")
    name = f"{tag}_tcp_path.png"
    fig.savefig(out / name, dpi=110, bbox_inches="tight")
    plt.close(fig)
    files.append(name)

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(t, force, lw=0.8)
    axes[0].set_ylabel("|F| TCP [N]")
    axes[0].set_title(f"{tag}: contact force, joints, DMP phase")
    for j in range(7):
        axes[1].plot(t, q[:, j], lw=0.8, color=colors[j])
        axes[1].plot(t, q_cmd[:, j], lw=0.6, ls="--", color=colors[j])
    axes[1].set_ylabel("q (solid), q_cmd (dashed) [rad]")
    if telem:
        tt = np.array([m.robot_time for m in telem]) - states[0].robot_time
        axes[2].plot(tt, [m.phase for m in telem], label="phase s")
        axes[2].plot(tt, [m.alpha for m in telem], label="alpha_s factor")
        axes[2].legend(fontsize=8)
    axes[2].set_ylabel("canonical system")
    axes[2].set_xlabel("robot time [s]")
    name = f"{tag}_signals.png"
    fig.savefig(out / name, dpi=110, bbox_inches="tight")
    plt.close(fig)
    files.append(name)
    return files


def write_demo_report(out: Path, *, reports: dict, runs: dict, renders: list,
                      wall: float) -> str:
    """Write ``report.md`` and figures into ``out``; return the summary table (text).
    ``renders``: picture files in ``out``, each a name or a ``(name, caption)`` pair."""
    teach_rows = []
    for name, r in reports.items():
        d, lrn = r["demo"], r["learned"]
        teach_rows.append([name, d["duration"], d["mean_tcp_force"], d["max_tcp_force"],
                           lrn["learn_ms"], max(lrn["rmse"])])
    teach = table(teach_rows, ["primitive", "demo [s]", "mean hand force [N]",
                               "max [N]", "learn [ms]", "max RMSE"])
    run_rows = []
    for tag, run in runs.items():
        steps = "; ".join(f"{d:.2f} s" for _, d in run["steps"] if d is not None)
        extra = ""
        if run.get("collision") and "peak_contact_force" in run:  # (of 1 ms states)
            extra = (f"peak {run['peak_contact_force']:.1f} N "
                     f"({run['peak_contact_force_10ms']:.1f} N over 10 ms), contact "
                     f"{run['contact_duration']:.3f} s")
        run_rows.append([tag, "yes" if run["ok"] else "NO", run["duration"], steps,
                         "yes" if run["burndy"].get("disconnected") else "no", extra])
    runs_t = table(run_rows, ["run", "success", "robot time [s]", "primitive durations",
                              "connector out", "collision"])
    figures = []
    for tag, run in runs.items():
        figures += _run_figures(out, tag, run)
    lines = [
        "# compliant-dmp demo report",
        "",
        "The thesis's validation task (5.8, unscrewing a burndy connector) in simulation: three",
        "primitives taught by a scripted hand in hand-guidance mode, learned, and run in",
        "autonomous mode with the reach goal moved to the connector; then the same task with an",
        "obstacle in the reach path (collision, retreat, hold; the operator removes it and",
        "resumes).",
        "",
        "## Teaching (thesis Table 5.3: mean TCP force 2-10 N)",
        "",
        teach,
        "",
        "## Task runs (thesis Table 5.12 durations: 12.40, 8.31, 21.27 s on the real robot)",
        "",
        runs_t,
        "",
        f"Wall time of the whole demo: {wall:.1f} s.",
        "",
    ]
    for run in ("task", "obstacle"):
        lines += [f"## Events of the {run} run", ""]
        for e in runs.get(run, {}).get("events", []):
            if e.kind in ("collision", "mode_change", "step_done", "step_start", "task_done",
                          "runner_collided", "runner_stopped", "runner_retreating",
                          "contact_release", "contact_yield", "step_failed", "fault"):
                lines.append(f"- `{e.source}` {e.kind}: {e.message}")
        lines.append("")
    lines += ["## Figures", ""]
    for f in figures + renders:
        name, caption = f if isinstance(f, tuple) else (f, f)
        lines += [f"![{caption}]({name})", ""]
        if caption != name:
            lines += [f"*{caption}.*", ""]
    (out / "report.md").write_text("\n".join(lines))
    return "Teaching\n" + teach + "\n\nTask runs\n" + runs_t

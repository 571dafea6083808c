"""``cdmp bench contact``'s figures and report: the contact figures of a force log, the
summary of the cases and free runs (the JSON), and its table. No cell, no robot: pure.

Units: seconds of robot time, newtons, metres (the table shows millimetres).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["figures", "summary", "format_table", "RESULT_KEYS", "THESIS_CONTACT_S"]

THESIS_CONTACT_S = 0.9  # the thesis's contact duration in 5.7 [s]
LEFT_WINDOW_S = 0.2  # the force left: mean over this last part of the hold [s]
PEAK_WINDOW_S = 0.01  # the peak: of the moving average over this [s]
RESULT_KEYS = ("cases", "worst_contact_s", "worst_peak_10ms_n", "worst_left_n",
               "worst_clearance_m", "false_collisions", "free_runs")


def figures(time_s: np.ndarray, force: np.ndarray, dt: float, threshold: float, *,
            left_window: float = LEFT_WINDOW_S, peak_window: float = PEAK_WINDOW_S) -> dict:
    """The contact figures of a force log (one row per physics step).

    Args:
        time_s: robot time of each row [s], shape (n,), every ``dt`` apart.
        force: normal force on the obstacles [N], shape (n,).
        dt: the physics step [s].
        threshold: the force above which the arm is in contact [N].

    Returns:
        ``contact_s`` (time above ``threshold`` [s]), ``peak_n`` (largest step [N]),
        ``peak_10ms_n`` (largest ``peak_window`` moving average [N]), ``impulse_ns`` (the
        integral [N s]), ``left_n`` (mean over the last ``left_window`` [N]), ``first_s``
        (robot time of the first contact above the threshold [s], ``None`` if none).
    """
    f = np.asarray(force, dtype=float)
    if f.size == 0:
        return {"contact_s": 0.0, "peak_n": 0.0, "peak_10ms_n": 0.0, "impulse_ns": 0.0,
                "left_n": 0.0, "first_s": None}
    above = f > threshold
    width = max(1, int(round(peak_window / dt)))
    avg = np.convolve(f, np.ones(width) / width, mode="valid") if f.size >= width else f
    tail = max(1, int(round(left_window / dt)))
    return {"contact_s": float(above.sum() * dt), "peak_n": float(f.max()),
            "peak_10ms_n": float(avg.max()), "impulse_ns": float(f.sum() * dt),
            "left_n": float(f[-tail:].mean()),
            "first_s": float(time_s[int(np.argmax(above))]) if above.any() else None}


def _worst(cases: list[dict], key: str, pick=max) -> float | None:
    values = [c[key] for c in cases if c.get(key) is not None and c["placed"]]
    return float(pick(values)) if values else None


def summary(cases, free, threshold, wall, seed, runs, ideal, start_at) -> dict:
    """:func:`cdmp.apps.bench_contact.run`'s result from its ``cases`` and ``free`` runs."""
    return {
        "cases": cases,
        "worst_contact_s": _worst(cases, "contact_s"),
        "worst_peak_10ms_n": _worst(cases, "peak_10ms_n"),
        "worst_left_n": _worst(cases, "left_n"),
        "worst_clearance_m": _worst(cases, "clearance_m", min),
        "false_collisions": sum(1 for f in free if f["collided"]),
        "free_runs": len(free),
        "free_runs_done": sum(1 for f in free if f["step_done"]),
        "free_contact_s": max((f["contact_s"] for f in free), default=0.0),
        "not_placed": [c["case"] for c in cases if not c["placed"] and "error" not in c
                       and c["kind"] != "none"],
        "failed": [c["case"] for c in cases if "error" in c],
        "late_starts": [c["case"] for c in cases if c.get("start_late")],
        "late_windows": [c["case"] for c in cases if c.get("window_late")],
        "threshold_n": threshold, "thesis_contact_s": THESIS_CONTACT_S,
        "seed": seed, "runs": runs, "ideal_sensing": ideal, "wall_s": wall,
        "start_at_s": start_at,
    }


def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def format_table(r: dict) -> str:
    """The human-readable table of :func:`cdmp.apps.bench_contact.run`'s result."""
    head = (f"{'case':28} {'contact s':>9} {'thesis':>6} {'peak10ms N':>10} {'impulse Ns':>10} "
            f"{'left N':>7} {'clear mm':>8} {'nearest':>16} {'met at':>6}  end "
            f"(supervisor/generator)")
    lines = [head, "-" * len(head)]
    for c in r["cases"]:
        name = c["case"] + (f" #{c['run']}" if r["runs"] > 1 else "")
        if "error" in c:
            lines.append(f"{name:28} failed: {c['error'][:90]}")
            continue
        if not c["placed"] and c["kind"] != "none":
            lines.append(f"{name:28} not placed: {c.get('refused', '')[:90]}")
            continue
        clear = None if c["clearance_m"] is None else c["clearance_m"] * 1e3
        extra = "" if c["kind"] != "second" or len(c["placed"]) > 1 else " (1 box)"
        lines.append(
            f"{name:28} {_num(c['contact_s'], '.3f'):>9} {c['thesis_contact_s']:>6.1f} "
            f"{_num(c['peak_10ms_n'], '.1f'):>10} {_num(c['impulse_ns'], '.2f'):>10} "
            f"{_num(c['left_n'], '.2f'):>7} {_num(clear, '.1f'):>8} {c['nearest'][:16]:>16} "
            f"{_num(c['contact_at'], '.2f'):>6}  {c['mode']}/{c['generator']}{extra}")
    lines.append("-" * len(head))
    clear = r["worst_clearance_m"]
    lines.append(
        f"worst: contact {_num(r['worst_contact_s'], '.3f')} s (thesis ~{THESIS_CONTACT_S} s), "
        f"10 ms peak {_num(r['worst_peak_10ms_n'], '.1f')} N, left "
        f"{_num(r['worst_left_n'], '.2f')} N, clearance "
        f"{_num(None if clear is None else clear * 1e3, '.1f')} mm; threshold "
        f"{r['threshold_n']:g} N")
    lines.append(f"free runs: {r['false_collisions']} false collisions in {r['free_runs']} "
                 f"({r['free_runs_done']} reached the goal, longest contact "
                 f"{r['free_contact_s']:.3f} s); sensing "
                 f"{'ideal' if r['ideal_sensing'] else 'noisy (the sim sensor model)'}; "
                 f"seed {r['seed']}, {r['wall_s']:.0f} s wall")
    if r["not_placed"]:
        lines.append(f"not placed (the arm was never clear of the spot): {r['not_placed']}")
    if r.get("late_windows"):
        lines.append(f"ran past their window (not a replay): {r['late_windows']}")
    if r.get("late_starts"):
        lines.append(f"started late (not at {r['start_at_s']} s of robot time: not a "
                     f"replay): {r['late_starts']}")
    if r.get("failures"):
        lines.append(f"{len(r['failures'])} request(s) refused or unanswered, each tried again "
                     f"from home ({r.get('relaunches', 0)} cell relaunch(es)); the first: "
                     f"{r['failures'][0][:120]}")
    return "\n".join(lines)

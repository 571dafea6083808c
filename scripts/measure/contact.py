"""Contact reaction in-process, on seeded random cases: the real MuJoCo iiwa and the real
generator machine in lockstep (tests/_lib/contact_cell.py), the true force on the obstacle
from the simulator's contact log.

    .venv/bin/python scripts/measure/contact.py [--seed S] [--cases N] [--thesis] [--slow]
        [--retreat-time S] [--json FILE]

Each case: a random minimum-jerk joint reach (30-45 cm of TCP travel, 1.8-3.5 s), learned as a
primitive; a cube of random half size (1-4 cm), hard (the scene's contact) or soft (time
constant 0.05-0.3 s), placed where the TCP or a link (link3/link4/link5, the elbow and
forearm) passes at a random fraction of the path (early 0.1-0.3 or late 0.7-0.95); task or
joint space; retreat policy phase or retrace. Prints one row per case and the worst figures;
``--feedforward`` runs every case with the RUN option ``feedforward`` on; ``--thesis`` runs the
thesis's mechanism alone (RUN option ``contact = false``) on the same cases, for comparison.

``--slower F,...``: each case run again on the same path F times slower (its reach learned
with F times the duration): the TCP speed at the first touch and the 10 ms peak at each speed
(with ``--oracle``, the oracle trigger's too), and each peak over its speed: for a hard box the
first 10 ms are the arm's momentum meeting the contact (about effective mass x speed / the
contact's time constant), which no trigger can take back.

``--slow``: the late-near-goal family instead: slow reaches (8-14 s) whose TCP meets the box
at 0.97-0.995 of the path, where the reach is slower still (and the force gating slows it
further before the collision is declared), both retreat policies, task and joint space. The
last lines give the clearance at hold against the TCP's speed at first contact, per retreat
policy (the retreat's distance must not depend on how fast the arm came). ``--json FILE``
writes every case's row.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "_lib"))

from contact_cell import THRESHOLD, ContactCell, box_on_path, reach  # noqa: E402

from cdmp.robot.kinematics import Kinematics  # noqa: E402
from controller.policy import SupervisorPolicy  # noqa: E402

HIT = ("tcp", "link3", "link4", "link5")


def case(rng: np.random.Generator, kin: Kinematics, q0: np.ndarray, *,
         slow: bool = False) -> dict:
    while True:
        dq = rng.uniform(-1, 1, 7) * np.array([0.7, 0.4, 0.5, 0.5, 0.5, 0.5, 0.5])
        duration = float(rng.uniform(8.0, 14.0) if slow else rng.uniform(1.8, 3.5))
        prim, pos = reach(kin, q0, dq, duration)
        travel = float(np.linalg.norm(pos[-1] - pos[0]))
        if 0.30 <= travel <= 0.45:
            break
    early = rng.random() < 0.5
    fraction = float(rng.uniform(0.1, 0.3) if early else rng.uniform(0.7, 0.95))
    if slow:
        fraction = float(rng.uniform(0.97, 0.995))
    return {"dq": dq, "duration": duration, "prim": prim, "pos": pos, "travel": travel,
            "fraction": fraction,
            "half": float(rng.uniform(0.01, 0.04)),
            "tc": None if rng.random() < 0.5 else float(rng.uniform(0.05, 0.3)),
            "hit": "tcp" if slow or rng.random() >= 0.5 else HIT[int(rng.integers(len(HIT)))],
            "space": "task" if rng.random() < 0.5 else "joint",
            "retreat": "phase" if rng.random() < 0.5 else "retrace"}


def run(kin: Kinematics, c: dict, *, contact: bool | dict, sensing: int | None = None,
        oracle: bool = False, feedforward: bool = False,
        policy: SupervisorPolicy | None = None) -> dict | None:
    """One case; ``oracle``: the reaction fires at the first physics step that touches the
    box (read from the sim's contact log), the best any trigger could do."""
    options = {"retreat": c["retreat"], "contact": contact, "feedforward": feedforward}
    seconds = c["duration"] * 1.3 + 3.0
    if c["hit"] == "tcp":
        path = c["pos"]
    else:  # where the link passes in a free run
        free = ContactCell(kin, c["prim"], space=c["space"], options=options,
                           sensing_seed=sensing)
        path = free.run(c["duration"] * 1.1, bodies=(c["hit"],)).bodies[c["hit"]]
    cell = ContactCell(kin, c["prim"], space=c["space"], options=options,
                       sensing_seed=sensing, policy=policy)
    centre = box_on_path(path, c["fraction"], c["half"])
    cell.sim.add_obstacle("box", shape="box", size=[c["half"]] * 3, pos=centre,
                          time_constant=c["tc"])
    if cell.sim.clearance("box")[0] <= 0.005:
        return None  # the box would touch the arm at the start: not this case
    hook = None
    if oracle:
        def hook(cell, k):
            mon = cell.machine._react.monitor
            if mon is None or cell.machine.counters.get("releases"):
                if mon is not None:
                    mon.limit = 1.5 * mon.threshold
                return
            rows = cell.sim.contact_log.since(max(cell.time - 0.0015, 0.0))
            if rows.total.size and rows.total[-1] > 0.0:
                mon.limit = -1.0  # fires at this tick
    out = cell.run(seconds, obstacle="box", hook=hook)
    k = int(np.argmax(out.force > 0.0))
    speed = float(np.linalg.norm(out.tcp[k] - out.tcp[max(k - 5, 0)]) / 5e-3) if k else 0.0
    return {"contact_s": out.contact_s, "peak_10ms": out.peak_10ms, "impulse": out.impulse,
            "left": out.left, "clearance": out.clearance, "end": out.end,
            "touched": bool(out.force.max() > 0.0), "speed": speed}


def free_runs(kin: Kinematics, q0: np.ndarray, rng: np.random.Generator, a) -> int:
    """Random reaches with no obstacle: a release, a collision or a yield is a false one.
    A reach that touches something (the table, the arm itself) with exact sensing is no free
    run: it is drawn again."""
    false, fmax, i, drawn = 0, 0.0, 0, 0
    while i < a.free:
        c = case(rng, kin, q0)
        drawn += 1
        exact = ContactCell(kin, c["prim"], space=c["space"], options={"contact": False})
        touched = []
        take0 = exact.machine.on_state
        exact.machine.on_state = lambda st, now, t=take0, touched=touched: (
            touched.append(float(np.abs(st.tau_ext).max())), t(st, now))[1]
        exact.run(c["duration"] * 1.2 + 0.5)
        if max(touched) > 0.05:  # N m of true external torque: it met something
            continue
        seed = a.sensing_seed if a.sensing_seed is not None else None
        cell = ContactCell(kin, c["prim"], space=c["space"], options={
            "retreat": c["retreat"], "feedforward": a.feedforward},
                           sensing_seed=None if seed is None else seed + i)
        fest = []
        take = cell.machine.on_state

        def on_state(st, now, take=take, fest=fest):
            fest.append(float(np.linalg.norm(st.wrench_tcp[:3])))
            return take(st, now)

        cell.machine.on_state = on_state
        out = cell.run(c["duration"] * 1.2 + 0.5)
        kinds = {k for k, _, _ in out.events}
        hit = bool(kinds & {"contact_release", "runner_collided", "contact_yield"})
        false += hit
        fmax = max(fmax, max(fest))
        i += 1
        print(f"{i:2d} {c['space']:5} {c['duration']:.2f} s {c['travel'] * 100:.0f} cm: "
              f"max |F| estimate {max(fest):.2f} N, end {out.end}"
              f"{'  FALSE COLLISION' if hit else ''}", flush=True)
    print(f"false collisions: {false} of {a.free} free runs ({drawn - a.free} drawn reaches "
          f"touched something and were left out); largest |F| estimate {fmax:.2f} N")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--cases", type=int, default=24)
    ap.add_argument("--thesis", action="store_true", help="also run contact = false")
    ap.add_argument("--free", type=int, default=0, metavar="N",
                    help="instead: N free runs (no obstacle) of random reaches; count the "
                         "runs the reaction fired in (false collisions)")
    ap.add_argument("--oracle", action="store_true",
                    help="also run with the reaction fired at the first touching step")
    ap.add_argument("--sensing-seed", type=int, default=None,
                    help="the sim's sensor model with this seed (default: exact sensing)")
    ap.add_argument("--feedforward", action="store_true",
                    help="the RUN option feedforward on (the model's torque of the motion)")
    ap.add_argument("--contact", type=json.loads, default=True,
                    help="the RUN option contact as JSON (default true: the defaults)")
    ap.add_argument("--slow", action="store_true",
                    help="the late-near-goal family (8-14 s reaches, the TCP meets the box at "
                         "0.97-0.995 of the path)")
    ap.add_argument("--retreat-time", type=float, default=None, metavar="S",
                    help="the coupling's retreat_time [s] (default: the supervisor's, 2 s); "
                         "a short one shows how far the thesis's retreat gets after a slow "
                         "approach")
    ap.add_argument("--slower", type=lambda v: [float(x) for x in v.split(",")], default=[],
                    metavar="F,...", help="also run each case on its path F times slower")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the rows here")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    policy = None if a.retreat_time is None else SupervisorPolicy(retreat_time=a.retreat_time)
    kin = Kinematics.from_mjcf()
    from drivers.mujoco.sim import IiwaSim
    q0 = IiwaSim.load().q.copy()
    if a.free:
        return free_runs(kin, q0, rng, a)
    print(f"threshold {THRESHOLD:.1f} N; targets: contact < 0.3 s, 10 ms peak < "
          f"{2 * THRESHOLD:.0f} N, left < 1 N, clearance >= 5 mm")
    print(f"{'#':>2} {'space':5} {'retreat':7} {'hit':5} {'frac':>4} {'half':>4} {'tc':>5} "
          f"{'TCP m/s':>7} {'contact':>7} {'peak':>6} {'impulse':>7} {'left':>5} {'clear':>6} end"
          + ("   | thesis: contact  peak   left  clear" if a.thesis else "")
          + ("   | oracle: contact  peak" if a.oracle else ""))
    worst = {"contact_s": 0.0, "peak_10ms": 0.0, "left": 0.0, "clearance": np.inf}
    done, rows = 0, []
    while done < a.cases:
        c = case(rng, kin, q0, slow=a.slow)
        r = run(kin, c, contact=a.contact, sensing=a.sensing_seed, feedforward=a.feedforward,
                policy=policy)
        if r is None or not r["touched"]:
            continue  # the path missed the box or started in it: draw another case
        done += 1
        for k in ("contact_s", "peak_10ms", "left"):
            worst[k] = max(worst[k], r[k])
        worst["clearance"] = min(worst["clearance"], r["clearance"])
        rows.append({**{k: c[k] for k in ("space", "retreat", "hit", "fraction", "half", "tc",
                                          "duration", "travel")}, **r})
        tc = "hard" if c["tc"] is None else f"{c['tc']:.2f}"
        line = (f"{done:2d} {c['space']:5} {c['retreat']:7} {c['hit']:5} {c['fraction']:4.2f} "
                f"{c['half'] * 100:4.1f} {tc:>5} {r['speed']:7.3f} {r['contact_s']:7.3f} "
                f"{r['peak_10ms']:6.1f} "
                f"{r['impulse']:7.3f} {r['left']:5.2f} {r['clearance'] * 1e3:6.1f} {r['end']}")
        if a.thesis:
            t = run(kin, c, contact=False, sensing=a.sensing_seed, policy=policy)
            line += (f"   | {t['contact_s']:7.3f} {t['peak_10ms']:6.1f} {t['left']:5.2f} "
                     f"{t['clearance'] * 1e3:6.1f}")
        if a.oracle:
            o = run(kin, c, contact=a.contact, sensing=a.sensing_seed, oracle=True,
                    feedforward=a.feedforward, policy=policy)
            line += f"   | {o['contact_s']:7.3f} {o['peak_10ms']:6.1f}"
            worst["oracle_peak"] = max(worst.get("oracle_peak", 0.0), o["peak_10ms"])
        for f in a.slower:
            slow = dict(c, duration=c["duration"] * f)
            slow["prim"], slow["pos"] = reach(kin, q0, c["dq"], slow["duration"])
            s = run(kin, slow, contact=a.contact, sensing=a.sensing_seed, policy=policy,
                    oracle=a.oracle, feedforward=a.feedforward)
            if s is None or not s["touched"]:
                line += f"   | x{f:g}: missed"
                continue
            line += (f"   | x{f:g}: {s['speed']:.3f} m/s {s['peak_10ms']:6.1f} N "
                     f"({s['peak_10ms'] / max(s['speed'], 1e-9):.0f} N s/m)")
            rows[-1][f"slower_{f:g}"] = s
        if a.slower:
            line += f"   | x1: {r['peak_10ms'] / max(r['speed'], 1e-9):.0f} N s/m"
        print(line, flush=True)
    print(f"worst: contact {worst['contact_s']:.3f} s, 10 ms peak {worst['peak_10ms']:.1f} N, "
          f"left {worst['left']:.2f} N, clearance {worst['clearance'] * 1e3:.1f} mm"
          + (f"; oracle trigger's worst 10 ms peak {worst['oracle_peak']:.1f} N"
             if a.oracle else ""))
    clear = np.array([r["clearance"] for r in rows])
    print(f"clearance: worst {clear.min() * 1e3:.1f} mm, median {np.median(clear) * 1e3:.1f} mm"
          f" over {len(rows)} cases")
    for pol in ("phase", "retrace"):
        sel = [r for r in rows if r["retreat"] == pol]
        if len(sel) < 2:
            continue
        v = np.array([r["speed"] for r in sel])
        d = np.array([r["clearance"] for r in sel])
        corr = float(np.corrcoef(v, d)[0, 1]) if v.std() > 0 and d.std() > 0 else float("nan")
        print(f"{pol:7}: {len(sel)} cases, TCP speed at contact {v.min():.3f}-{v.max():.3f} m/s,"
              f" clearance {d.min() * 1e3:.1f}-{d.max() * 1e3:.1f} mm, correlation {corr:+.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The contact retrace's per-tick cost in the generator (ContactReaction.step_retrace): CPU
time [us] and bytes allocated (tracemalloc) per tick while gliding and once STOPPED, and the
STOP brake's largest joint acceleration; on the lockstep ``Arm`` of
tests/generator/test_retrace.py, a reach 6x slower than its 1 s (not the tests' 8x) blocked
at 80 % of it. ``--max-history S``: instead, how far [mm] from the TCP at the collision
the retrace ends when the ring keeps only S seconds of path (the tests' 8x reach at 90 %),
how often its TCP acceleration changes sign in the last second before it stops (a braking
switch chattering) and the speeds of its last moving tick (a stop from speed); ``--far``:
with ``retreat_distance`` 0.5 m and no ``retreat_time`` (it brakes onto the oldest setpoint).

    nice -n 10 .venv/bin/python scripts/measure/retreat_ticks.py [--max-history 2 [--far]]
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "generator"), str(ROOT)]

import test_retrace as T  # noqa: E402

from cdmp.robot.kinematics import Kinematics  # noqa: E402
from generator import reaction  # noqa: E402

TAU, AT = 6.0, 0.8


def collide(kin, reach):
    arm = T.Arm(kin, reach)
    arm.request(T.Op.RUN, name="reach", tau=TAU, coupling={**T.COLLIDE, "retreat_time": 0.3},
                options={"retreat": "retrace", "contact": True})
    arm.run(int(AT * TAU / T.DT))
    arm.blocked, arm.force = True, 20.0
    arm.run(2)
    arm.blocked, arm.force = False, 0.0
    return arm


def short_history(kin, reach, seconds: float) -> None:
    import functools

    from generator.core import GeneratorCore
    T.GeneratorCore = functools.partial(GeneratorCore, max_history=seconds)
    arm = T.Arm(kin, reach)
    far = "--far" in sys.argv
    arm.request(T.Op.RUN, name="reach", tau=8.0,
                coupling={**T.COLLIDE, "retreat_time": None if far else 0.3},
                options={"retreat": "retrace",
                         "contact": {"retreat_distance": 0.5} if far else True})
    arm.run(int(0.9 * 8.0 / T.DT))
    held = kin.fk(arm.q)[0]
    arm.blocked, arm.force = True, 20.0
    arm.run(2)
    arm.blocked, arm.force = False, 0.0
    after = len(arm.sent)
    end = arm.until(T.S.STOPPED, limit=20000)
    d = np.linalg.norm(kin.fk(arm.sent[-1])[0] - held)
    print(f"max_history {seconds} s: the retrace ends {d * 1e3:.2f} mm from the TCP at the "
          f"collision after {(end - after) * T.DT:.2f} s")
    q = np.array(arm.sent[after:end + 1])
    tcp = np.array([kin.fk(x)[0] for x in q[-1001:]])
    speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / T.DT
    acc = np.diff(speed)
    flips = int(np.sum(np.sign(acc[1:]) * np.sign(acc[:-1]) < 0))
    v = np.abs(np.diff(q, axis=0)).max(axis=1) / T.DT
    last = np.flatnonzero(v > 0.0)[-1]
    print(f"  TCP acceleration sign changes in its last 1000 ticks: {flips}; last moving tick: "
          f"{speed[last - len(v)] * 1e3:.2e} mm/s at the TCP, {v[last]:.2e} rad/s a joint")


def main() -> int:
    kin = Kinematics.from_mjcf()
    reach = T.reach.__wrapped__(kin)
    if "--max-history" in sys.argv:
        short_history(kin, reach, float(sys.argv[sys.argv.index("--max-history") + 1]))
        return 0
    times: list[tuple[float, bool]] = []
    allocs: dict[bool, list[int]] = {True: [], False: []}
    orig = reaction.ContactReaction.step_retrace

    def timed(self, dt, q):
        before = tracemalloc.get_traced_memory()[1] if tracemalloc.is_tracing() else 0
        if tracemalloc.is_tracing():
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
        t0 = time.perf_counter()
        r = orig(self, dt, q)
        times.append((time.perf_counter() - t0, r))
        if tracemalloc.is_tracing():
            allocs[r].append(tracemalloc.get_traced_memory()[1] - base)
        del before
        return r

    reaction.ContactReaction.step_retrace = timed
    arm = collide(kin, reach)
    arm.until(T.S.STOPPED, limit=20000)
    arm.run(2000)
    moving = [t for t, r in times if r]
    stopped = [t for t, r in times if not r]
    print(f"gliding: {len(moving)} ticks, median {np.median(moving) * 1e6:.1f} us; "
          f"STOPPED: {len(stopped)} ticks, median {np.median(stopped) * 1e6:.2f} us")
    times.clear()
    tracemalloc.start()
    arm = collide(kin, reach)
    arm.until(T.S.STOPPED, limit=20000)
    arm.run(500)
    tracemalloc.stop()
    for r, name in ((True, "gliding"), (False, "STOPPED")):
        a = allocs[r]
        print(f"{name}: peak bytes allocated within a tick, median {np.median(a):.0f}, "
              f"max {max(a)}") if a else None
    reaction.ContactReaction.step_retrace = orig
    arm = collide(kin, reach)
    arm.run(250)
    i0 = len(arm.sent)
    arm.request(T.Op.STOP)
    arm.run(2000)
    q = np.array(arm.sent[i0 - 20:])
    v = np.diff(q, axis=0) / T.DT
    print(f"STOP while gliding: speed before {np.abs(v[15]).max():.4f} rad/s, largest joint "
          f"acceleration {np.abs(np.diff(v, axis=0)).max() / T.DT:.3f} rad/s^2, "
          f"state {arm.core.state.value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Issue 15 items 2-3: the CPU time of the calls every driver cycle and generator tick make,
one at a time, warm, in one process (``loop_stage_cpu.py`` times them in sequence, ``cdmp
bench loop`` in the real processes).

Per call, the calling thread's CPU time (``thread_time``) of blocks of ``--calls`` calls, the
best of ``--blocks`` blocks (the least disturbed), in microseconds:

- ``offer``: :meth:`drivers.contract.DriverCore.offer` on a stream of valid commands (decode,
  guard, accept), from a commanding driver;
- ``law``: :meth:`drivers.impedance.JointImpedanceLaw.compute`;
- ``sim_step``: :meth:`drivers.mujoco.sim.IiwaSim.step` holding the home pose (the default
  scene, the default sensor model);
- ``measure``: the driver's measurement of the sim (:meth:`SimBackend.measure`), the TCP pose
  and wrench computed afresh as after a step;
- ``ik_step``: :meth:`cdmp.robot.kinematics.Kinematics.ik_step` towards a target 1 mm off;
- ``cue_away`` / ``cue_inside``: a waiting cue's per-step test with the TCP far from its 26
  points and among them (trees that have it: ``drivers.mujoco.cues``).

To compare two trees (``git worktree add /tmp/base <commit>``), ``--tree`` imports the
project from another checkout instead of the installed one::

    .venv/bin/python scripts/measure/hot_calls.py
    .venv/bin/python scripts/measure/hot_calls.py --tree /tmp/base
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _best(fn, calls: int, blocks: int) -> float:
    """Best per-call thread CPU time over ``blocks`` blocks of ``calls`` calls [us]."""
    fn()
    best = float("inf")
    for _ in range(blocks):
        t0 = time.thread_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.thread_time() - t0) / calls)
    return round(best * 1e6, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=3000)
    ap.add_argument("--blocks", type=int, default=7)
    ap.add_argument("--tree", type=Path, default=None,
                    help="import the project from this checkout (not the installed one)")
    args = ap.parse_args()
    if args.tree is not None:  # first on the path (and no editable install's finder)
        sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f)]
        sys.path.insert(0, str(args.tree.resolve()))
    from cdmp.protocol import JointCommand, encode
    from cdmp.robot.kinematics import Kinematics
    from drivers.contract import DriverCore
    from drivers.mujoco.driver import SimBackend

    n, b = args.calls, args.blocks
    out: dict[str, float | str | list] = {"unit": "us of thread CPU per call"}

    backend = SimBackend()
    m = backend.open()
    sim = backend.sim
    q = np.array(m.q)
    k, z = np.full(7, 500.0), np.full(7, 0.7)

    total = n * (b + 1) + 1
    payloads = [encode(JointCommand(seq=i, stamp=time.time() + 3600.0, q_des=q,
                                    stiffness=k, damping_ratio=z, state_seq=1))
                for i in range(1, total + 1)]
    core = DriverCore(dt=backend.dt)
    core.start(m)
    it = iter(payloads)
    clock = iter(range(total))

    def offer() -> None:
        if not core.offer(next(it), next(clock) * 1e-3, m):
            raise SystemExit(f"a command was refused: {core.reason}")

    out["offer"] = _best(offer, n, b)
    # the simulator's own law object, with what its step passes it (SLF001: its internals)
    law, qs, qds, g = sim._law, sim.q, sim.qd, sim._g  # noqa: SLF001
    md = np.array(sim._mdiag)  # noqa: SLF001
    out["law"] = _best(lambda: law.compute(q, k, z, qs, qds, md, None, tau_bias=g), n, b)
    out["sim_step"] = _best(lambda: sim.step(q, k, z, None), n, b)

    def measure() -> None:  # as after a step: the TCP pose and wrench computed again
        sim._tcp_fresh = False  # noqa: SLF001
        backend.measure()

    out["measure"] = _best(measure, n, b)

    kin = Kinematics.from_mjcf()
    qk = kin.q_home + 0.1
    pos, quat = kin.fk(qk)
    target = pos + np.array([0.001, 0.0, 0.0])  # 1 mm off
    out["ik_step"] = _best(lambda: kin.ik_step(qk, target, quat, 0.001), n, b)

    try:
        from drivers.mujoco.cues import Cue
    except ImportError:
        out["cue"] = "not in this tree"
    else:
        rng = np.random.default_rng(0)
        nears = rng.uniform(0.3, 0.5, (26, 3))
        across = rng.normal(size=(26, 3))
        across /= np.linalg.norm(across, axis=1, keepdims=True)
        cue = Cue(nears, 0.05, nears, nears, 0.1, np.inf, 0.0, np.zeros(2), across)
        away, inside = np.array([1.5, 1.5, 1.5]), nears.mean(axis=0)
        out["cue_away"] = _best(lambda: cue.first_reached(away), n, b)
        out["cue_inside"] = _best(lambda: cue.first_reached(inside), n, b)
    import drivers.contract

    out["tree"] = str(Path(drivers.contract.__file__).resolve().parents[1])
    out["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

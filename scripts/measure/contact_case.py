"""One case of ``cdmp bench contact``, traced: the true contact force (the simulator's contact
log) beside the generator's estimate of the TCP force, every 100 ms of robot time, and the
contacts per robot geom while the true force is over 20 N (the squeeze of a box pressed into
the notch between link 7 and the palm shows on both geoms at once, and hardly in the
estimate), with the events of the run.

    .venv/bin/python scripts/measure/contact_case.py task/retrace/hand --seed 0

The case is found as the bench builds it (``--kinds`` as the bench's: default all of them).
The placement of a moving box still follows the bench's polling, so figures vary a little
from run to run.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from cdmp.apps import bench_contact as bc
from cdmp.apps import contact_scenes as scenes
from cdmp.apps.cell import launch_config
from cdmp.robot.kinematics import Kinematics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case", help="space/policy/kind, e.g. task/retrace/hand")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default=",".join(bc.KINDS))
    args = ap.parse_args()
    kinds = args.kinds.split(",")
    threshold = float(launch_config(None, lockstep=True).thresholds.collision_force)
    kin = Kinematics.from_mjcf()
    with bc._Lab({}, print) as lab:
        rng = np.random.default_rng([args.seed, 0])
        later = np.random.default_rng([args.seed, 0, 1])
        reaches = [scenes.make_reach(kin, rng, name=f"{s}-reach-0", space=s) for s in bc.SPACES]
        refs = {}
        for reach in reaches:
            lab.learn(reach)
            refs[reach.space] = bc._reference(lab.cell, kin, reach)
        for reach in reaches:
            for policy in bc.POLICIES:
                for kind in kinds:
                    source = later if kind in bc.LATER_KINDS else rng
                    spec = bc.CaseSpec(reach.space, policy, kind, int(source.integers(2**31 - 1)))
                    if spec.name == args.case:
                        _trace(lab.cell, reach, refs[reach.space], spec, threshold)
                        return
    raise SystemExit(f"no case {args.case!r} among the bench's")


def _trace(cell, reach, ref, spec, threshold: float) -> None:
    bc._home(cell, spec.seed)  # (as the bench: the case's noise, its run at START_AT_S)
    scene = bc._scene(spec, ref, threshold)
    t0 = cell.robot_time()
    scene.setup(cell)
    cell.recording = True
    mark = cell.mark()
    squeeze = []

    def during():
        scene()
        if scene.placed:
            contacts = cell.sim.contacts()
            if sum(c["force"] for c in contacts) > 20.0:
                squeeze.append((cell.robot_time(), contacts))

    res, _ = bc._run(cell, reach, retreat=spec.policy, during=during)
    moving = getattr(scene, "ends_at", math.nan) - cell.robot_time()
    end = cell.robot_time() + bc.HOLD_S + (moving if moving > 0 else 0.0)
    while cell.robot_time() < end:
        during()
    rec = cell.recorded(mark)
    cell.recording = False
    log = cell.sim.contact_log(since=t0)
    f = bc.figures(log.time, log.total, log.dt, threshold)
    print(spec.name, {k: round(v, 3) if isinstance(v, float) else v for k, v in f.items()})
    for e in res.events + cell.events():
        print(f"  event {e.source} {e.kind}: {e.message[:120]}")
    for t, contacts in squeeze[::10]:
        if t > log.time[-1]:  # (after the log was read)
            break
        on = [(c["a"].split("/")[-1], c["b"].split("/")[-1], round(c["force"], 1))
              for c in contacts if c["force"] > 0.5]
        print(f"  contacts at {t:.3f} s: {on}")
    true = dict(zip(np.round(log.time, 3), log.total, strict=True))
    first = f["first_s"] or 0.0
    print("  robot time  generator   TCP force est [N]  true [N]")
    for tm in rec.telemetry[::10]:  # (100 Hz telemetry: every 100 ms)
        if first - 0.1 <= tm.robot_time <= first + 1.5:
            print(f"  {tm.robot_time:9.3f}  {tm.state.value:10s} {tm.force:12.1f} "
                  f"{true.get(round(tm.robot_time, 3), math.nan):9.1f}")


if __name__ == "__main__":
    main()

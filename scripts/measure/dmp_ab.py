"""A/B of the DMP core against an earlier git revision, in one process, alternating.

The ``generator`` package of ``--rev`` is extracted (``git archive``) into a temporary folder as
the package ``generator_rev`` and run beside the working tree's ``generator`` on the same data:

- runner step, 7 and 14 DOF (the bench's thesis-size primitive, autonomous coupling, a
  measured state and a force below the threshold each tick; the force goes over the threshold
  every 7th tick so the coupling acts too): per-step outputs compared bit for bit over the
  whole run, median step time per block of steps, blocks alternating between the revisions;
- learning, one call each in turn on the bench's synthetic 2-D and thesis-size demonstrations
  and the seeded recorded-style ones (:mod:`cdmp.apps.bench_demos`): weights and RMSE
  compared, median and min of the CPU time (``time.thread_time``) and wall time of each.

One BLAS thread, the garbage collector off while timing. Prints a table; asserts nothing::

    python scripts/measure/dmp_ab.py --rev HEAD~3 [--sim]
"""

from __future__ import annotations

import argparse
import gc
import importlib
import io
import os
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

from cdmp.apps.bench_demos import hand_2d, sim_guided  # noqa: E402
from cdmp.apps.bench_dmp import _GROUPS, blas_threads, demo_2d, demo_thesis  # noqa: E402


def _load_rev(rev: str, where: str):
    """The ``generator`` package as of ``rev``, imported as ``generator_rev``."""
    blob = subprocess.run(["git", "-C", ROOT, "archive", "--format=tar", rev, "generator"],
                          check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(where, filter="data")
    os.rename(os.path.join(where, "generator"), os.path.join(where, "generator_rev"))
    sys.path.insert(0, where)
    return importlib.import_module("generator_rev")


def _steps(mods, groups, n_steps: int, blocks: int) -> dict:
    import generator.canonical as canonical

    t, y = demo_thesis()
    out = {}
    prims = {name: mod.fit(t, y, n_kernels=50, groups=_GROUPS).select(*groups)
             for name, mod in mods.items()}
    times = {name: [] for name in mods}
    identical = True
    for _ in range(blocks):
        runners = {}
        for name, mod in mods.items():
            cp = sys.modules[mod.__name__ + ".canonical"].Coupling if name != "now" else \
                canonical.Coupling
            runners[name] = prims[name].runner(
                coupling=cp.autonomous(dofs=groups, force_threshold=5.0))
        measured = prims["now"].start.copy()
        outs = {name: np.empty((n_steps, 3, measured.size)) for name in mods}
        for name, runner in runners.items():
            ts = np.empty(n_steps)
            rec = outs[name]
            gc.disable()
            try:
                for i in range(n_steps):
                    force = 9.0 if i % 7 == 0 else 1.0
                    t0 = time.perf_counter()
                    y_, yd, ydd = runner.step(0.001, measured=measured, force=force)
                    ts[i] = time.perf_counter() - t0
                    rec[i, 0], rec[i, 1], rec[i, 2] = y_, yd, ydd
            finally:
                gc.enable()
            times[name].append(1e6 * float(np.median(ts)))
        identical &= bool(np.array_equal(outs["now"], outs["rev"]))
    for name, v in times.items():
        out[name] = (min(v), float(np.median(v)))
    out["identical"] = identical
    return out


def _learn(mods, cases, repeat: int) -> dict:
    rows = {}
    for label, (t, y, groups) in cases.items():
        prims = {name: mod.fit(t, y, n_kernels=50, groups=groups) for name, mod in mods.items()}
        same_w = float(np.abs(prims["now"].weights - prims["rev"].weights).max())
        same_r = float(np.abs(prims["now"].rmse - prims["rev"].rmse).max())
        cpu = {name: [] for name in mods}
        wall = {name: [] for name in mods}
        gc.disable()
        try:
            for _ in range(repeat):
                for name, mod in mods.items():
                    w0, c0 = time.perf_counter(), time.thread_time()
                    mod.fit(t, y, n_kernels=50, groups=groups)
                    cpu[name].append(time.thread_time() - c0)
                    wall[name].append(time.perf_counter() - w0)
        finally:
            gc.enable()
        rows[label] = {"max_dw": same_w, "max_drmse": same_r, **{
            name: (1e3 * float(np.median(cpu[name])), 1e3 * min(cpu[name]),
                   1e3 * float(np.median(wall[name]))) for name in mods}}
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", required=True, help="the git revision to compare with")
    ap.add_argument("--steps", type=int, default=3000, help="runner steps per block")
    ap.add_argument("--blocks", type=int, default=6, help="alternating blocks per revision")
    ap.add_argument("--repeat", type=int, default=30, help="learning calls per revision")
    ap.add_argument("--sim", action="store_true", help="add two sim hand-guided 14-DOF demos")
    args = ap.parse_args(argv)
    blas_threads(1)
    import generator

    with tempfile.TemporaryDirectory() as where:
        mods = {"rev": _load_rev(args.rev, where), "now": generator}
        print(f"load average {os.getloadavg()[0]:.1f}; now = working tree, rev = {args.rev}")
        for groups in (("joints",), tuple(_GROUPS)):
            r = _steps(mods, groups, args.steps, args.blocks)
            print(f"runner step {7 if len(groups) == 1 else 14} DOF [us, min/median of "
                  f"{args.blocks} block medians]: rev {r['rev'][0]:.2f}/{r['rev'][1]:.2f}  "
                  f"now {r['now'][0]:.2f}/{r['now'][1]:.2f}  outputs bit-identical: "
                  f"{r['identical']}")
        cases = {"synthetic 2-D": (*demo_2d(), None),
                 "synthetic thesis 14-DOF": (*demo_thesis(), _GROUPS)}
        cases |= {d.name: (d.t, d.y, d.groups) for d in (hand_2d(s) for s in (1, 2, 3))}
        if args.sim:
            cases |= {d.name: (d.t, d.y, d.groups) for d in (sim_guided(s) for s in (1, 2))}
        print("learning [ms]: CPU median / CPU min / wall median; max |d weights|, |d rmse|")
        for label, r in _learn(mods, cases, args.repeat).items():
            print(f"  {label:28s} rev {r['rev'][0]:.3f}/{r['rev'][1]:.3f}/{r['rev'][2]:.3f}  "
                  f"now {r['now'][0]:.3f}/{r['now'][1]:.3f}/{r['now'][2]:.3f}  "
                  f"{r['max_dw']:.1e} {r['max_drmse']:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: this DMP core side by side with ``movement_primitives`` (DFKI) on identical data.

Measures, in one run (issue 3):

- learning time and reproduction RMSE for (a) a 2-D demonstration of 1000 samples and (b) a
  thesis-size primitive (7 joints, TCP position, TCP quaternion: 14 DOF, 6.75 s at 1 kHz),
  both with 50 kernels per DOF; ``movement_primitives.dmp.DMP`` gets the same samples and the
  same kernel count (quaternion components as 4 plain DOFs, its only option in that class);
- the same for recorded-style demonstrations (issue 15), regenerated from seeds at bench start
  (:mod:`cdmp.apps.bench_demos`): short 2-D hand trajectories of 1000 samples with pauses,
  sensor noise and uneven sample times, and hand-guided 14-DOF demonstrations recorded from
  the MuJoCo sim the way ``cdmp teach`` records them (``cases`` in the JSON);
- the online runner's per-step cost for 7 and 14 DOF (autonomous coupling on, a measured
  state and a force each tick: the generator's real 1 kHz path), next to
  ``movement_primitives``' own ``DMP.step`` (its default RK4 and its Euler step) for
  reference, both timed over the same number of steps with the garbage collector off.

RMSE is the mean over DOFs of the per-DOF RMSE between each library's own open-loop rollout at
the demonstration's mean sample period and the demonstration (linearly resampled onto that
uniform grid when its sample times are uneven). Learning times are medians, measured
two ways in the same run, both alternating between the libraries so that both see the same
machine load:

- steady state (``learn_ms_*``): blocks of 5 calls of one library, then of the other (the first
  call of a block is not timed), as ``timeit`` would time either library alone;
- single calls (``learn_ms_*_cold``): one call of each in turn, so every call starts with the
  caches and branch predictors full of the other library's work; for the recorded cases
  also their fastest (``learn_ms_cold_min``) and the median thread CPU time of the same
  calls (``learn_ms_cold_cpu``: the calling thread's CPU time, so time the process was
  preempted is left out, for a loaded machine, and so is BLAS worker threads' time: fair at the
  default one BLAS thread, not with ``--threads N``), and ours again with the primitive's
  reproduction RMSE read (``learn_ms_cold_with_rmse``): ``fit`` computes that rollout against
  the demonstrations when it is first read, and movement_primitives computes none.
  On a quiet 2-core VM this adds about 0.2 ms to our 2-D fit (~60 %), while
  movement_primitives' 5 ms calls hardly change; on a loaded one (load average 8-14, other
  processes running between the calls) our single calls took 2-3x their steady-state CPU
  time.

It prints figures and asserts nothing::

    python -m cdmp.apps.bench_dmp            # table
    python -m cdmp.apps.bench_dmp --json     # one JSON object
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import glob
import json
import math
import os
import time

import numpy as np

from generator import fit
from generator.canonical import Coupling
from generator.orientation import euler_to_quat

from .bench_demos import Demo, hand_2d, sim_guided

__all__ = ["main", "demo_2d", "demo_thesis", "recorded_demos"]

_GROUPS = {"joints": 7, "position": 3, "quaternion": "quaternion"}


def demo_2d(n: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """A smooth 2-D demonstration, 1 s, ``n`` samples."""
    t = np.linspace(0.0, 1.0, n)
    y = np.column_stack([np.sin(2.0 * np.pi * t) * t,
                         np.cos(np.pi * t) * (1.0 - t) + 0.3 * np.sin(5.0 * t)])
    return t, y


def demo_thesis(n: int = 6751, duration: float = 6.75) -> tuple[np.ndarray, np.ndarray]:
    """A thesis-size demonstration: 7 joints [rad], TCP position [m], TCP quaternion."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5  # minimum-jerk progress
    cols = [0.3 * j - 0.5 + (0.4 + 0.1 * j) * mj
            + 0.05 * np.sin(np.pi * (j + 1) * u) * np.sin(np.pi * u) for j in range(7)]
    cols += [0.266 + 0.17 * mj + 0.02 * np.sin(3 * np.pi * u),
             -0.185 - 0.335 * mj,
             0.823 - 0.266 * mj + 0.03 * np.sin(2 * np.pi * u)]
    q = euler_to_quat(0.3 + 1.2 * mj, -0.2 + 0.3 * np.sin(np.pi * u), 3.0 + 0.5 * mj)
    return t, np.column_stack([*cols, q])


def _median_ms(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _rmse(y: np.ndarray, ref: np.ndarray) -> float:
    n = min(len(y), len(ref))
    return float(np.mean(np.sqrt(np.mean((y[:n] - ref[:n]) ** 2, axis=0))))


def _uniform(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` linearly resampled onto ``len(t)`` uniform times from ``t[0]`` to ``t[-1]``."""
    grid = np.linspace(t[0], t[-1], t.size)
    if np.allclose(np.diff(t), grid[1] - grid[0], rtol=1e-3, atol=0.0):
        return y
    return np.column_stack([np.interp(grid, t, y[:, j]) for j in range(y.shape[1])])


def recorded_demos(*, n_2d: int = 3, n_sim: int = 2) -> list[Demo]:
    """The recorded-style cases (:mod:`cdmp.apps.bench_demos`), seeds 1.."""
    return ([hand_2d(seed) for seed in range(1, n_2d + 1)]
            + [sim_guided(seed) for seed in range(1, n_sim + 1)])


def _ours_learn(t, y, groups):
    return lambda: fit(t, y, n_kernels=50, groups=groups)


def _mp_available() -> bool:
    try:
        import movement_primitives.dmp  # noqa: F401
    except ImportError:
        return False
    return True


def _mp_learn(t, y):
    from movement_primitives.dmp import DMP

    def run():
        dmp = DMP(n_dims=y.shape[1], execution_time=float(t[-1] - t[0]),
                  dt=float(t[-1] - t[0]) / (t.size - 1), n_weights_per_dim=50)
        dmp.imitate(t, y)
        return dmp

    return run


def _compare_learning(t, y, groups, repeat: int, with_mp: bool) -> dict:
    """Learning time both ways (see the module doc) and each library's reproduction RMSE."""
    ours = _ours_learn(t, y, groups)
    mp = _mp_learn(t, y) if with_mp else None
    ours()
    if mp:
        mp()
    fns = [ours, mp] if mp else [ours]
    # ours with its reproduction error read (computed when first read: see generator.fit),
    # which movement_primitives does not compute: in the single calls, after the others
    cold_fns = [*fns, lambda: ours().rmse]
    cold: list[list[float]] = [[] for _ in cold_fns]
    cold_cpu: list[list[float]] = [[] for _ in cold_fns]  # the same calls' thread CPU time
    warm: list[list[float]] = [[] for _ in fns]
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeat):  # single calls, alternating: each right after the other's
            for fn, times, cpu in zip(cold_fns, cold, cold_cpu, strict=True):
                c0 = time.thread_time()
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
        for _ in range(max(1, repeat // _BLOCK)):  # blocks of calls, alternating
            for fn, times in zip(fns, warm, strict=True):
                fn()  # the block's first call pays for the other library's traces
                for _ in range(_BLOCK):
                    t0 = time.perf_counter()
                    fn()
                    times.append(time.perf_counter() - t0)
    finally:
        if gc_was:
            gc.enable()
    prim = ours()
    ref = _uniform(t, y)
    med = [1e3 * float(np.median(v)) for v in warm]
    med_cold = [1e3 * float(np.median(v)) for v in cold]
    min_cold = [1e3 * float(np.min(v)) for v in cold]
    cpu_cold = [1e3 * float(np.median(v)) for v in cold_cpu]
    out = {
        "learn_ours_cold_cpu": cpu_cold[0], "learn_mp_cold_cpu": cpu_cold[1] if mp else None,
        "learn_ours_cold_min": min_cold[0], "learn_mp_cold_min": min_cold[1] if mp else None,
        "learn_ours": med[0], "learn_mp": med[1] if mp else None,
        "learn_ours_cold": med_cold[0], "learn_mp_cold": med_cold[1] if mp else None,
        "learn_ours_cold_rmse": med_cold[-1],
        "rmse_ours": _rmse(prim.rollout().y, ref),
        "rmse_mp": None,
    }
    if mp:
        dmp = mp()
        _, y_mp = dmp.open_loop()
        out["rmse_mp"] = _rmse(y_mp, ref)
    return out


_BLOCK = 5  # calls per block in the steady-state timing


def _step_us(n_steps: int, groups: tuple[str, ...]) -> float:
    t, y = demo_thesis()
    prim = fit(t, y, n_kernels=50, groups=_GROUPS).select(*groups)
    runner = prim.runner(coupling=Coupling.autonomous(dofs=groups, force_threshold=5.0))
    measured = prim.start.copy()
    times = np.empty(n_steps)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(n_steps):
            t0 = time.perf_counter()
            runner.step(0.001, measured=measured, force=1.0)
            times[i] = time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()
    return 1e6 * float(np.median(times))


def _mp_step_us(n_steps: int, n_dims: int, step_function: str = "rk4") -> float:
    """``movement_primitives``' ``DMP.step``, timed as :func:`_step_us` times ours: the same
    number of steps of the same 1 ms, the garbage collector off."""
    from movement_primitives.dmp import DMP

    t, y = demo_thesis()
    dmp = DMP(n_dims=n_dims, execution_time=float(t[-1]), dt=0.001, n_weights_per_dim=50)
    dmp.imitate(t, y[:, :n_dims])
    dmp.configure(start_y=y[0, :n_dims], goal_y=y[-1, :n_dims])
    last_y, last_yd = y[0, :n_dims].copy(), np.zeros(n_dims)
    t_end = float(t[-1]) - 1e-9
    times = np.empty(n_steps)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(n_steps):
            if dmp.t >= t_end:  # start over: every step a moving one
                dmp.reset()
                last_y, last_yd = y[0, :n_dims].copy(), np.zeros(n_dims)
            t0 = time.perf_counter()
            last_y, last_yd = dmp.step(last_y, last_yd, step_function=step_function)
            times[i] = time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()
    return 1e6 * float(np.median(times))


def blas_threads(n: int | None) -> int | None:
    """Set the thread count of numpy's bundled OpenBLAS (best effort); returns the old count.

    Small products gain nothing from threads and a 1 kHz process should not spin them up, so
    the benchmark runs both libraries single-threaded by default (``--blas-threads``).
    """
    libdir = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in sorted(glob.glob(os.path.join(libdir, "libscipy_openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
            get = lib.scipy_openblas_get_num_threads64_
            put = lib.scipy_openblas_set_num_threads64_
        except (OSError, AttributeError):
            continue
        old = int(get())
        if n is not None:
            put(ctypes.c_int(int(n)))
        return old
    return None


def run(*, repeat: int = 20, steps: int = 5000, threads: int | None = 1,
        demos: list[Demo] | None = None) -> dict:
    """All measurements as a plain dict (the ``--json`` object); ``demos``: the recorded-style
    cases (default :func:`recorded_demos`)."""
    old_threads = blas_threads(threads)
    load_before = os.getloadavg()[0]
    try:
        result = _run(repeat, steps, demos)
    finally:
        if old_threads is not None:
            blas_threads(old_threads)
    result["blas_threads"] = threads if old_threads is not None else None
    result["load_average"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    return result


def _run(repeat: int, steps: int, demos: list[Demo] | None = None) -> dict:
    with_mp = _mp_available()
    demos = recorded_demos() if demos is None else demos
    t2, y2 = demo_2d()
    tt, yt = demo_thesis()
    small = _compare_learning(t2, y2, None, repeat, with_mp)
    big = _compare_learning(tt, yt, _GROUPS, max(3, repeat // 2), with_mp)
    cases = {}
    for d in demos:
        r = _compare_learning(d.t, d.y, d.groups, repeat if d.y.shape[1] <= 2
                              else max(3, repeat // 2), with_mp)
        cases[d.name] = {
            "what": d.what, "samples": int(d.t.size), "dofs": int(d.y.shape[1]),
            "learn_ms": {"ours": r["learn_ours"], "movement_primitives": r["learn_mp"]},
            "learn_ms_cold": {"ours": r["learn_ours_cold"],
                              "movement_primitives": r["learn_mp_cold"]},
            "learn_ms_cold_with_rmse": {"ours": r["learn_ours_cold_rmse"]},
            "learn_ms_cold_min": {"ours": r["learn_ours_cold_min"],
                                  "movement_primitives": r["learn_mp_cold_min"]},
            "learn_ms_cold_cpu": {"ours": r["learn_ours_cold_cpu"],
                                  "movement_primitives": r["learn_mp_cold_cpu"]},
            "rmse": {"ours": r["rmse_ours"], "movement_primitives": r["rmse_mp"]},
        }
    result = {
        "learn_ms_2d": {"ours": small["learn_ours"], "movement_primitives": small["learn_mp"]},
        "rmse_2d": {"ours": small["rmse_ours"], "movement_primitives": small["rmse_mp"]},
        "learn_ms_thesis": {"ours": big["learn_ours"], "movement_primitives": big["learn_mp"]},
        "learn_ms_2d_cold": {"ours": small["learn_ours_cold"],
                             "movement_primitives": small["learn_mp_cold"]},
        "learn_ms_thesis_cold": {"ours": big["learn_ours_cold"],
                                 "movement_primitives": big["learn_mp_cold"]},
        "rmse_thesis": {"ours": big["rmse_ours"], "movement_primitives": big["rmse_mp"]},
        "step_us_7": _step_us(steps, ("joints",)),
        "step_us_14": _step_us(steps, ("joints", "position", "quaternion")),
        "step_us_movement_primitives": (
            {"7": _mp_step_us(steps, 7), "14": _mp_step_us(steps, 14)} if with_mp else None),
        "step_us_movement_primitives_euler": (
            {"7": _mp_step_us(steps, 7, "euler"), "14": _mp_step_us(steps, 14, "euler")}
            if with_mp else None),
        "step_steps": steps,
        "cases": cases,
        "movement_primitives_available": with_mp,
    }
    return result


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "n/a"
    if unit == "rmse":
        return f"{v:.3e}"
    return f"{v:.3g}"


def _ratio(ours, theirs) -> str:
    if ours is None or theirs is None or ours == 0.0:
        return ""
    return f"{theirs / ours:.1f}x"


def format_table(r: dict) -> str:
    """The human-readable table of :func:`run`'s result."""
    mp_steps = r.get("step_us_movement_primitives") or {}
    rows = [
        ("learn 2-D, 1000 samples [ms]", r["learn_ms_2d"]["ours"],
         r["learn_ms_2d"]["movement_primitives"], ""),
        ("  single calls, alternating [ms]", r["learn_ms_2d_cold"]["ours"],
         r["learn_ms_2d_cold"]["movement_primitives"], ""),
        ("RMSE 2-D", r["rmse_2d"]["ours"], r["rmse_2d"]["movement_primitives"], "rmse"),
        ("learn thesis 14 DOF, 6751 samples [ms]", r["learn_ms_thesis"]["ours"],
         r["learn_ms_thesis"]["movement_primitives"], ""),
        ("  single calls, alternating [ms]", r["learn_ms_thesis_cold"]["ours"],
         r["learn_ms_thesis_cold"]["movement_primitives"], ""),
        ("RMSE thesis", r["rmse_thesis"]["ours"], r["rmse_thesis"]["movement_primitives"],
         "rmse"),
    ]
    for name, c in (r.get("cases") or {}).items():
        rows += [(f"{name}: learn [ms]", c["learn_ms"]["ours"],
                  c["learn_ms"]["movement_primitives"], ""),
                 ("  single calls, alternating [ms]", c["learn_ms_cold"]["ours"],
                  c["learn_ms_cold"]["movement_primitives"], ""),
                 ("  single calls, ours with its RMSE read [ms]",
                  c.get("learn_ms_cold_with_rmse", {}).get("ours"), None, ""),
                 ("  single calls, fastest [ms]", c.get("learn_ms_cold_min", {}).get("ours"),
                  c.get("learn_ms_cold_min", {}).get("movement_primitives"), ""),
                 ("  single calls, CPU time [ms]", c.get("learn_ms_cold_cpu", {}).get("ours"),
                  c.get("learn_ms_cold_cpu", {}).get("movement_primitives"), ""),
                 ("  RMSE", c["rmse"]["ours"], c["rmse"]["movement_primitives"], "rmse")]
    mp_euler = r.get("step_us_movement_primitives_euler") or {}
    rows += [
        ("runner step 7 DOF [us]", r["step_us_7"], mp_steps.get("7"), ""),
        ("runner step 14 DOF [us]", r["step_us_14"], mp_steps.get("14"), ""),
        ("  vs movement_primitives' Euler step [us]", r["step_us_14"], mp_euler.get("14"), ""),
    ]
    width = max(len(name) for name, *_ in rows)
    lines = [f"{'':{width}}  {'ours':>10}  {'movement_primitives':>20}  {'speed-up':>8}"]
    for name, ours, theirs, unit in rows:
        ratio = "" if unit == "rmse" else _ratio(ours, theirs)
        if unit == "rmse" and ours is not None and theirs is not None and ours > 0.0:
            ratio = f"{theirs / ours:.1f}x lower" if theirs >= ours else \
                f"{ours / theirs:.1f}x higher"
        lines.append(f"{name:{width}}  {_fmt(ours, unit):>10}  {_fmt(theirs, unit):>20}  "
                     f"{ratio:>8}")
    if not r.get("movement_primitives_available", True):
        lines.append("(movement_primitives not installed: pip install '.[bench]')")
    lines.append("learn: median of steady-state calls (blocks of 5, alternating between the "
                 "libraries); single calls: each timed right after the other library's call "
                 "(caches cold).")
    for name, c in (r.get("cases") or {}).items():
        lines.append(f"{name}: {c['what']}")
    lines.append("RMSE: mean over DOFs of each library's own open-loop rollout vs the demo; "
                 "steps: ours with autonomous coupling, measured state and force each tick, "
                 f"both libraries {r.get('step_steps', '?')} steps, GC off; "
                 f"BLAS threads: {r.get('blas_threads') or 'default'}; load average "
                 f"(1 min) at start, end: {r.get('load_average')}.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table (or ``--json``). Always returns 0."""
    parser = argparse.ArgumentParser(prog="cdmp bench dmp", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeat", type=int, default=20, help="learning repeats (median)")
    parser.add_argument("--steps", type=int, default=5000, help="runner steps timed (median)")
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="OpenBLAS threads for both libraries (0 = leave as is)")
    args = parser.parse_args(argv)
    result = run(repeat=max(1, args.repeat), steps=max(10, args.steps),
                 threads=args.blas_threads or None)
    if args.json:
        print(json.dumps(result, allow_nan=False, default=_json_default))
    else:
        print(format_table(result))
    return 0


def _json_default(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    raise TypeError(type(v).__name__)


if __name__ == "__main__":
    raise SystemExit(main())

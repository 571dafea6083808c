"""``cdmp experiments``: the thesis's chapter 5 reproduced in simulation, side by side with it.

Each experiment is a scenario over the real multi-process system in lockstep (MuJoCo driver
with the burndy scene, generator, supervisor, library on a temporary folder, private loopback
bus), driven by a scripted operator (:class:`~cdmp.apps.cell.Cell`):
- 5.2 hand-guidance force (Table 5.3), 5.3 learning accuracy (Table 5.4),
- 5.4 goal change, static and online (Table 5.5, Figs. 5.15-5.17),
- 5.5 robot guidance (Figs. 5.18-5.19), 5.6 tracking at normal and half stiffness
  (Tables 5.6-5.8), 5.7 collision stop and retreat (Tables 5.9-5.10),
- 5.8 the burndy task, ``--runs`` times with the connector randomised within +-5 cm
  (Tables 5.11-5.12; each run launches its own system on the shared library).

5.2-5.7 share one launch and reset the robot between experiments. Writes ``experiments.md``
and PNG figures into ``--out``; prints progress and a summary table. Exits 0 when every
experiment ran and its behaviour held (beating the thesis's figures is not required).

Examples::
    cdmp experiments --quick --out /tmp/exp      # the reduced forms (a few minutes)
    cdmp experiments --only 5.6,5.7              # two experiments, full form
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

from cdmp.apps.demo import launch_cell
from cdmp.apps.experiments.common import (
    MAX_JOBS,
    Lab,
    Result,
    check_jobs,
    default_jobs,
    write_report,
)
from cdmp.errors import ConfigError

__all__ = ["EXPERIMENTS", "main", "run_experiments"]

EXPERIMENTS: dict[str, str] = {
    "5.2": "hand_force",
    "5.3": "learning",
    "5.4": "goal_change",
    "5.5": "guidance",
    "5.6": "tracking",
    "5.7": "collision",
    "5.8": "burndy_task",
}
"""Experiment key (thesis section) -> module of this package (each has ``run(lab)``)."""


def _say(msg: str) -> None:
    print(f"[experiments] {msg}", flush=True)


def _title(module) -> str:
    """The first paragraph of a module's docstring, on one line."""
    return " ".join((module.__doc__ or "").split("\n\n")[0].split())


def _module(key: str):
    return importlib.import_module(f"cdmp.apps.experiments.{EXPERIMENTS[key]}")


def _failed(key: str, err: BaseException):
    return Result(key, f"{key} (failed)", f"FAILED: {type(err).__name__}: {err}", "", "error",
                  ok=False, text=["```", traceback.format_exc()[-3000:], "```"])


def run_experiments(out: Path, *, only: list[str] | None = None, quick: bool = False,
                    runs: int = 10, seed: int = 0, jobs: int | None = None,
                    say=_say) -> list:
    """Run the chosen experiments; write the report; return their Results (in order).

    ``jobs``: launched systems at once (default :func:`~.common.default_jobs`). Above 1,
    5.8's task runs (each in its own launch) start as soon as its primitives are taught,
    beside the shared launch's experiments and beside each other; every system runs in
    lockstep on its own robot clock (the figures vary from one full run to the next as much
    with one system at a time as with two)."""

    keys = only if only else list(EXPERIMENTS)
    unknown = [k for k in keys if k not in EXPERIMENTS]
    if unknown:
        raise ConfigError(f"unknown experiment(s) {unknown}", value=unknown,
                          allowed=list(EXPERIMENTS))
    jobs = default_jobs() if jobs is None else check_jobs(jobs)
    out.mkdir(parents=True, exist_ok=True)
    libdir = Path(tempfile.mkdtemp(prefix="cdmp-exp-lib-"))
    lab = Lab(None, out, quick=quick, runs=runs, seed=seed, say=say, libdir=libdir, jobs=jobs)
    results: dict[str, object] = {}
    t0 = time.monotonic()
    shared = [k for k in keys if k != "5.8"]
    # with more than one system at a time, 5.8's primitives are taught first so that its
    # runs start beside 5.2-5.7; one at a time, the order is the thesis's (5.8 last)
    early = "5.8" in keys and jobs > 1 and bool(shared)
    beside: threading.Thread | None = None  # 5.8's runs beside the shared launch

    def run_58() -> None:
        w0 = time.monotonic()
        say(f"5.8: {lab.runs} task runs, connector randomised within +-5 cm (seed {seed}), "
            f"up to {lab.jobs} launched systems at once")
        try:
            res = _module("5.8").run(lab)
            res.wall = time.monotonic() - w0
            if lab.jobs > 1:
                res.text.append(f"The runs ran up to {lab.jobs} launched systems at once"
                                + (", beside the other experiments' launch" if early else "")
                                + f"; the wall time ({res.wall:.0f} s) overlaps theirs.")
            results["5.8"] = res
            say(f"5.8: {res.headline} (thesis {res.thesis}) -> {res.verdict}")
        except Exception as e:
            results["5.8"] = _failed("5.8", e)
            say(f"5.8: FAILED ({type(e).__name__}: {e})")

    def prepare_58() -> bool:
        try:
            say("5.8: teaching the task's three primitives (nominal connector)")
            lab.attempt(_module("5.8").prepare)
            return True
        except Exception as e:  # its runs need the primitives: 5.8 failed
            results["5.8"] = _failed("5.8", e)
            say(f"5.8: FAILED ({type(e).__name__}: {e})")
            try:
                lab.reset()
            except Exception as e2:  # noqa: BLE001
                say(f"  reset after the failure failed too: {e2}")
            return False

    def beside_58() -> None:  # (the thread's target: nothing above it to tell)
        try:
            run_58()
        except BaseException as e:  # noqa: BLE001
            results["5.8"] = _failed("5.8", e)

    try:
        # the shared launch is one of the systems running at once: its slot is taken before
        # 5.8's runs can take theirs
        with launch_cell(library=libdir, say=say) as cell, lab.slot():
            try:
                lab.cell = cell
                if early and prepare_58():
                    beside = threading.Thread(target=beside_58, name="e58")
                    beside.start()
                for key in shared:
                    try:
                        w0, r0 = time.monotonic(), cell.robot_time()
                        say(f"{key}: {_title(_module(key))}")
                        res = lab.attempt(_module(key).run)
                        res.wall, res.robot = time.monotonic() - w0, cell.robot_time() - r0
                        say(f"{key}: {res.headline} (thesis {res.thesis}) -> {res.verdict} "
                            f"[{res.wall:.0f} s wall]")
                    except Exception as e:  # one experiment's failure must not hide others
                        results[key] = _failed(key, e)
                        say(f"{key}: FAILED ({type(e).__name__}: {e})")
                        try:
                            lab.reset()
                        except Exception as e2:  # noqa: BLE001
                            say(f"  reset after the failure failed too: {e2}")
                        continue
                    results[key] = res
                if "5.8" in keys and not early:
                    prepare_58()
                lab.cell = None
            except BaseException:  # Ctrl-C: set before the slot is let go (no new launch)
                lab.stop.set()
                raise
        if beside is None and "5.8" in keys and "5.8" not in results:
            run_58()
    except BaseException:  # Ctrl-C: no new launch, task runs give up
        lab.stop.set()
        raise
    finally:
        if beside is not None and beside.ident is not None:
            try:  # its launches serve the library folder removed below
                beside.join()
            except BaseException:  # Ctrl-C while waiting for 5.8's runs: stop them first
                lab.stop.set()
                beside.join()
                raise
        shutil.rmtree(libdir, ignore_errors=True)
    ordered = [results[k] for k in keys if k in results]

    summary = write_report(out, ordered, quick=quick, wall=time.monotonic() - t0,
                           runs=runs, seed=seed)
    print(summary, flush=True)
    say(f"report: {out / 'experiments.md'}")
    return ordered


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp experiments",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("Examples::")[1])
    ap.add_argument("--only", default="", help="comma-separated experiments, e.g. 5.2,5.7 "
                    f"(default all: {','.join(EXPERIMENTS)})")
    ap.add_argument("--out", type=Path, default=Path("experiments-report"),
                    help="report folder (default ./experiments-report)")
    ap.add_argument("--quick", action="store_true",
                    help="reduced forms: fewer demonstrations, goals and runs")
    ap.add_argument("--runs", type=int, default=None,
                    help="5.8 task runs (default 10, --quick 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed of 5.8's connector poses")
    ap.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="launched systems at once: 5.8's runs beside the other experiments "
                         f"and each other (1-{MAX_JOBS}; default one per core, here "
                         f"{default_jobs()}); each system runs on its own robot clock")
    args = ap.parse_args(argv)
    only = [k.strip() for k in args.only.split(",") if k.strip()] or None
    runs = args.runs if args.runs is not None else (2 if args.quick else 10)
    if runs < 1:
        raise ConfigError("--runs must be at least 1", value=runs)
    results = run_experiments(args.out, only=only, quick=args.quick, runs=runs, seed=args.seed,
                              jobs=args.jobs)
    return 0 if results and all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())

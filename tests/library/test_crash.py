"""Crash consistency: SIGKILL a process in the middle of saving, many times, at random points.

After every kill each entry must be exactly the old or the new version (never torn, never a
mix), the listing must show no broken entries, and leftover temp files must never be taken for
entries. A control run with a naive (truncate-and-write) writer must be caught by the same
checks, which shows the harness can fail.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from library_save_loop import body_for

from cdmp.errors import LibraryError
from library.store import Library

REPO = Path(__file__).resolve().parents[2]
ROUNDS = 30
BODY_BYTES = 4 << 20  # large, so that a kill often lands inside the write
NAMES = ("a", "b", "c")
MAX_KILL_DELAY = 0.25  # [s] after the child is ready


@dataclass
class _Harness:
    root: Path
    tmp: Path
    rng: random.Random
    naive: bool = False
    committed: dict[str, int | None] = field(default_factory=lambda: dict.fromkeys(NAMES))
    stats: Counter[str] = field(default_factory=Counter)
    temps_seen: set[str] = field(default_factory=set)

    def run_round(self, index: int) -> None:
        """One child: start, save until killed at a random moment, then check every entry."""
        log_path, err_path = self.tmp / f"child{index}.log", self.tmp / f"child{index}.err"
        argv = [sys.executable, "-m", "library_save_loop", str(self.root)]
        argv += [str(index * 1_000_000), str(BODY_BYTES), *NAMES]
        argv += ["--naive"] if self.naive else []
        env = dict(os.environ,
                   PYTHONPATH=os.pathsep.join([str(REPO / "tests" / "_lib"), str(REPO)]))
        with log_path.open("wb") as log, err_path.open("wb") as err:
            proc = subprocess.Popen(argv, stdout=log, stderr=err, cwd=REPO, env=env)
        try:
            deadline = time.monotonic() + 20.0
            while not log_path.read_bytes().startswith(b"ready\n"):
                assert proc.poll() is None, err_path.read_text()
                assert time.monotonic() < deadline, "child never became ready"
                time.sleep(0.002)
            time.sleep(self.rng.uniform(0.0, MAX_KILL_DELAY))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == -signal.SIGKILL, err_path.read_text()
        self.stats["kills"] += 1
        self._check(log_path.read_text().splitlines()[1:])

    def _check(self, events: list[str]) -> None:
        old = dict(self.committed)  # the last version known complete, per name
        new: dict[str, int | None] = dict.fromkeys(NAMES)  # started, not known complete
        for line in events:
            what, name, version = line.split()
            if what == "start":
                new[name] = int(version)
            else:
                old[name], new[name] = int(version), None
                self.stats["saves completed"] += 1
        if events and events[-1].startswith("start"):
            self.stats["kills during a save"] += 1

        lib = Library(self.root)
        self.temps_seen.update(p.name for p in (self.root / "demos").glob(".*.tmp"))
        self.stats["temp files left by kills (cumulative)"] = len(self.temps_seen)
        listing = lib.list()
        self.stats["broken in listing"] += len(listing.broken)
        assert {e.name for e in listing.entries} <= set(NAMES)  # temp files are not entries
        for name in NAMES:
            try:
                body = lib.get("demo", name).body
            except LibraryError as exc:
                if "no demo named" in exc.message:
                    assert old[name] is None, f"{name}: completed entry vanished"
                    continue
                self.stats["torn entries"] += 1
                self.committed[name] = None  # the naive writer's file is gone for good
                continue
            version = body["version"]
            assert body == body_for(version, BODY_BYTES), f"{name}: body mixes versions"
            if version == old[name]:
                self.stats["entries at the old version"] += 1
            elif version == new[name]:
                self.stats["entries at the new version (killed after rename)"] += 1
            else:
                raise AssertionError(
                    f"{name}: version {version}, expected {old[name]} or {new[name]}"
                )
            self.committed[name] = version


def test_sigkill_during_saves_never_tears_an_entry(tmp_path: Path) -> None:
    h = _Harness(root=tmp_path / "lib", tmp=tmp_path, rng=random.Random(20260509))
    for i in range(ROUNDS):
        h.run_round(i)
    print(f"\nSIGKILL crash test ({ROUNDS} rounds, {BODY_BYTES >> 20} MiB bodies):")
    for key, value in sorted(h.stats.items()):
        print(f"  {key}: {value}")
    assert h.stats["torn entries"] == 0
    assert h.stats["broken in listing"] == 0
    assert h.stats["kills during a save"] >= ROUNDS // 2  # the kills did land inside saves
    assert sum(v is not None for v in h.committed.values()) == len(NAMES)

    lib = Library(h.root)
    leftovers = set((h.root / "demos").glob(".*.tmp"))
    assert set(lib.clean_temp(older_than=0)) == leftovers
    assert not list((h.root / "demos").glob(".*"))
    assert [e.name for e in lib.list().entries] == sorted(NAMES)


def test_control_a_naive_writer_is_caught_tearing_entries(tmp_path: Path) -> None:
    h = _Harness(root=tmp_path / "lib", tmp=tmp_path, rng=random.Random(7), naive=True)
    for i in range(40):
        h.run_round(i)
        if h.stats["torn entries"]:
            break
    print(f"\nnaive writer: torn after {h.stats['kills']} kills")
    assert h.stats["torn entries"] >= 1
    assert h.stats["broken in listing"] >= 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-s", "-q"]))

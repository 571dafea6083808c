"""Issue 15: where a command's CPU time goes, by the project's process roles.

Runs the command; every 0.25 s reads ``/proc`` for every Python process on the machine (so
run it on an otherwise quiet machine) and keeps each one's CPU time (user + system, every
thread) as last seen; at the end prints the sums by role, from each command line: ``pair``,
``driver``, ``generator``, ``supervisor``, ``library``, ``router``, and ``client`` (the
command itself). A process that lives shorter than a poll is missed.

    .venv/bin/python scripts/measure/cpu_by_role.py .venv/bin/cdmp experiments --only 5.8 \\
        --runs 2 --jobs 1 --out /tmp/e58
"""

from __future__ import annotations

import collections
import os
import subprocess
import sys
import time

_ROLES = ("pair", "supervisor", "library", "driver", "generator", "router")


def _role(cmd: str, client_pid: int, pid: int) -> str:
    for r in _ROLES:
        if f"cli {r}" in cmd:
            return r
    return "client" if pid == client_pid else "other"


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    hz = os.sysconf("SC_CLK_TCK")
    me = os.getpid()
    proc = subprocess.Popen(sys.argv[1:])
    last: dict[str, tuple[str, float]] = {}
    t0 = time.monotonic()
    while proc.poll() is None:
        for pid in os.listdir("/proc"):
            if not pid.isdigit() or int(pid) == me:
                continue
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
                if "python" not in cmd and "cdmp" not in cmd:
                    continue
                with open(f"/proc/{pid}/stat") as f:
                    stat = f.read()
            except (FileNotFoundError, ProcessLookupError, PermissionError):
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            last[pid] = (_role(cmd, proc.pid, int(pid)),
                         (int(fields[11]) + int(fields[12])) / hz)
        time.sleep(0.25)
    wall = time.monotonic() - t0
    cpu: collections.Counter[str] = collections.Counter()
    count: collections.Counter[str] = collections.Counter()
    for role, seconds in last.values():
        cpu[role] += seconds
        count[role] += 1
    total = sum(cpu.values())
    print(f"wall {wall:.1f} s, exit {proc.returncode}; CPU by role:", file=sys.stderr)
    for role, seconds in cpu.most_common():
        print(f"  {role:11s} {seconds:7.1f} s  {seconds / total:6.1%}  ({count[role]} "
              "processes)", file=sys.stderr)
    print(f"  total       {total:7.1f} s", file=sys.stderr)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())

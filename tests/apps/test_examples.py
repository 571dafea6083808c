"""The runnable scripts of ``examples/``, as CI runs them: each as ``python examples/NAME.py``
in a fresh process, from outside the repository (so it stands on the installed package); each
starts its own lockstep sim cell on a free port, must exit 0 and print what it shows."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

EXPECTED = {
    # the primitive ends near where the hand ended the demonstration
    "teach_learn_run.py": r"ended (\d+\.\d) mm from the taught end \(task_done\)",
    # the task finishes at the goal set while it ran, not at the taught one
    "goal_change.py": r"task done: ended (\d+\.\d) mm from the new goal",
    # decoded driver states, their robot time going forwards
    "watch_telemetry.py": r"watched 6 driver states",
}


def test_every_example_is_tested_and_short():
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert scripts == sorted(EXPECTED)
    for name in scripts:
        text = (EXAMPLES / name).read_text()
        assert len(text.splitlines()) < 80, name
        assert text.lstrip().startswith('"""'), f"{name} has no docstring"


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_runs_and_prints_what_it_shows(name, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "CDMP_BUS_PORT"}
    proc = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    m = re.search(EXPECTED[name], proc.stdout)
    assert m is not None, out[-3000:]
    if m.groups():  # a distance [mm]: the motion got there
        assert float(m.group(1)) < 10.0, m.group(0)
    if name == "watch_telemetry.py":
        times = [float(t) for t in re.findall(r"t +(\d+\.\d+) s", proc.stdout)]
        assert len(times) == 6 and times == sorted(times) and times[0] < times[-1], times

"""``cdmp demo`` (the README's main command) end to end: it must succeed and write its report."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.scenario


def test_demo_succeeds_and_writes_its_report(tmp_path):
    out = tmp_path / "report"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("CDMP_BUS_PORT", None)  # the demo picks its own free port
    proc = subprocess.run([sys.executable, "-m", "cdmp.apps.cli", "demo", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    report = (out / "report.md").read_text()
    assert "| task     | yes" in report and "| obstacle | yes" in report, report
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"task_tcp_path.png", "obstacle_signals.png"} <= set(pngs), pngs
    assert all((out / p).stat().st_size > 5000 for p in pngs)
    assert "collision detected" in log and "runner_collided" in report
    # the crate is run into, gently: it appears clear of the arm, and the collision is caught
    # by the coupling (a crate put on a link instead pressed 916 N, 601 N over 10 ms)
    m = re.search(r"peak ([0-9.]+) N \(([0-9.]+) N over 10 ms\)", report)
    assert m is not None, report
    assert float(m.group(2)) < 50.0, m.group(0)

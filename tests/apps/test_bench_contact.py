"""``cdmp bench contact``: its figures from a force log, and a tiny configuration of the
benchmark (a hard box on the path and the control run without one, one retreat policy, two
free runs) over the real processes in lockstep, through the command line. Checked: the JSON's
structure and that its figures are those of the simulator's contact log it carries (not the
contact targets: the benchmark asserts nothing)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from cdmp.apps import cli
from cdmp.apps.bench_contact import ALL_KINDS, RESULT_KEYS, figures

DT = 0.001


def test_figures_of_a_known_force_profile() -> None:
    t = DT * np.arange(1, 2001)
    f = np.zeros(t.size)
    f[500:700] = 12.0  # 0.2 s at 12 N
    f[600] = 112.0  # a 1 ms spike: barely moves the 10 ms mean
    f[-300:] = 0.5  # 0.5 N left while holding
    out = figures(t, f, DT, 5.0)
    assert out["contact_s"] == pytest.approx(0.2)
    assert out["peak_n"] == pytest.approx(112.0)
    assert out["peak_10ms_n"] == pytest.approx(12.0 + 100.0 / 10)
    assert out["impulse_ns"] == pytest.approx(0.2 * 12.0 + 0.1 + 0.3 * 0.5)
    assert out["left_n"] == pytest.approx(0.5)
    assert out["first_s"] == pytest.approx(t[500])
    none = figures(t, np.zeros(t.size), DT, 5.0)
    assert none["contact_s"] == none["impulse_ns"] == none["left_n"] == 0.0
    assert none["first_s"] is None
    assert figures(t[:0], f[:0], DT, 5.0)["contact_s"] == 0.0


def test_the_bench_is_a_cdmp_bench() -> None:
    assert cli.BENCHES["contact"][0] == "cdmp.apps.bench_contact"
    assert "none" in ALL_KINDS


@pytest.mark.scenario
def test_a_tiny_bench_reports_the_figures_of_its_contact_log() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "cdmp.apps.cli", "bench", "contact", "--json", "--log",
         "--kinds", "early-hard,none", "--policies", "phase", "--spaces", "joint",
         "--free-runs", "2", "--seed", "3"],
        capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    r = json.loads(done.stdout)
    assert set(RESULT_KEYS) <= set(r)
    assert r["free_runs"] == 2 and 0 <= r["false_collisions"] <= 2
    assert r["threshold_n"] > 0 and r["thesis_contact_s"] == 0.9
    cases = {c["kind"]: c for c in r["cases"]}
    assert set(cases) == {"early-hard", "none"} and len(r["cases"]) == 2
    thr = r["threshold_n"]
    for c in r["cases"]:
        assert c["space"] == "joint" and c["policy"] == "phase" and c["thesis_contact_s"] == 0.9
        log = c["log"]
        t, f, dt = np.array(log["t"]), np.array(log["force"]), log["dt"]
        assert t.size == c["rows"] > 1000  # the run and the hold, every physics step
        np.testing.assert_allclose(np.diff(t), dt, atol=1e-6)  # no step missing
        assert np.all(f >= 0.0)
        # the figures are the log's: the integral by the trapezoid rule, the time above the
        # threshold, the mean of the last 0.2 s, the largest 10 ms mean
        assert c["impulse_ns"] == pytest.approx(np.trapezoid(f, t), rel=0.02, abs=1e-3)
        assert c["contact_s"] == pytest.approx(dt * np.count_nonzero(f > thr))
        assert c["left_n"] == pytest.approx(f[t > t[-1] - 0.2].mean(), rel=0.02, abs=1e-6)
        ma = np.array([f[i:i + 10].mean() for i in range(f.size - 9)])
        assert c["peak_10ms_n"] == pytest.approx(ma.max())
        assert c["mode"] and c["generator"]
    free = cases["none"]
    assert free["placed"] == [] and free["contact_s"] == 0.0 and free["impulse_ns"] == 0.0
    assert free["clearance_m"] is None and free["contact_at"] is None
    assert free["step_done"]  # it reached its goal
    box = cases["early-hard"]
    assert box["placed"] == ["box"] and 0.1 <= box["at"] <= 0.8
    assert box["contact_at"] is not None and 0.0 <= box["contact_at"] <= 1.0
    assert box["impulse_ns"] > 0.0  # the arm ran into it
    assert box["clearance_m"] is not None and math.isfinite(box["clearance_m"])
    assert box["nearest"]
    assert box["clearances"] == {"box": box["clearance_m"]}  # each obstacle's: the one box
    assert free["clearances"] == {}
    # the worst figures are those of the cases with an obstacle
    assert r["worst_contact_s"] == box["contact_s"]
    assert r["worst_peak_10ms_n"] == box["peak_10ms_n"]
    assert r["worst_left_n"] == box["left_n"]
    assert r["worst_clearance_m"] == box["clearance_m"]


def test_reaches_are_drawn_again_past_unreachable_goals() -> None:
    """The bench's seeded reaches, as it draws them (``[seed, run]``, task then joint):
    seed 5's first task reach aims at a goal the IK cannot reach, which raised through the
    whole bench ('IK did not converge'); an unreachable goal or line is drawn again."""
    from cdmp.apps.contact_scenes import make_reach
    from cdmp.robot.kinematics import Kinematics

    kin = Kinematics.from_mjcf()
    for seed in (5, 6, 7):
        rng = np.random.default_rng([seed, 0])
        for space in ("task", "joint"):
            reach = make_reach(kin, rng, name=f"{space}-{seed}", space=space)
            assert 0.2 <= reach.length <= 0.36 and 2.0 <= reach.duration <= 3.0
            q = np.asarray(reach.body["Y"])[:, :7]
            assert np.isfinite(q).all() and np.abs(np.diff(q, axis=0)).max() <= 0.01


@pytest.mark.scenario
def test_a_case_replays_whatever_the_wall_clock_did_before_its_start(monkeypatch) -> None:
    """The same hand case, and the same second-box case, twice in one launch over the real
    processes, the second time with 0.2 s of wall time lost between its reset and its run: the
    same figures, to the last digit (the run starts at START_AT_S of robot time after its
    reset, with the sensor noise from the case's seed, and is judged over a window of robot
    time; the moving box and the second box are cues the simulator fires); a start_at the
    supervisor cannot take is refused by name."""
    import time

    from cdmp.apps import bench_contact as bc
    from cdmp.apps.cell import launch_config
    from cdmp.apps.contact_scenes import make_reach
    from cdmp.errors import SupervisorError
    from cdmp.robot.kinematics import Kinematics

    kin = Kinematics.from_mjcf()
    threshold = float(launch_config(None, lockstep=True).thresholds.collision_force)
    monkeypatch.setattr(bc, "START_AT_S", 6.0)  # room for the lost wall time up to ~20x
    scene = bc._scene

    def slower(*args):
        s = scene(*args)
        setup = s.setup

        def late(cell) -> None:
            time.sleep(0.2)
            setup(cell)

        s.setup = late
        return s

    runs = []
    with bc._Lab({}, lambda _: None) as lab:
        reach = make_reach(kin, np.random.default_rng([7, 0]), name="joint-reach-0",
                           space="joint")
        lab.learn(reach)
        ref = bc._reference(lab.cell, kin, reach)
        for spec in (bc.CaseSpec("joint", "retrace", "hand", 424242),
                     bc.CaseSpec("joint", "phase", "second", 515151)):
            monkeypatch.setattr(bc, "_scene", scene)
            first = bc._case(lab.cell, reach, ref, spec, threshold)
            monkeypatch.setattr(bc, "_scene", slower)
            runs.append((first, bc._case(lab.cell, reach, ref, spec, threshold)))
        with pytest.raises(SupervisorError, match="start_at"):
            lab.cell.run(primitive=reach.name, space="joint", start_at=-1.0)
    (hand, hand_again), (second, second_again) = runs
    assert hand["placed"] == ["hand"] and hand["collided"]  # it met the arm, a collision
    assert second["placed"] == ["box", "second"] and second["collided"]
    assert second["second_at"] is not None
    assert second["obstacles"]["second"]["impulse_ns"] > 0.0  # the retreat ran into it
    for first, again in runs:
        assert not first["start_late"] and not again["start_late"]
        assert not first["window_late"] and not again["window_late"]
        for key in ("contact_s", "peak_10ms_n", "impulse_ns", "left_n", "first_s", "at",
                    "contact_at", "second_at", "obstacles"):
            assert again.get(key) == first.get(key), (first["case"], key, first.get(key),
                                                       again.get(key))

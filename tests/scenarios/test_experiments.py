"""``cdmp experiments`` in its reduced form: each chapter-5 experiment over the real system
(lockstep MuJoCo driver with the burndy scene, generator, supervisor, library; real Zenoh on
loopback), asserting its headline figure against a physically justified bound.

One launched system is shared by the module (the experiments reset the robot between them);
5.8 closes it and launches its own system per task run, as ``cdmp experiments`` does.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from cdmp.apps.demo import launch_cell
from cdmp.apps.experiments import EXPERIMENTS, _module, goal_change, main
from cdmp.apps.experiments.common import THESIS, Lab

pytestmark = pytest.mark.scenario

RETREAT_FRACTION = {"phase": 0.03, "retrace": 0.15}
"""The least share of its forward path a 5.7 retreat backs out of (measured at 7 % and 36 %
on the 0.36 m reach with the thesis's latch; 6 % and 46 % with a release first)."""


class _Shared:
    def __init__(self, out, libdir) -> None:
        self.stack = contextlib.ExitStack()
        cell = self.stack.enter_context(launch_cell(library=libdir, say=print))
        self.lab = Lab(cell, out, quick=True, runs=1, seed=3, say=print, libdir=libdir)

    def close(self) -> None:
        self.lab.cell = None
        self.stack.close()


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    lib = tmp_path_factory.mktemp("library")
    s = _Shared(out, lib)
    try:
        yield s
    finally:
        s.close()


def _run(shared, key: str):
    lab = shared.lab
    if lab.cell is None:
        pytest.skip("the shared system was closed by an earlier test")
    res = lab.attempt(_module(key).run)  # one retry after a load-induced supervisor FAULT
    for f in res.figures:
        assert (lab.out / f).stat().st_size > 5000, f
    return res


def test_5_2_hand_guidance_follows_the_hand_with_a_light_force(shared):
    res = _run(shared, "5.2")
    forces = res.data["forces"]
    assert len(forces) == 2
    # the hand really moved the arm (it needs some force), no demonstration needing more
    # than the thesis's hardest (Table 5.3), and the arm followed the hand to its end
    assert all(f > 0.3 for f in forces), forces
    assert max(forces) < max(f for f, _ in THESIS["5.3"]), forces
    assert all(e < _module("5.2").END_MM for e in res.data["end_error_mm"]), res.data
    assert res.ok, res.checks
    assert res.verdict == "not comparable"  # the force follows the speed we chose


def test_5_3_learning_reproduces_the_demonstration(shared):
    res = _run(shared, "5.3")
    d = res.data
    # our defaults reproduce the demonstration within the measured regime's bounds (far under
    # the thesis's 0.0351 rad / 3.369 mm); the thesis's own parameters (K 50 overdamped by D
    # 80) still within 0.1 rad
    learning = _module("5.3")
    assert d["joint_rmse"] < learning.JOINT_RMSE, d
    assert d["cart_rmse_mm"] < learning.CART_RMSE_MM, d
    assert d["joint_rmse"] < d["joint_rmse_t54"] < 0.1, d
    assert res.ok, res.checks
    thesis_fit = d["fits"][next(iter(_module("5.3").PARAMETER_SETS))]
    assert (thesis_fit["regressor"], thesis_fit["orientation"]) == ("lwr", "components")
    assert (thesis_fit["k"], thesis_fit["d"], thesis_fit["n_kernels"]) == (50.0, 80.0, 50)


def test_5_4_goal_change_settles_and_online_change_has_no_acceleration_step(shared):
    res = _run(shared, "5.4")
    static = res.data["static"]
    assert [round(s["offset"], 3) for s in static] == [0.05, 0.0]
    for s in static:
        assert math.isfinite(s["settle_s"]) and s["settle_s"] < 20.0, s  # it converged
        assert s["final_err_mm"] < 2.0, s  # the DMP reached the moved goal
        assert s["step_done"], s  # the supervisor saw the robot within the step's threshold
        # and the compliant robot ended within it (and the hold's settling after it)
        assert s["robot_final_err_mm"] < goal_change.ROBOT_FINAL_MM, s
    moved = static[0]
    assert moved["err_x_T_mm"] > static[1]["err_x_T_mm"]  # a moved goal lags, as in Table 5.5
    on = res.data["online"]
    assert on["final_err_mm"] < 2.0 and on["step_done"], on
    # goal dynamics: the change mid-motion must not kick the setpoint. An instantaneous goal
    # jump would step the acceleration by K (1 - s) dg within one sample; goal dynamics
    # (alpha_g 10 /s) spread it over ~0.1 s, so one 10 ms sample sees a fraction of it
    d = res.data
    assert d["acc_jump_online"] < 0.3 * d["acc_step_equivalent"], d
    assert res.ok, res.checks
    # the thesis's own steps, as Table 5.5 (the DMP's prediction at T): a goal moved further
    # lags more at T
    ol = {round(r["offset"], 3): r["err_x_T_mm"] for r in d["open_loop"]}
    assert set(ol) == {0.4, 0.2, 0.0, -0.2, -0.4, 0.05}, ol
    assert ol[0.4] > ol[0.2] > ol[0.0] and ol[-0.4] > ol[-0.2] > ol[0.0], ol


def test_5_5_robot_guidance_phase_saturates_and_never_reverses(shared):
    res = _run(shared, "5.5")
    d = res.data
    assert d["max_phase_rise"] <= 1e-6, d  # the phase never went back
    assert d["min_alpha"] >= 0.0, d  # saturated at 0, never negative (unlike autonomous)
    assert d["advance_along"] > 0.1, d  # pushing along the path advanced the primitive
    assert d["advance_away"] < 0.5 * d["advance_along"], d
    assert d["peak_force_away"] > 5.0, d  # the impedance pulled back towards the path
    assert d["advance_rest"] > 0.02, d  # pushing along again resumed it


def test_5_6_half_stiffness_tracks_worse_than_normal(shared):
    res = _run(shared, "5.6")
    d = res.data
    assert d["half_norm"] > d["normal_norm"], d  # precision traded for compliance
    # no feed-forward: the joint impedance lags by about v 2 zeta / omega_n (~0.15 m/s x
    # ~0.3 s at 150 N m/rad on the arm's inertia), a few centimetres on this fast reach
    assert d["normal_norm"] < 50.0 and d["half_norm"] < 80.0, d  # [mm]
    assert max(d["half_joint_deg"]) < 5.0, d
    # slowed to the thesis's mean speed, the velocity lag shrinks with the speed
    assert d["slow_tau"] > 1.0 and d["slow_speed"] < 0.8 * d["speed"], d
    assert d["slow_norm"] < 0.8 * d["normal_norm"], d
    # with the model feed-forward, at the same stiffness: issue 13's < 1 mm per axis
    assert max(d["ff_mm"]["normal"]) < 1.0, d
    assert res.ok, res.checks


def test_5_7_collision_stops_and_retreats_with_both_policies(shared):
    res = _run(shared, "5.7")
    for policy in ("phase", "retrace"):
        r = res.data[policy]
        print(f"5.7 {policy}: backed {r.get('retreated', 0) * 1e3:.1f} mm "
              f"({r.get('retreat_fraction', 0):.1%}) of the "
              f"{r.get('forward_length', 0) * 1e3:.0f} mm path, at most "
              f"{r.get('path_deviation', 0) * 1e3:.2f} mm off it, "
              f"{r['box_clearance'] * 1e3:.2f} mm clear of the box ({r['box_nearest']}); "
              f"forward lag {r.get('forward_lag', 0) * 1e3:.1f} mm")
    for policy in ("phase", "retrace"):
        r = res.data[policy]
        assert r["collided"], r
        assert r["mode"] == "HOLD", r
        # the box appears in the way mid-motion, clear of the arm: it is run into, not
        # pushed through the arm (a box overlapping a link once pressed 877 N)
        assert r["box_at"] >= 0.3, r
        # met near the motion's end, the slowed phase creeps towards the crossing; the stall
        # rule (rate < 0.1 under contact for 0.25 s) ends the contact within about the
        # thesis's 0.9 s with a hand (measured 0.8-1.0 s), and the arm never presses hard
        assert r["contact_s"] < 1.5, r
        assert r["peak_force_10ms"] < 50.0, r
        assert r["force_end"] < 5.0, r  # free of the box when holding
        # it backed out along the path it came (whatever the reaction: the thesis's latch, a
        # release that leaves the contact first): the retreat's TCP positions stay within
        # twice the arm's lag behind its own DMP on the way in (the arm is within that lag of
        # its setpoints both ways, and a release moves the setpoint by at most its lead over
        # the blocked arm), and it gave back a part of the path (the phase retreat runs
        # retreat_time at the slowed phase rate, the retrace retreat_time of the executed path
        # at its own speed). Distance from the start is no measure: the reach curls back
        # near its end
        assert r["path_deviation"] < 2.0 * r["forward_lag"], r
        assert r["retreat_fraction"] > RETREAT_FRACTION[policy], r
        assert r["retreated"] > 0.010, r
        # and it ends clear of the box (issue 13: at least 5 mm)
        assert r["box_clearance"] > 0.005, r


def test_5_8_burndy_task_succeeds_at_a_random_connector_pose(shared):
    lab = shared.lab
    if lab.cell is None:
        pytest.skip("the shared system was closed")
    mod = _module("5.8")
    lab.attempt(mod.prepare)
    shared.close()  # the two runs below are the machine's two systems
    # two runs, each in its own launch, at once (cdmp experiments --jobs 2): the pool, the
    # slots and the ports of two cells launched from one process at the same time
    runs = Lab(None, lab.out, quick=True, runs=2, seed=3, say=print, libdir=lab.libdir,
               jobs=2)
    runs.cache = lab.cache
    res = mod.run(runs)
    assert res.data["runs"] == 2
    assert res.data["successes"] == 2, res.text
    for steps in res.data["steps"]:
        assert set(steps) == {"reach-object-vicinity", "go-down-extended-pose",
                              "turn-and-pull"}, steps
        assert all(0.5 < d < 60.0 for d in steps.values()), steps
    (a0, a1), (b0, b1) = res.data["spans"]  # [s]: both launched systems ran at once
    assert max(a0, b0) < min(a1, b1), res.data["spans"]
    # in the order of the seeded poses, whichever ended first
    rng = np.random.default_rng(3)
    want = [lab.cache["burndy_nominal"] + rng.uniform(-mod.SPREAD, mod.SPREAD, 3)
            for _ in range(2)]
    rows = [line for line in res.tables[0].splitlines() if line.startswith("| 1 ")
            or line.startswith("| 2 ")]
    for line, pos in zip(rows, want, strict=True):
        cells = [c.strip() for c in line.strip("|").split("|")]
        np.testing.assert_allclose([float(c) for c in cells[1:4]], pos * 1e3, atol=0.06)
    # the durations follow what was taught: the two free motions ran as long as their
    # demonstrations (measured 0.98x), turn-and-pull longer (measured 1.98x here, 2.05x and
    # 2.07x in two full runs; its cause is not established by this test)
    ratio = res.data["demo_ratio"]
    assert set(ratio) == set(steps), ratio
    assert all(0.9 < ratio[p] < 1.1 for p in ("reach-object-vicinity", "go-down-extended-pose")
               ), ratio
    assert 0.9 < ratio["turn-and-pull"] < 3.0, ratio
    # (a launch that faulted on the loaded machine and was relaunched is not a first launch)
    assert res.data["first_launch"] in (0, 1, 2) and res.data["successes"] == 2, res.data
    assert res.data["feedforward"] is False


def test_cli_refuses_an_unknown_experiment(tmp_path, capsys):
    from cdmp.errors import ConfigError

    assert set(EXPERIMENTS) == {"5.2", "5.3", "5.4", "5.5", "5.6", "5.7", "5.8"}
    with pytest.raises(ConfigError, match="unknown experiment"):
        main(["--only", "5.9", "--out", str(tmp_path)])
    with pytest.raises(ConfigError, match="--runs"):
        main(["--runs", "0", "--out", str(tmp_path)])
    assert not np.any([p.suffix == ".png" for p in tmp_path.iterdir()])

"""The "behaviour held" flags of ``cdmp experiments`` can say NO: each experiment's criteria,
fed a measurement that fails them, do not hold, and the report says NO (no system launched:
the criteria are pure functions of measured figures)."""

from __future__ import annotations

import math

import numpy as np

from cdmp.apps.experiments import (
    burndy_task,
    collision,
    goal_change,
    guidance,
    hand_force,
    learning,
    tracking,
)
from cdmp.apps.experiments.common import THESIS, Check, Result, write_report


def _held(checks: list[Check]) -> bool:
    return all(c.held for c in checks)


def test_a_check_holds_only_on_its_side_of_the_bound_and_never_on_nan():
    assert Check("x", 0.9, 1.0).held and not Check("x", 1.0, 1.0).held
    assert Check("x", 1.1, 1.0, above=True).held and not Check("x", 0.9, 1.0, above=True).held
    assert not Check("x", math.nan, 1.0).held and not Check("x", math.nan, 1.0, above=True).held
    assert "NOT HELD" in Check("x", 2.0, 1.0, "mm").line()


def test_5_2_says_no_when_the_arm_did_not_follow_the_hand_or_needed_too_much_force():
    good = [{"label": "a", "mean_tcp_force": 2.0, "end_error_mm": 3.0},
            {"label": "b", "mean_tcp_force": 4.0, "end_error_mm": 5.0}]
    assert _held(hand_force.checks(good))
    stuck = [good[0], {**good[1], "end_error_mm": 120.0}]  # the TCP stayed behind the hand
    assert not _held(hand_force.checks(stuck))
    hard = [good[0], {**good[1], "mean_tcp_force": 12.0}]  # above Table 5.3's hardest 10.2 N
    assert not _held(hand_force.checks(hard))


def test_5_2_says_no_when_a_demonstration_force_is_nan_wherever_it_is():
    good = [{"label": "a", "mean_tcp_force": 2.0, "end_error_mm": 3.0},
            {"label": "b", "mean_tcp_force": 4.0, "end_error_mm": 5.0}]
    for i in range(len(good)):  # Python's max would keep 4.0 for a NaN that is not first
        lost = [dict(d) for d in good]
        lost[i]["mean_tcp_force"] = math.nan
        cks = hand_force.checks(lost)
        assert not _held(cks), i
        assert math.isnan(cks[-1].value), cks[-1]


def test_5_3_says_no_when_the_reproduction_is_off_the_demonstration():
    good = {"joint": 1e-4, "cart_mm": 0.02, "end_mm": 0.1}  # about the measured regime
    assert _held(learning.checks(good))
    # off the measured regime yet within the thesis's 0.0351 rad / 3.369 mm: no longer held
    assert THESIS["5.4_joint_rmse"] > 5e-3 and THESIS["5.4_cart_rmse_mm"] > 0.5
    assert not _held(learning.checks({**good, "joint": 5e-3}))
    assert not _held(learning.checks({**good, "cart_mm": 0.5}))
    assert not _held(learning.checks({**good, "end_mm": 5.0}))  # stopped short of the goal


def _static(offset: float, **over) -> dict:
    return {"offset": offset, "step_done": True, "settle_s": 4.9, "final_err_mm": 0.5,
            "robot_final_err_mm": 1.5, **over}


def test_5_4_says_no_when_a_goal_is_not_reached_or_the_acceleration_steps():
    static = [_static(0.05), _static(0.0, final_err_mm=0.3)]
    online = {"final_err_mm": 0.8, "step_done": True}
    T = 5.06  # [s] the demonstration's duration
    assert _held(goal_change.checks(static, online, 0.5, 10.0, T))
    far = [{**static[0], "final_err_mm": 30.0}, static[1]]
    assert not _held(goal_change.checks(far, online, 0.5, 10.0, T))
    assert not _held(goal_change.checks(static, {**online, "final_err_mm": 9.0}, 0.5, 10.0, T))
    assert not _held(goal_change.checks(static, online, 6.0, 10.0, T))  # a step of 60 %


def test_5_4_says_no_when_a_run_timed_out_short_of_its_goal():
    """A run that timed out 3-9 mm from its goal: no step_done, the robot beyond the step's
    2 mm threshold; each of these alone says NO."""
    static = [_static(0.05), _static(0.0)]
    online = {"final_err_mm": 0.8, "step_done": True}
    T = 5.06
    for over in ({"step_done": False}, {"robot_final_err_mm": 3.0},
                 {"robot_final_err_mm": 9.0}, {"settle_s": T + 1.5},
                 {"settle_s": math.nan}):  # never within 1 mm
        cks = goal_change.checks([_static(0.05, **over), static[1]], online, 0.5, 10.0, T)
        assert not _held(cks), over
    assert not _held(goal_change.checks(static, {**online, "step_done": False}, 0.5, 10.0, T))


def test_5_5_says_no_when_the_phase_goes_back_or_alpha_turns_negative():
    assert _held(guidance.checks(0.0, 0.0, 0.3, 0.02))
    assert not _held(guidance.checks(1e-3, 0.0, 0.3, 0.02))
    assert not _held(guidance.checks(0.0, -0.2, 0.3, 0.02))


def test_5_5_says_no_when_pushing_away_does_not_stop_the_primitive():
    assert not _held(guidance.checks(0.0, 0.0, 0.3, 0.2))  # away 0.2 of along 0.3: > half
    assert not _held(guidance.checks(0.0, 0.0, 0.0, 0.0))  # pushing along did not advance it


def test_5_6_says_no_when_feed_forward_does_not_help_or_half_stiffness_tracks_better():
    off = {"normal": 30.0, "slow": 17.0, "half": 45.0}
    on = {"normal": 0.8, "slow": 0.5, "half": 1.1}
    assert _held(tracking.checks(off, on))
    assert not _held(tracking.checks(off, {**on, "slow": 20.0}))
    assert not _held(tracking.checks({**off, "half": 25.0}, on))


def test_5_7_says_no_when_the_collision_is_missed_or_the_arm_keeps_pressing():
    good = {"collided": True, "retreated": 0.021, "path_deviation": 0.03, "forward_lag": 0.02,
            "force_end": 0.5, "box_clearance": 0.008}
    assert _held(collision.checks({"phase": good, "retrace": good}))
    assert not _held(collision.checks({"phase": good, "retrace": {**good, "collided": False}}))
    assert not _held(collision.checks({"phase": {**good, "force_end": 7.0}, "retrace": good}))
    assert not _held(collision.checks({"phase": {**good, "retreated": 0.004}, "retrace": good}))
    off_path = {**good, "path_deviation": 0.05}  # beyond twice the 20 mm forward lag
    assert not _held(collision.checks({"phase": good, "retrace": off_path}))
    near = {**good, "box_clearance": 0.003}  # clear of the box, but under issue 13's 5 mm
    assert not _held(collision.checks({"phase": good, "retrace": near}))
    no_contact = {"collided": True, "box_clearance": 0.01}  # the contact figures missing
    assert not _held(collision.checks({"phase": no_contact}))


def test_5_8_verdict_weighs_the_success_rate_against_the_thesis_several_tries():
    assert _held(burndy_task.checks(3, 3)) and not _held(burndy_task.checks(2, 3))
    assert burndy_task.success_verdict(3, 3) == "beats"
    assert burndy_task.success_verdict(0, 3) == "misses"
    # one success in three launches is within what "several tries" allows: no verdict
    assert burndy_task.success_verdict(1, 3) == "not comparable"


def test_5_8_durations_are_judged_neutrally():
    tol = burndy_task.DURATION_TOL
    assert burndy_task.duration_verdict(41.0, 42.0) == "matches"
    assert burndy_task.duration_verdict(42.0 * (1 - 2 * tol), 42.0) == "shorter"
    assert burndy_task.duration_verdict(42.0 * (1 + 2 * tol), 42.0) == "longer"
    assert burndy_task.duration_verdict(1.0, 0.0) == "not comparable"


def test_the_report_says_no_and_lists_the_failed_criterion(tmp_path):
    cks = learning.checks({"joint": 1e-4, "cart_mm": 9.0, "end_mm": 0.1})
    res = Result("5.3", "learning", "h", "t", "misses", ok=_held(cks), checks=cks)
    summary = write_report(tmp_path, [res], quick=True, wall=1.0, runs=1, seed=0)
    assert "NO" in summary
    md = (tmp_path / "experiments.md").read_text()
    assert "Behaviour held: NO" in md and "NOT HELD: TCP position RMSE, our defaults" in md


def test_5_4_open_loop_prediction_lags_a_moved_goal_more_the_further_it_moves():
    from generator.learning import fit

    t = np.linspace(0.0, 2.0, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)  # a rest-to-rest reach of 0.3 m along X
    y = np.column_stack([0.4 + 0.3 * s, 0.1 * s, 0.5 - 0.1 * s])
    prim = fit(t, y, n_kernels=30, groups={"position": 3})
    rows = goal_change.open_loop(prim, (0.4, 0.2, 0.0))
    err = [r["err_x_T_mm"] for r in rows]
    assert err[0] > err[1] > err[2], err
    assert rows[0]["goal_x"] > rows[1]["goal_x"] and abs(rows[2]["goal_x"] - 0.7) < 1e-6


def test_the_lab_runs_at_most_jobs_systems_at_once_and_checks_jobs(tmp_path):
    """5.8's runs and the shared launch take a slot each: two holders meet (both slots held
    at once), a third cannot take one until a holder lets go; jobs out of range are refused."""
    import threading

    import pytest

    from cdmp.apps.experiments.common import MAX_JOBS, Lab, default_jobs
    from cdmp.errors import ConfigError

    lab = Lab(None, tmp_path, jobs=2)
    both = threading.Barrier(2, timeout=10)
    third: list[bool] = []

    def hold() -> None:
        with lab.slot():
            if both.wait() == 0:  # passes only with both slots held at once; one thread
                third.append(lab._slots.acquire(blocking=False))  # then tries a third
            both.wait()

    threads = [threading.Thread(target=hold) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(15)
    assert third == [False]
    assert lab._slots.acquire(blocking=False) and lab._slots.acquire(blocking=False)
    for bad in (0, MAX_JOBS + 1, 1.5, None, True):
        with pytest.raises(ConfigError):
            Lab(None, tmp_path, jobs=bad)
    assert 1 <= default_jobs() <= MAX_JOBS

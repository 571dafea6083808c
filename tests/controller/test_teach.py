"""Teaching: record DriverStates, build the demonstration, learn it into a primitive.

The demonstration is a minimum-jerk swing of the iiwa 14 with its TCP pose from the robot
model's forward kinematics (tests/controller/bench.py ``swing_states``)."""

from __future__ import annotations

import numpy as np
import pytest
from supervisor_bench import SWING, make_state, swing_states

from cdmp.errors import DmpError, SupervisorError
from controller.teach import DEMO_GROUPS, Recorder, build_demo, demo_arrays, learn
from generator import Primitive


def _recorded(states, **kw) -> Recorder:
    rec = Recorder(started_at=12.0, **kw)
    for st in states:
        rec.add(st)
    return rec


def test_recorder_keeps_states_in_robot_time_order(kinematics):
    states = swing_states(kinematics, seconds=1.0, still=0.0)
    rec = Recorder()
    assert [rec.add(st) for st in states[:3]] == [True, True, True]
    assert not rec.add(states[1])  # out of order
    assert not rec.add(states[2])  # duplicate
    for st in states[3:]:
        rec.add(st)
    t, y, force = rec.arrays()
    assert len(rec) == len(states) == t.size
    assert rec.duration == pytest.approx(1.0)
    np.testing.assert_allclose(y[:, :7], [st.q for st in states])
    np.testing.assert_allclose(y[:, 7:], [st.tcp_pose for st in states])
    assert force[len(states) // 2] == pytest.approx(3.0)


def test_recorder_grows_past_its_first_allocation():
    rec = Recorder()
    for i in range(5000):
        rec.add(make_state(seq=i, robot_time=i * 0.001, q=np.full(7, i * 1e-5)))
    t, y, _ = rec.arrays()
    assert len(rec) == 5000 and t[-1] == pytest.approx(4.999)
    assert y[4999, 0] == pytest.approx(0.04999)


def test_recorder_refuses_a_demonstration_longer_than_its_limit():
    rec = Recorder(max_seconds=1.0)
    rec.add(make_state(seq=0, robot_time=0.0))
    rec.add(make_state(seq=1, robot_time=1.0))
    with pytest.raises(SupervisorError, match="demonstration longer than 1.0 s") as e:
        rec.add(make_state(seq=2, robot_time=1.5))
    assert e.value.value == pytest.approx(1.5)
    assert len(rec) == 2


def test_build_demo_trims_the_still_ends_and_reports_the_force(kinematics):
    states = swing_states(kinematics, seconds=2.0, still=0.5, rate=200.0)
    body = build_demo(_recorded(states), label="swing")
    t, y = body["t"], body["Y"]
    assert t[0] == 0.0 and body["duration"] == pytest.approx(t[-1])
    # 0.5 s still at each end is cut to the motion (+ one sample each side); the first and
    # last millimetre of a minimum-jerk motion are slow enough to count as still
    assert 1.6 < body["duration"] < 2.01
    assert body["rate_hz"] == pytest.approx(200.0)
    assert body["mean_tcp_force"] == pytest.approx(3.0, abs=0.05)
    assert body["max_tcp_force"] == 3.0
    assert body["groups"] == DEMO_GROUPS and len(body["columns"]) == 14
    assert (body["label"], body["recorded_at"], body["source"]) == ("swing", 12.0,
                                                                   "hand_guidance")
    np.testing.assert_allclose(y[-1, :7] - y[0, :7], SWING, atol=2e-3)


def test_build_demo_makes_the_orientation_sign_continuous(kinematics):
    states = swing_states(kinematics, seconds=1.0, still=0.0)
    flipped = []
    for i, st in enumerate(states):  # every other sample with the antipodal quaternion
        pose = np.array(st.tcp_pose)
        if i % 2:
            pose[3:] = -pose[3:]
        flipped.append(make_state(seq=i, robot_time=st.robot_time, q=st.q, tcp_pose=pose))
    quat = build_demo(_recorded(flipped))["Y"][:, 10:14]
    assert np.all(np.sum(quat[1:] * quat[:-1], axis=1) > 0.99)


def test_build_demo_refuses_too_short_or_still_demonstrations(kinematics):
    with pytest.raises(SupervisorError, match="demonstration has 10 samples, at least 50"):
        build_demo(_recorded(swing_states(kinematics)[:10]))
    still = [make_state(seq=i, robot_time=i * 0.01) for i in range(100)]
    with pytest.raises(SupervisorError, match="the arm did not move"):
        build_demo(_recorded(still))


def test_demo_arrays_validates_a_library_body(swing_demo):
    t, y, groups = demo_arrays(swing_demo)
    assert y.shape == (t.size, 14) and groups == DEMO_GROUPS
    with pytest.raises(SupervisorError, match="not a demonstration body"):
        demo_arrays({"Y": [[1.0]]})
    with pytest.raises(SupervisorError, match=r"arrays disagree: t \(3,\), Y \(2, 14\)"):
        demo_arrays({"t": [0.0, 0.1, 0.2], "Y": np.zeros((2, 14))})


def test_learn_reproduces_the_demonstration(swing_demo):
    prim, report = learn(swing_demo, n_kernels=30)
    assert isinstance(prim, Primitive)
    assert report["n_kernels"] == 30 and report["n_samples"] == len(swing_demo["t"])
    assert report["duration"] == pytest.approx(swing_demo["duration"])
    assert report["dof_names"][:1] == ["joints.0"] and len(report["dof_names"]) == 14
    assert max(report["rmse"]) < 1e-3
    y = np.asarray(swing_demo["Y"])
    roll = prim.rollout()
    # the open-loop rollout ends at the demonstrated goal, joints [rad] and TCP [m]
    np.testing.assert_allclose(roll.y[-1, :10], y[-1, :10], atol=5e-3)
    np.testing.assert_allclose(prim.goal[:10], y[-1, :10], atol=1e-9)
    mid = len(roll.t) // 2
    i = int(np.argmin(np.abs(np.asarray(swing_demo["t"]) - roll.t[mid])))
    np.testing.assert_allclose(roll.y[mid, :7], y[i, :7], atol=5e-3)
    # its task-space part is the FK of the demonstrated joints: a primitive in either space
    back = Primitive.from_dict(prim.to_dict()).select("position", "quaternion")
    np.testing.assert_allclose(back.goal[:3], y[-1, 7:10], atol=1e-9)


def test_learn_passes_fit_parameters_and_refuses_bad_ones(swing_demo):
    _, coarse = learn(swing_demo, n_kernels=5)
    _, fine = learn(swing_demo, n_kernels=40)
    assert max(fine["rmse"]) < max(coarse["rmse"])
    with pytest.raises(DmpError, match="unknown regressor 'magic'"):
        learn(swing_demo, n_kernels=10, regressor="magic")

"""IiwaSim: the simulated iiwa 14 under joint impedance control (real MuJoCo, no mocks)."""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest

from cdmp.config import SensingConfig
from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from drivers.mujoco.hand import ScriptedHand
from drivers.mujoco.sim import IiwaSim

STIFF = np.array([300.0, 300.0, 300.0, 300.0, 300.0, 300.0, 300.0])
HAND_GUIDANCE = np.array([2.0, 2.0, 2.0, 2.0, 1.0, 0.5, 0.5])
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # tool z along world -z


@pytest.fixture
def sim() -> IiwaSim:
    """The exact sim: these tests judge the physics, so no sensor model on tau_ext / wrench."""
    with IiwaSim.load(sensing=SensingConfig(ideal=True)) as s:
        yield s


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_mjcf()


def run(sim: IiwaSim, q_des, steps: int, stiffness=STIFF, zeta=0.9, tau_ff=None) -> None:
    for _ in range(steps):
        sim.step(q_des, stiffness, zeta, tau_ff)


# ---------------------------------------------------------------------- model


def test_scene_loads_at_home(sim: IiwaSim) -> None:
    assert sim.timestep == pytest.approx(0.001)
    assert "home" in sim.keyframes
    np.testing.assert_allclose(sim.q, iiwa14.Q_HOME)
    np.testing.assert_array_equal(sim.qd, np.zeros(7))
    assert {"front", "side", "top"} <= set(sim.cameras)
    assert sim.obstacle_capacity["box"] >= 4 and sim.obstacle_capacity["cylinder"] >= 4
    pose = sim.tcp_pose
    assert pose.shape == (7,) and np.linalg.norm(pose[3:]) == pytest.approx(1.0)
    # The model carries the reference figures: joint ranges and torque limits.
    model = sim.model
    for i, name in enumerate(iiwa14.ARM_JOINTS):
        jnt = model.joint(name)
        np.testing.assert_allclose(jnt.range, [iiwa14.Q_MIN[i], iiwa14.Q_MAX[i]])
        np.testing.assert_allclose(
            model.jnt_actfrcrange[jnt.id], [-iiwa14.TAU_MAX[i], iiwa14.TAU_MAX[i]]
        )
    robot_mass = sum(model.body(b).mass[0] for b in iiwa14.ARM_BODIES)
    assert robot_mass == pytest.approx(30.61, abs=1e-6)


def test_arm_file_compiles_on_its_own() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(iiwa14.ARM_XML))
    assert model.nq == 9 and model.nu == 9  # 7 arm joints + 2 fingers
    assert model.opt.timestep == pytest.approx(0.001)
    assert model.key("home").qpos[:7] == pytest.approx(iiwa14.Q_HOME)


def test_tcp_pose_matches_pinocchio(sim: IiwaSim, kin: Kinematics) -> None:
    sim.reset(q=[0.3, 0.5, -0.4, -1.2, 0.6, 0.9, -0.7])
    pos, quat = kin.fk(sim.q)
    np.testing.assert_allclose(sim.tcp_pose[:3], pos, atol=1e-9)
    np.testing.assert_allclose(sim.tcp_pose[3:], quat, atol=1e-9)
    pos, quat = kin.fk(sim.q, "flange")
    np.testing.assert_allclose(sim.flange_pose, np.r_[pos, quat], atol=1e-9)


# ---------------------------------------------------------------------- impedance control


@pytest.mark.parametrize("stiffness", [STIFF, HAND_GUIDANCE], ids=["autonomous", "hand_guidance"])
def test_gravity_compensated_robot_holds_still(sim: IiwaSim, stiffness) -> None:
    q0 = np.array([0.2, 0.6, -0.3, -1.3, 0.4, 0.8, 0.1])
    sim.reset(q=q0)
    run(sim, q0, 2000, stiffness=stiffness)
    assert sim.time == pytest.approx(2.0)
    assert np.abs(sim.q - q0).max() < 1e-6
    assert np.abs(sim.qd).max() < 1e-5
    assert np.abs(sim.tau_ext).max() < 1e-6
    assert np.abs(sim.tau_measured).max() > 10.0  # it is holding its weight


def test_without_gravity_compensation_it_sags(sim: IiwaSim) -> None:
    """The hold test above can fail: cancelling g(q) with tau_ff makes the arm sag."""
    q0 = sim.q
    gravity = sim.tau_measured  # at rest the drives hold exactly g(q)
    run(sim, q0, 500, stiffness=HAND_GUIDANCE, tau_ff=-gravity)
    assert np.abs(sim.q - q0).max() > 0.05


@pytest.mark.parametrize(
    ("zeta", "max_overshoot", "min_overshoot"), [(0.7, 0.08, 0.005), (1.0, 0.01, -1.0)]
)
@pytest.mark.parametrize("joint", [1, 3, 5])
def test_step_response_settles_without_large_overshoot(
    sim: IiwaSim, joint: int, zeta: float, max_overshoot: float, min_overshoot: float
) -> None:
    q0 = sim.q
    q_des = q0.copy()
    q_des[joint] += 0.1
    trace = np.empty(1200)
    for i in range(trace.size):
        sim.step(q_des, STIFF, zeta)
        trace[i] = sim.q[joint]
    response = (trace - q0[joint]) / 0.1
    overshoot = response.max() - 1.0
    assert min_overshoot <= overshoot <= max_overshoot
    assert np.all(np.abs(response[1000:] - 1.0) < 0.02)  # settled to 2 % within 1 s
    others = [j for j in range(7) if j != joint]
    assert np.abs(sim.q[others] - q0[others]).max() < 5e-3


def test_damping_follows_the_joint_inertia(sim: IiwaSim) -> None:
    """Heavier joints get more damping: D_i = 2 zeta sqrt(K_i M_ii)."""
    q0 = sim.q
    sim.data.qvel[:7] = 0.1  # start moving, with q_des = q: only -D qd acts
    mujoco_forward(sim)
    g = sim.tau_measured.copy()
    sim.step(q0, STIFF, 1.0)
    tau_damping = sim.tau_measured - g
    m_diag = np.diag(full_inertia(sim))[:7]
    expected = -2.0 * 1.0 * np.sqrt(STIFF * m_diag) * 0.1
    np.testing.assert_allclose(tau_damping, expected, rtol=0.02, atol=0.02)


def mujoco_forward(sim: IiwaSim) -> None:
    import mujoco

    mujoco.mj_forward(sim.model, sim.data)


def full_inertia(sim: IiwaSim) -> np.ndarray:
    import mujoco

    dense = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, dense)
    return dense


def test_torque_is_clipped_to_the_iiwa_limits(sim: IiwaSim) -> None:
    q_des = sim.q + np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
    sim.step(q_des, iiwa14.STIFFNESS_MAX, 1.0)
    np.testing.assert_allclose(np.abs(sim.tau_measured), iiwa14.TAU_MAX)
    assert np.all(np.sign(sim.tau_measured) == np.sign(q_des - iiwa14.Q_HOME))
    sim.reset()
    sim.step(sim.q, STIFF, 0.9, tau_ff=np.full(7, -1e4))
    np.testing.assert_allclose(sim.tau_measured, -iiwa14.TAU_MAX)


def test_non_finite_command_is_refused_and_nothing_moves(sim: IiwaSim) -> None:
    q_bad = sim.q
    q_bad[2] = np.nan
    with pytest.raises(DriverError):
        sim.step(q_bad, STIFF, 0.9)
    with pytest.raises(DriverError):
        sim.step(sim.q, -STIFF, 0.9)
    assert sim.time == 0.0
    np.testing.assert_allclose(sim.q, iiwa14.Q_HOME)


# ---------------------------------------------------------------------- external forces


def test_tcp_wrench_shows_up_in_tau_ext_and_wrench_tcp(sim: IiwaSim, kin: Kinematics) -> None:
    wrench = np.array([12.0, -6.0, 20.0, 0.8, -0.5, 0.3])
    q0 = sim.q
    sim.apply_wrench("tcp", wrench, duration=1.5)
    run(sim, q0, 1000)
    assert sim.q[1] != pytest.approx(q0[1], abs=1e-3)  # the compliant arm yields
    np.testing.assert_allclose(sim.wrench_tcp, wrench, rtol=0.01, atol=0.02)
    jac = kin.jacobian(sim.q)
    np.testing.assert_allclose(sim.tau_ext, jac.T @ wrench, rtol=0.01, atol=0.05)
    run(sim, q0, 600)  # the push ended at t = 1.5 s
    assert np.abs(sim.tau_ext).max() < 1e-6
    assert np.abs(sim.wrench_tcp).max() < 1e-6


def test_push_on_a_link_only_loads_the_joints_before_it(sim: IiwaSim) -> None:
    sim.apply_wrench("link4", [0.0, 30.0, 0.0, 0.0, 0.0, 0.0], duration=None)
    run(sim, sim.q, 200)
    tau = sim.tau_ext
    assert np.abs(tau[:4]).max() > 5.0
    assert np.abs(tau[4:]).max() < 1e-6
    sim.clear_wrenches()
    run(sim, sim.q, 5)
    assert np.abs(sim.tau_ext).max() < 1e-6


def test_push_errors_list_the_valid_targets(sim: IiwaSim) -> None:
    with pytest.raises(SimError) as err:
        sim.apply_wrench("elbow", [1, 0, 0, 0, 0, 0], 0.1)
    assert "tcp" in err.value.allowed and "link7" in err.value.allowed
    with pytest.raises(SimError):
        sim.apply_wrench("tcp", [1, 0, 0], 0.1)
    with pytest.raises(SimError):
        sim.apply_wrench("tcp", [1, 0, 0, 0, 0, 0], -1.0)


# ---------------------------------------------------------------------- obstacles


def test_obstacles_add_move_remove(sim: IiwaSim) -> None:
    box = sim.add_obstacle("crate", shape="box", size=(0.1, 0.2, 0.05), pos=(0.6, -0.4, 0.05))
    assert box.shape == "box" and sim.obstacles["crate"].pos == (0.6, -0.4, 0.05)
    geom = sim.model.geom(sim._obstacles.geom("crate"))  # noqa: SLF001 - check the geometry
    np.testing.assert_allclose(geom.size, [0.1, 0.2, 0.05])
    np.testing.assert_allclose(sim.data.geom_xpos[geom.id], [0.6, -0.4, 0.05])
    sim.add_obstacle(
        "post", shape="cylinder", size=(0.04, 0.3), pos=(0.4, 0.5, 0.3), quat=(2, 0, 0, 0)
    )
    with pytest.raises(SimError):
        sim.add_obstacle("crate", shape="box", size=(0.1, 0.1, 0.1), pos=(0, 0, 0))
    with pytest.raises(SimError) as err:
        sim.add_obstacle("ball", shape="sphere", size=(0.1,), pos=(0, 0, 0))
    assert err.value.allowed == ("box", "cylinder")
    with pytest.raises(SimError):
        sim.add_obstacle("flat", shape="box", size=(0.1, 0.0, 0.1), pos=(0, 0, 0))

    moved = sim.move_obstacle("post", (0.45, 0.5, 0.3), (0.7071, 0.7071, 0, 0))
    assert moved.pos == (0.45, 0.5, 0.3)
    assert moved.quat == pytest.approx((0.70710678, 0.70710678, 0.0, 0.0))
    sim.remove_obstacle("crate")
    assert set(sim.obstacles) == {"post"}
    with pytest.raises(SimError) as err:
        sim.remove_obstacle("crate")
    assert err.value.allowed == ["post"]

    sim.reset()  # obstacles survive a reset unless asked
    assert set(sim.obstacles) == {"post"}
    sim.reset(clear_obstacles=True)
    assert sim.obstacles == {}

    capacity = sim.obstacle_capacity["box"]
    for i in range(capacity):
        sim.add_obstacle(f"b{i}", size=(0.02, 0.02, 0.02), pos=(1.0, 0.0, 0.02 + 0.05 * i))
    with pytest.raises(SimError):
        sim.add_obstacle("one_too_many", size=(0.02, 0.02, 0.02), pos=(1.0, 0.5, 0.02))


def test_obstacle_changes_are_cheap_and_keep_the_state(sim: IiwaSim) -> None:
    run(sim, sim.q + 0.05, 300)
    q, qd, t = sim.q, sim.qd, sim.time
    start = time.perf_counter()
    for i in range(20):
        sim.add_obstacle(f"o{i}", shape="box", size=(0.05, 0.05, 0.05), pos=(1.0, 0.4, 0.05))
        sim.move_obstacle(f"o{i}", (1.0, -0.4, 0.05))
        sim.remove_obstacle(f"o{i}")
    per_change = (time.perf_counter() - start) / 60
    assert per_change < 5e-3
    np.testing.assert_array_equal(sim.q, q)
    np.testing.assert_array_equal(sim.qd, qd)
    assert sim.time == t


@pytest.mark.parametrize("seed", [0, 1])
def test_a_gliding_obstacle_moves_at_its_speed_in_robot_time_and_stops_there(
        sim: IiwaSim, seed: int) -> None:
    rng = np.random.default_rng(seed)
    start = np.array([1.0, -0.4, 0.3]) + rng.uniform(-0.05, 0.05, 3)
    target = start + rng.uniform(-0.1, 0.1, 3)
    speed = float(rng.uniform(0.05, 0.5))
    sim.add_obstacle("hand", size=(0.03, 0.03, 0.03), pos=start)
    geom = sim._obstacles.geom("hand")  # noqa: SLF001 - where the physics has it
    assert sim.move_obstacle("hand", target, speed=speed).pos == pytest.approx(tuple(start))
    dist = float(np.linalg.norm(target - start))
    steps = int(0.5 * dist / speed / sim.timestep)
    run(sim, sim.q, steps)
    travelled = np.linalg.norm(sim.data.geom_xpos[geom] - start)
    assert travelled == pytest.approx(steps * sim.timestep * speed, abs=1e-9 + speed * 1e-3)
    line = (sim.data.geom_xpos[geom] - start) / travelled
    np.testing.assert_allclose(line, (target - start) / dist, atol=1e-9)
    assert sim.obstacles["hand"].pos == pytest.approx(tuple(sim.data.geom_xpos[geom]))
    assert sim.gliding_obstacles == ["hand"]
    run(sim, sim.q, steps + 10)  # past the end: it stops there
    np.testing.assert_allclose(sim.data.geom_xpos[geom], target, atol=1e-12)
    assert sim.gliding_obstacles == []
    run(sim, sim.q, 50)
    np.testing.assert_allclose(sim.data.geom_xpos[geom], target, atol=1e-12)
    # a new move replaces a glide in flight; a reset ends one where it is
    sim.move_obstacle("hand", start, speed=speed)
    run(sim, sim.q, 5)
    sim.move_obstacle("hand", target)
    np.testing.assert_allclose(sim.data.geom_xpos[geom], target, atol=1e-12)
    run(sim, sim.q, 20)
    np.testing.assert_allclose(sim.data.geom_xpos[geom], target, atol=1e-12)
    sim.move_obstacle("hand", start, speed=speed)
    run(sim, sim.q, 5)
    at = tuple(sim.data.geom_xpos[geom])
    sim.reset()
    run(sim, sim.q, 20)
    np.testing.assert_allclose(sim.data.geom_xpos[geom], at, atol=1e-12)


def _sweep(sim: IiwaSim, q0: np.ndarray, dq: np.ndarray, steps: int):
    """Command the arm from ``q0`` to ``q0 + dq`` linearly over ``steps`` steps; yields the
    step index after each step."""
    for k in range(steps):
        sim.step(q0 + dq * min(1.0, (k + 1) / steps), STIFF, 0.9)
        yield k


def _fired_at(sim: IiwaSim, name: str, q0: np.ndarray, dq: np.ndarray, steps: int):
    """Sweep the arm (:func:`_sweep`); the step at which cue ``name`` stopped waiting."""
    at = None
    for k in _sweep(sim, q0, dq, steps):
        if at is None and sim.obstacle_cues[name]["state"] != "waiting":
            at = k
    return at


@pytest.mark.parametrize("seed", [0, 1])
def test_a_cued_obstacle_appears_when_the_tcp_comes_near_and_glides_from_there(
        sim: IiwaSim, seed: int) -> None:
    """A cue fires in the physics step the TCP comes within its radius (the same step in a
    run again from a reset: robot time, not a client's polling), at the first start clear
    of the arm, and glides from there at its speed."""
    rng = np.random.default_rng(seed)
    q0 = sim.q.copy()
    dq = rng.uniform(-0.3, 0.3, 7)
    palm_id = sim.model.geom("palm_col").id
    tcps, palms = [], []
    for _ in _sweep(sim, q0, dq, 1500):
        tcps.append(sim.tcp_pose[:3].copy())
        palms.append(sim.data.geom_xpos[palm_id].copy())
    k_near = int(rng.integers(400, 1100))
    near = tcps[k_near]
    away = rng.normal(size=3)
    away /= np.linalg.norm(away)
    fired = []
    for _ in range(2):
        sim.reset(q0)
        run(sim, q0, 50)
        starts = [palms[k_near], near + away * 0.25]  # the first on the palm: not clear
        ends = [near + away * 0.2, near + away * 0.2]
        sim.cue_obstacle("hand", size=[0.02] * 3, near=near, radius=0.005, starts=starts,
                         ends=ends, speed=0.1, clearance=0.005)
        geom = sim._obstacles.geom("hand")  # noqa: SLF001 - where the physics has it
        parked = sim.data.geom_xpos[geom].copy()
        assert sim.obstacle_cues["hand"]["state"] == "waiting"
        t0, at = sim.time, None
        for k in _sweep(sim, q0, dq, 1500):
            report = sim.obstacle_cues["hand"]
            if report["state"] != "waiting" and at is None:
                at = k
                assert report["state"] == "placed" and report["start"] == 1
                assert report["clearance"] >= 0.005
                assert np.linalg.norm(np.asarray(report["tcp"]) - near) <= 0.005
                assert report["time"] == pytest.approx(sim.time, abs=1.5 * sim.timestep)
                start_t = report["time"]
            elif at is None:
                np.testing.assert_allclose(sim.data.geom_xpos[geom], parked)
        first = next(k for k in range(1500) if np.linalg.norm(tcps[k] - near) <= 0.005)
        assert at is not None and abs(at - first) <= 1  # the step the TCP came near
        travelled = np.linalg.norm(sim.data.geom_xpos[geom] - starts[1])
        assert travelled == pytest.approx(min(0.05, 0.1 * (sim.time - start_t)), abs=2e-4)
        fired.append((at, sim.time - t0))
        sim.remove_obstacle("hand")
    assert fired[0] == fired[1]  # the same step, run again


def test_a_cue_tries_its_candidates_as_the_tcp_reaches_each_point(sim: IiwaSim) -> None:
    """Candidates with points of their own along the TCP's way: one whose start is on the
    arm is passed over, and the next fires when the TCP reaches its point, not before."""
    q0 = sim.q.copy()
    dq = np.array([0.3, -0.2, 0.2, 0.3, -0.2, 0.3, 0.1])
    palm_id = sim.model.geom("palm_col").id
    tcps, palms = [], []
    for _ in _sweep(sim, q0, dq, 1200):
        tcps.append(sim.tcp_pose[:3].copy())
        palms.append(sim.data.geom_xpos[palm_id].copy())
    sim.reset(q0)
    run(sim, q0, 50)
    up = np.array([0.0, 0.0, 0.3])
    k1, k2 = 300, 800
    sim.cue_obstacle("crate", size=[0.02] * 3, near=[tcps[k1], tcps[k2]], radius=0.003,
                     starts=[palms[k1], tcps[k2] + up], ends=[palms[k1], tcps[k2] + up],
                     speed=1.0, clearance=0.005)
    at = _fired_at(sim, "crate", q0, dq, 1200)
    report = sim.obstacle_cues["crate"]
    assert report["state"] == "placed" and report["start"] == 1
    first = next(k for k in range(k1, 1200) if np.linalg.norm(tcps[k] - tcps[k2]) <= 0.003)
    assert first > k1 + 100 and abs(at - first) <= 1  # when the TCP came near the 2nd point
    np.testing.assert_allclose(sim.obstacles["crate"].pos, tcps[k2] + up, atol=1e-12)


def test_a_cue_point_the_tcp_goes_by_does_not_hold_up_the_next(sim: IiwaSim) -> None:
    """The first candidate's point lies 4 cm off the TCP's way (radius 1 cm: never reached);
    the second, on the way further along, fires when the TCP reaches it, as if the first
    had not been there (before, the cue waited for the first point for ever)."""
    q0 = sim.q.copy()
    dq = np.array([0.3, -0.2, 0.2, 0.3, -0.2, 0.3, 0.1])
    tcps = np.array([sim.tcp_pose[:3].copy() for _ in _sweep(sim, q0, dq, 1200)])
    k1, k2 = 300, 900
    off = np.cross(tcps[k1 + 5] - tcps[k1 - 5], [0.0, 0.0, 1.0])
    missed = tcps[k1] + 0.04 * off / np.linalg.norm(off)
    assert np.linalg.norm(tcps - missed, axis=1).min() > 0.01  # the TCP never reaches it
    up = np.array([0.0, 0.0, 0.3])
    sim.reset(q0)
    run(sim, q0, 50)
    sim.cue_obstacle("crate", size=[0.02] * 3, near=[missed, tcps[k2]], radius=0.01,
                     starts=[missed + up, tcps[k2] + up], ends=[missed + up, tcps[k2] + up],
                     speed=1.0)
    at = _fired_at(sim, "crate", q0, dq, 1200)
    report = sim.obstacle_cues["crate"]
    assert report["state"] == "placed" and report["start"] == 1
    first = next(k for k in range(1200) if np.linalg.norm(tcps[k] - tcps[k2]) <= 0.01)
    assert abs(at - first) <= 1
    np.testing.assert_allclose(sim.obstacles["crate"].pos, tcps[k2] + up, atol=1e-12)


def test_a_cue_across_a_path_fires_where_the_tcp_crosses_it_off_the_path(sim: IiwaSim) -> None:
    """With ``across`` the point is reached where the TCP, within the radius, crosses the
    plane through it normal to the direction: a TCP 2 cm off the planned path still
    triggers it, at that step; without ``across`` a 5 cm radius would fire 5 cm early."""
    q0 = sim.q.copy()
    dq = np.array([0.4, 0.2, -0.2, 0.3, 0.2, -0.3, 0.1])
    tcps = np.array([sim.tcp_pose[:3].copy() for _ in _sweep(sim, q0, dq, 1200)])
    k = 700
    tangent = tcps[k + 5] - tcps[k - 5]
    tangent /= np.linalg.norm(tangent)
    off = np.cross(tangent, [0.0, 0.0, 1.0])
    off *= 0.02 / np.linalg.norm(off)
    near = tcps[k] + off  # the plan, 2 cm beside where the arm goes
    start = tcps[k] + np.array([0.0, 0.0, 0.3])
    first = next(j for j in range(1200) if np.linalg.norm(tcps[j] - near) <= 0.05
                 and (tcps[j] - near) @ tangent >= 0.0)
    assert abs(first - k) <= 2
    sim.reset(q0)
    run(sim, q0, 50)
    sim.cue_obstacle("box", size=[0.02] * 3, near=near, radius=0.05, starts=[start],
                     ends=[start], speed=1.0, across=tangent)
    at = None
    for j in _sweep(sim, q0, dq, 1200):
        if at is None and sim.obstacle_cues["box"]["state"] != "waiting":
            at = j
    assert sim.obstacle_cues["box"]["state"] == "placed" and abs(at - first) <= 1


def test_a_cue_with_no_clear_start_stays_parked_and_a_reset_drops_one_waiting(
        sim: IiwaSim) -> None:
    tcp = sim.tcp_pose[:3].copy()
    palm = sim.data.geom_xpos[sim.model.geom("palm_col").id].copy()
    sim.cue_obstacle("hand", size=[0.03] * 3, near=tcp, radius=0.01, starts=[palm],
                     ends=[palm], speed=0.1, clearance=0.001)
    geom = sim._obstacles.geom("hand")  # noqa: SLF001
    parked = sim.data.geom_xpos[geom].copy()
    run(sim, sim.q, 5)
    report = sim.obstacle_cues["hand"]
    assert report["state"] == "refused" and "clear of the arm" in report["why"]
    np.testing.assert_allclose(sim.data.geom_xpos[geom], parked)
    assert np.abs(sim.tau_ext).max() < 1e-3  # it never touched the arm
    with pytest.raises(SimError, match="was refused"):  # parked, invisible: not movable
        sim.move_obstacle("hand", tcp + 0.3)
    np.testing.assert_allclose(sim.data.geom_xpos[geom], parked)
    sim.cue_obstacle("far", size=[0.03] * 3, near=tcp + 0.5, radius=0.01, starts=[tcp + 0.6],
                     ends=[tcp + 0.7], speed=0.1)
    run(sim, sim.q, 5)
    assert sim.obstacle_cues["far"]["state"] == "waiting"
    with pytest.raises(SimError, match="waits for the TCP"):  # parked: it cannot be moved
        sim.move_obstacle("far", tcp + 0.6)
    sim.reset()
    run(sim, sim.q, 5)
    assert sim.obstacle_cues["far"] == {"state": "dropped", "why": "the simulation was reset"}
    with pytest.raises(SimError, match="was dropped"):
        sim.move_obstacle("far", tcp + 0.6, speed=0.1)
    sim.remove_obstacle("far")  # then the name is free for a new one
    sim.add_obstacle("far", size=[0.03] * 3, pos=tcp + 0.6)
    assert sim.obstacles["far"].pos == pytest.approx(tuple(tcp + 0.6))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_cue_after_a_contact_fires_in_the_step_the_arm_presses_the_other_obstacle(
        sim: IiwaSim, seed: int) -> None:
    """A cue ``after`` an obstacle fires in the physics step whose true force on that one
    first exceeds ``after_force`` (the same step in a run again from a reset), at its first
    start clear of the arm (one inside the pressed wall, on the arm, is passed over); parked
    until then."""
    rng = np.random.default_rng(seed)
    q0 = sim.q.copy()
    dq = np.array([0.5, 0.3, 0.0, 0.4, 0.0, 0.0, 0.0]) * rng.choice([-1.0, 1.0], 7) * rng.uniform(
        0.8, 1.2, 7)
    palm_id = sim.model.geom("palm_col").id
    palms = [sim.data.geom_xpos[palm_id].copy() for _ in _sweep(sim, q0, dq, 1500)]
    k_hit = int(rng.integers(700, 1100))
    ahead = palms[k_hit + 20] - palms[k_hit - 20]
    wall = palms[k_hit] + 0.06 * ahead / np.linalg.norm(ahead)
    away = np.array([wall[0], wall[1], 0.0])
    up = wall + 0.4 * away / np.linalg.norm(away) + np.array([0.0, 0.0, 0.2])  # off the arm
    sim.reset(q0)
    sim.add_obstacle("wall", size=[0.02] * 3, pos=wall, time_constant=0.3)  # a soft one: ramps
    wall_geom = sim._obstacles.geom("wall")  # noqa: SLF001
    force = np.array([sim.contact_log.latest(wall_geom) for _ in _sweep(sim, q0, dq, 1500)])
    sim.remove_obstacle("wall")
    first = int(np.argmax(force > 0.0))
    assert force[first] > 0.0, "the sweep never met the wall"
    # a level the force crosses some steps after the first touch: the cue must wait for it
    touch = float(force[first] + rng.uniform(0.3, 0.7) * (force[first:first + 30].max()
                                                           - force[first]))
    fired = []
    for _ in range(2):
        sim.reset(q0)
        sim.add_obstacle("wall", size=[0.02] * 3, pos=wall, time_constant=0.3)
        sim.cue_obstacle("second", size=[0.03] * 3, starts=[wall, up], ends=[wall, up],
                         speed=1.0, clearance=0.005, after="wall", after_force=touch)
        geom, wall_geom = sim._obstacles.geom("second"), sim._obstacles.geom("wall")  # noqa: SLF001
        parked = sim.data.geom_xpos[geom].copy()
        pressed = at = None
        for k in _sweep(sim, q0, dq, 1500):
            if pressed is None and sim.contact_log.latest(wall_geom) > touch:
                pressed = k
            if at is None and sim.obstacle_cues["second"]["state"] != "waiting":
                at = k
            if at is None:
                np.testing.assert_allclose(sim.data.geom_xpos[geom], parked)
        report = sim.obstacle_cues["second"]
        assert pressed is not None, "the sweep never pressed the wall"
        assert at == pressed > first  # the very step, not the first touch
        assert report["state"] == "placed" and report["start"] == 1, report
        assert report["clearance"] >= 0.005
        np.testing.assert_allclose(sim.obstacles["second"].pos, up, atol=1e-12)
        fired.append((at, report["time"]))
        sim.remove_obstacle("second")
        sim.remove_obstacle("wall")
    assert fired[0] == fired[1]


def test_a_cue_after_a_contact_that_never_comes_waits_and_is_refused_when_that_goes(
        sim: IiwaSim) -> None:
    tcp = sim.tcp_pose[:3].copy()
    sim.add_obstacle("wall", size=[0.02] * 3, pos=tcp + [0.0, 0.0, 0.5])
    sim.cue_obstacle("second", size=[0.02] * 3, starts=[tcp + 0.4], ends=[tcp + 0.4],
                     speed=1.0, after="wall", after_force=1.0)
    run(sim, sim.q, 20)
    assert sim.obstacle_cues["second"] == {"state": "waiting"}
    sim.remove_obstacle("wall")
    report = sim.obstacle_cues["second"]
    assert report["state"] == "refused" and "'wall' it waited on was removed" in report["why"]
    sim.add_obstacle("wall", size=[0.02] * 3, pos=tcp + [0.0, 0.0, 0.5])  # its slot again
    run(sim, sim.q, 5)
    assert sim.obstacle_cues["second"]["state"] == "refused"
    with pytest.raises(SimError, match="was refused"):
        sim.move_obstacle("second", tcp + 0.4)


@pytest.mark.parametrize("bad", [
    {"after": "nowhere"}, {"after": "second"}, {"after": 3}, {"after_force": -1.0},
    {"after_force": math.nan}, {"after_force": True}, {"after_force": 1e5},
    {"after_force": "5"}, {"near": [0.5, 0.0, 0.5]}, {"radius": 0.01},
    {"across": [1.0, 0.0, 0.0]}, {"after": None},
])
def test_a_bad_cue_after_a_contact_is_refused_and_leaves_no_obstacle(sim: IiwaSim, bad) -> None:
    sim.add_obstacle("wall", size=[0.02] * 3, pos=[0.5, 0.3, 0.6])
    args = {"size": [0.02] * 3, "starts": [[0.5, 0.2, 0.5]], "ends": [[0.5, 0.2, 0.5]],
            "speed": 0.1, "after": "wall", "after_force": 5.0} | bad
    with pytest.raises(SimError):
        sim.cue_obstacle("second", **args)
    assert "second" not in sim.obstacles and "second" not in sim.obstacle_cues
    assert list(sim.obstacles) == ["wall"]


def test_a_cue_after_an_obstacle_that_is_itself_a_waiting_cue_is_refused(sim: IiwaSim) -> None:
    """The pressed obstacle must be in the scene: a cue still parked (waiting, or refused) is
    never pressed, so a cue after it would wait for ever."""
    tcp = sim.tcp_pose[:3].copy()
    sim.cue_obstacle("hand", size=[0.02] * 3, near=tcp + 0.5, radius=0.01, starts=[tcp + 0.6],
                     ends=[tcp + 0.6], speed=0.1)
    with pytest.raises(SimError, match="a cue that is waiting"):
        sim.cue_obstacle("second", size=[0.02] * 3, starts=[tcp + 0.4], ends=[tcp + 0.4],
                         speed=1.0, after="hand")
    assert "second" not in sim.obstacles and "second" not in sim.obstacle_cues


def test_a_cued_obstacle_keeps_its_softness(sim: IiwaSim) -> None:
    """A cue's time constant is the obstacle's once it appears (parking resets a slot's)."""
    tcp = sim.tcp_pose[:3].copy()
    start = tcp + np.array([0.0, 0.0, 0.3])
    sim.cue_obstacle("soft", size=[0.02] * 3, near=tcp, radius=0.01, starts=[start],
                     ends=[start], speed=0.1, time_constant=0.1)
    geom = sim._obstacles.geom("soft")  # noqa: SLF001
    run(sim, sim.q, 3)
    assert sim.obstacle_cues["soft"]["state"] == "placed"
    np.testing.assert_allclose(sim.model.geom_solref[geom], (0.1, 1.0))


@pytest.mark.parametrize("bad", [
    {"radius": 0.0}, {"radius": math.nan}, {"radius": True}, {"clearance": -0.1},
    {"starts": [[0.5, 0.0, 0.5]] * 2}, {"starts": []}, {"ends": [[0.5, 0.0, math.nan]]},
    {"starts": [[0.5, 0.0, 0.5]] * 33, "ends": [[0.5, 0.0, 0.5]] * 33}, {"speed": 0.0},
    {"speed": 5.0}, {"force_limit": -1.0}, {"near": [0.5, 0.0]},
    {"near": [[0.5, 0.0, 0.5]] * 2}, {"speed": None}, {"across": [0.0, 0.0, 0.0]},
    {"across": [1.0, 0.0, math.nan]}, {"across": [[1.0, 0.0, 0.0]] * 2},
    {"after_force": 5.0}, {"after_force": "x"}, {"after_force": True}, {"near": None},
])
def test_a_bad_cue_is_refused_and_leaves_no_obstacle(sim: IiwaSim, bad) -> None:
    args = {"size": [0.02] * 3, "near": [0.5, 0.0, 0.5], "radius": 0.01,
            "starts": [[0.5, 0.2, 0.5]], "ends": [[0.5, 0.1, 0.5]], "speed": 0.1} | bad
    with pytest.raises(SimError):
        sim.cue_obstacle("hand", **args)
    assert "hand" not in sim.obstacles and "hand" not in sim.obstacle_cues


def test_a_gliding_obstacle_pushes_into_the_arm(sim: IiwaSim) -> None:
    palm = sim.data.geom_xpos[sim.model.geom("palm_col").id].copy()
    sim.add_obstacle("hand", size=(0.04, 0.04, 0.04), pos=palm + (0.3, 0.0, 0.0))
    q, x0 = sim.q, sim.tcp_pose[0]
    run(sim, q, 200)
    assert np.abs(sim.tau_ext).max() < 1e-3
    sim.move_obstacle("hand", palm + (0.05, 0.0, 0.0), speed=0.2)  # 2 cm into the palm
    force = []
    for _ in range(1500):
        sim.step(q, HAND_GUIDANCE * 10, 0.9)
        force.append(sim.wrench_tcp[0])
    assert min(force) < -5.0  # pushed along -x, the way the hand moves
    assert sim.tcp_pose[0] < x0 - 0.005  # and the compliant arm gave way


@pytest.mark.parametrize("limit", [8.0, 25.0])
def test_a_glide_with_a_force_limit_pushes_with_at_most_that_force(sim: IiwaSim, limit) -> None:
    palm = sim.data.geom_xpos[sim.model.geom("palm_col").id].copy()
    q = sim.q
    peaks = {}
    for name, force_limit in (("limited", limit), ("ram", None)):
        sim.reset(q, clear_obstacles=True)
        sim.add_obstacle(name, size=(0.04, 0.04, 0.04), pos=palm + (0.2, 0.0, 0.0))
        geom = sim._obstacles.geom(name)  # noqa: SLF001 - where the physics has it
        target = palm + (0.03, 0.0, 0.0)  # 3 cm into the palm: the arm (stiff) holds it off
        sim.move_obstacle(name, target, speed=0.1, force_limit=force_limit)
        force = []
        for _ in range(2500):
            sim.step(q, STIFF, 0.9)
            force.append(sim.contact_log.latest(geom))
        peaks[name] = max(force)
        if force_limit is not None:
            assert np.mean(force[-500:]) > 0.5 * limit  # it still pushes...
            assert sim.data.geom_xpos[geom][0] > target[0] + 0.005  # ...held off the target
    print(f"glide into a stiff arm: peak {peaks['limited']:.1f} N at a {limit:g} N limit, "
          f"{peaks['ram']:.1f} N with none")
    assert peaks["limited"] < limit * 1.5 + 2.0, peaks  # a step past the limit at the most
    assert peaks["ram"] > 2.0 * peaks["limited"], peaks
    sim.add_obstacle("x", size=(0.03, 0.03, 0.03), pos=(1.0, -0.4, 0.3))
    for bad in (0.0, -5.0, 2000.0, float("nan"), True, "hard"):
        with pytest.raises(SimError, match="force_limit"):
            sim.move_obstacle("x", (1.0, -0.3, 0.3), speed=0.1, force_limit=bad)
    with pytest.raises(SimError, match="give 'speed'"):
        sim.move_obstacle("x", (1.0, -0.3, 0.3), force_limit=10.0)


@pytest.mark.parametrize("speed", [0.0, -0.1, 2.5, float("nan"), "fast", True])
def test_a_glide_with_a_bad_speed_or_a_new_orientation_is_refused(sim: IiwaSim, speed) -> None:
    sim.add_obstacle("hand", size=(0.03, 0.03, 0.03), pos=(1.0, -0.4, 0.3))
    with pytest.raises(SimError, match="speed"):
        sim.move_obstacle("hand", (1.0, -0.3, 0.3), speed=speed)
    with pytest.raises(SimError, match="keeps its orientation"):
        sim.move_obstacle("hand", (1.0, -0.3, 0.3), (0.0, 1.0, 0.0, 0.0), speed=0.1)
    run(sim, sim.q, 10)
    assert sim.obstacles["hand"].pos == (1.0, -0.4, 0.3)
    # a refused move leaves a glide in flight going; the glide keeps its own target
    target = np.array([1.0, -0.3, 0.3])
    sim.move_obstacle("hand", target, speed=0.1)
    target[:] = 0.0
    run(sim, sim.q, 10)
    for bad in ({"speed": speed}, {"quat": (0.0, 0.0, 0.0, 0.0)}):
        with pytest.raises(SimError):
            sim.move_obstacle("hand", (1.0, 0.0, 0.3), **bad)
    run(sim, sim.q, 1000)
    assert sim.obstacles["hand"].pos == pytest.approx((1.0, -0.3, 0.3), abs=1e-12)


@pytest.mark.parametrize(
    ("shape", "size"), [("box", (0.12, 0.12, 0.02)), ("cylinder", (0.12, 0.02))]
)
def test_contact_with_an_obstacle_produces_tau_ext(sim: IiwaSim, shape: str, size) -> None:
    tcp = sim.tcp_pose[:3]
    sim.add_obstacle("plate", shape=shape, size=size, pos=(tcp[0], tcp[1], tcp[2] - 0.07))
    q_des = sim.q
    q_des[1] += 0.15  # lean forward: the gripper presses down on the plate
    run(sim, q_des, 1500)
    assert np.abs(sim.tau_ext).max() > 5.0
    assert sim.wrench_tcp[2] > 5.0  # the plate pushes the robot up
    assert sim.tcp_pose[2] > tcp[2] - 0.07  # and stops it
    sim.move_obstacle("plate", (tcp[0], tcp[1] + 1.5, tcp[2]))
    run(sim, q_des, 1500)
    assert np.abs(sim.tau_ext).max() < 1e-3


def test_a_soft_obstacle_gives_way_and_its_slot_is_hard_again_after_removal(sim: IiwaSim) -> None:
    tcp = sim.tcp_pose[:3]
    q0 = sim.q
    q_des = q0.copy()
    q_des[1] += 0.15  # lean forward: the gripper presses down on the plate
    pos = (tcp[0], tcp[1], tcp[2] - 0.07)
    sunk = {}
    for tc in (None, 0.15):
        sim.reset(q0)
        sim.add_obstacle("plate", size=(0.12, 0.12, 0.02), pos=pos, time_constant=tc)
        run(sim, q_des, 1500)
        assert sim.wrench_tcp[2] > 5.0  # pressed on either way
        sunk[tc] = float(sim.tcp_pose[2])
        slot = sim._obstacles.geom("plate")  # noqa: SLF001 - check the contact parameters
        sim.remove_obstacle("plate")
        assert sim.model.geom_solref[slot][0] == pytest.approx(0.02)  # the default is back
    assert sunk[0.15] < sunk[None] - 0.002  # the soft plate lets the gripper sink further
    for bad in (0.0, 1.0, float("nan"), "soft"):
        with pytest.raises(SimError):
            sim.add_obstacle("plate", size=(0.1, 0.1, 0.1), pos=pos, time_constant=bad)
    assert sim.obstacles == {}


def test_clearance_is_the_distance_from_the_obstacle_to_the_nearest_link(sim: IiwaSim) -> None:
    tcp = sim.tcp_pose[:3]
    sim.add_obstacle("plate", size=(0.12, 0.12, 0.02), pos=(tcp[0], tcp[1], tcp[2] - 0.3))
    far, geom = sim.clearance("plate")
    assert 0.15 < far < 0.3 and geom  # below the gripper, well clear of it
    sim.move_obstacle("plate", (tcp[0], tcp[1], tcp[2] - 0.2))
    nearer, _ = sim.clearance("plate")
    assert nearer == pytest.approx(far - 0.1, abs=0.01)  # distance, not a yes/no
    sim.move_obstacle("plate", tuple(tcp))  # through the gripper: negative, overlapping
    inside, geom = sim.clearance("plate")
    assert inside < 0.0 and ("finger" in geom or "palm" in geom or "link7" in geom), geom
    sim.move_obstacle("plate", (tcp[0] + 3.0, tcp[1], tcp[2]))
    assert sim.clearance("plate", distmax=0.5)[0] == 0.5  # beyond distmax: capped
    with pytest.raises(SimError):
        sim.clearance("nothing")


# ---------------------------------------------------------------------- gripper


def test_gripper_opens_and_closes(sim: IiwaSim) -> None:
    assert sim.gripper_opening == pytest.approx(0.08, abs=1e-6)
    sim.set_gripper("close")
    run(sim, sim.q, 300)
    assert sim.gripper_opening < 1e-3
    sim.set_gripper(0.03)
    run(sim, sim.q, 300)
    assert sim.gripper_opening == pytest.approx(0.03, abs=1e-3)
    sim.set_gripper("open")
    run(sim, sim.q, 300)
    assert sim.gripper_opening == pytest.approx(0.08, abs=1e-3)
    with pytest.raises(SimError):
        sim.set_gripper("squeeze")
    with pytest.raises(SimError):
        sim.set_gripper(0.2)


@pytest.mark.parametrize("weld", [True, False], ids=["weld_grasp", "friction_grasp"])
def test_grasp_lifts_the_block_and_its_weight_shows_in_the_wrench(
    sim: IiwaSim, kin: Kinematics, weld: bool
) -> None:
    block = sim.model.body("block").id
    q_grasp, _ = kin.ik(kin.q_home, sim.data.xpos[block] + [0.0, 0.0, 0.025], DOWN)
    sim.reset(q=q_grasp)
    run(sim, q_grasp, 100)
    if weld:
        sim.grasp("block")
        assert sim.grasped == "block"
    else:
        sim.set_gripper("close")
    run(sim, q_grasp, 300)
    assert 0.045 < sim.gripper_opening < 0.05  # fingers on the 50 mm block
    q_lift = q_grasp.copy()
    q_lift[1] -= 0.3
    for i in range(1500):
        sim.step(q_grasp + min(1.0, i / 1000) * (q_lift - q_grasp), STIFF, 0.9)
    z_block = sim.data.xpos[block][2]
    assert z_block > 0.15
    assert sim.tcp_pose[2] - z_block == pytest.approx(0.025, abs=0.01)
    assert sim.wrench_tcp[2] == pytest.approx(-0.2 * 9.81, abs=0.05)  # 0.2 kg hanging on it
    sim.release()
    run(sim, q_lift, 800)
    assert sim.data.xpos[block][2] < 0.03
    assert sim.grasped is None


def test_grasp_refuses_far_or_unknown_bodies(sim: IiwaSim) -> None:
    with pytest.raises(SimError):
        sim.grasp("block")  # 0.4 m away at home
    with pytest.raises(SimError) as err:
        sim.grasp("table")
    assert err.value.allowed == ["block"]


# ---------------------------------------------------------------------- reset


def test_reset_to_keyframe_or_joint_vector(sim: IiwaSim) -> None:
    run(sim, sim.q + 0.1, 200)
    q = np.array([0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.7])
    sim.reset(q=q)
    np.testing.assert_allclose(sim.q, q)
    assert sim.time == 0.0 and np.all(sim.qd == 0.0)
    sim.reset()
    np.testing.assert_allclose(sim.q, iiwa14.Q_HOME)
    with pytest.raises(SimError) as err:
        sim.reset(keyframe="park")
    assert err.value.allowed == ["home"]
    with pytest.raises(SimError):
        sim.reset(q=[0.0, 2.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(SimError):
        sim.reset(q=[0.0, 0.0])


# ---------------------------------------------------------------------- the scripted hand


def _rotvec_world(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vector of q_ref q^-1 (the shortest way), written out independently of MuJoCo."""
    w1, x1, y1, z1 = q_ref
    w2, x2, y2, z2 = q * np.array([1.0, -1.0, -1.0, -1.0])
    e = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                  w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    if e[0] < 0:
        e = -e
    n = np.linalg.norm(e[1:])
    return 2.0 * np.arctan2(n, e[0]) * e[1:] / n


@pytest.mark.parametrize("turn", [0.3, -2.5, 4.0])  # small, large, past pi: the other way
def test_hand_torque_turns_the_tcp_towards_the_reference(sim: IiwaSim, turn: float) -> None:
    pose = sim.tcp_pose
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    turn_q = np.array([np.cos(turn / 2), *(np.sin(turn / 2) * axis)])
    q_ref = np.zeros(4)
    mujoco.mju_mulQuat(q_ref, turn_q, pose[3:])  # the reference: the TCP turned in the world
    row = [*pose[:3], *q_ref]
    hand = ScriptedHand(sim)
    hand.start([[0.0, *row], [1.0, *row]], kp=0.0, kd=0.0, kr=1.0, dr=0.0, max_torque=100.0)
    hand.update()
    push = sim._pushes.active[-1]  # noqa: SLF001 - the hand's push
    np.testing.assert_allclose(push.torque, _rotvec_world(q_ref, pose[3:]), atol=1e-9)
    expected = turn if abs(turn) <= np.pi else turn - np.sign(turn) * 2 * np.pi
    assert np.linalg.norm(push.torque) == pytest.approx(abs(expected), abs=1e-9)
    np.testing.assert_allclose(push.force, 0.0, atol=1e-9)
    hand.stop()
    assert not sim._pushes.active  # noqa: SLF001


# ---------------------------------------------------------------------- rendering, cost


def png_pixels(png: bytes) -> np.ndarray:
    """A PNG's RGB pixels, 0..255, shape (H, W, 3), read by matplotlib (an independent reader)."""
    image = pytest.importorskip("matplotlib.image").imread(io.BytesIO(png), format="png")
    return np.round(image[..., :3] * 255).astype(int)


def test_render_png(sim: IiwaSim, tmp_path) -> None:
    path = tmp_path / "front.png"
    try:
        png = sim.render_png(path, camera="front", width=320, height=240)
    except SimError as exc:
        if "OpenGL backend" in exc.message:
            pytest.skip(exc.message)
        raise
    assert path.read_bytes() == png
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    pixels = png_pixels(png)
    assert pixels.shape == (240, 320, 3)
    assert pixels.std() > 10.0  # a picture, not a blank frame
    again = png_pixels(sim.render_png(camera="front", width=320, height=240))
    assert np.array_equal(again, pixels)  # the renderer is kept and renders the same scene
    with pytest.raises(SimError) as err:
        sim.render_png(camera="ceiling")
    assert "front" in err.value.allowed


_NO_BACKEND = """
from cdmp.errors import SimError
from drivers.mujoco.sim import IiwaSim
for attempt in range(2):
    with IiwaSim.load() as sim:
        try:
            sim.render_png(camera="front", width=64, height=64)
        except SimError as exc:
            print("refused:", exc.message.split(" (")[0])
"""


def test_a_missing_gl_backend_is_a_sim_error_every_time_not_a_crash() -> None:
    """GLFW without a display: each snapshot is refused with a SimError (MuJoCo would abort the
    process if a renderer were made again after its GL context failed once)."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    out = subprocess.run([sys.executable, "-c", _NO_BACKEND], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    refused = "refused: no usable OpenGL backend for offscreen rendering"
    assert out.stdout.splitlines() == [refused, refused]


def test_step_cost_is_well_under_a_millisecond(sim: IiwaSim) -> None:
    q = sim.q
    run(sim, q, 200)  # warm up
    n = 2000
    start = time.perf_counter()
    for _ in range(n):
        sim.step(q, STIFF, 0.9)
        sim.state()
    per_step = (time.perf_counter() - start) / n
    print(f"IiwaSim.step + state(): {per_step * 1e6:.1f} us")
    assert per_step < 500e-6


def test_the_tcp_wrench_solve_agrees_with_a_general_solve_at_random_and_singular_poses(
        sim: IiwaSim) -> None:
    """The wrench estimate solves (J J^T + 1e-6 I) w = J tau_ext by MuJoCo's Cholesky; a
    general solve of the same system (numpy) agrees to 1e-9 relative, at random poses and
    at the stretched-out singularities (q = 0, the elbow straight)."""
    rng = np.random.default_rng(5)
    lo, hi = sim.model.jnt_range[:7, 0] * 0.9, sim.model.jnt_range[:7, 1] * 0.9
    poses = [np.zeros(7), np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0])]
    poses += [rng.uniform(lo, hi) for _ in range(40)]
    for q in poses:
        sim.reset(q)
        sim.apply_wrench("tcp", rng.uniform(-20, 20, 6), duration=None)
        run(sim, q, 5)
        got = sim.wrench_tcp.copy()
        jac = sim._jac  # the Jacobian the estimate used, this step
        ref = np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), jac @ sim.tau_ext)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())

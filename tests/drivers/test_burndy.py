"""The burndy-connector scene (thesis 5.8): real MuJoCo and Pinocchio, no mocks."""

from __future__ import annotations

import io
import itertools
import math

import mujoco
import numpy as np
import pytest

from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from drivers.mujoco.burndy import (
    APPROACH_HEIGHT,
    BURNDY_XML,
    DISCONNECT_DISTANCE,
    NOMINAL_POS,
    NOMINAL_YAW,
    PULL_DISTANCE,
    RANDOM_SPREAD,
    TURN_ANGLE,
    UNLOCK_MARGIN,
    BurndySim,
    BurndyTask,
)
from drivers.mujoco.sim import IiwaSim

STIFF = np.array([300.0, 150.0, 150.0, 150.0, 150.0, 150.0, 150.0])  # Table 5.6, autonomous
NEAR_END_STOP = math.radians(84.0)  # "turned to the end": the slide stays locked below this


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_mjcf()


@pytest.fixture
def task() -> BurndyTask:
    return BurndyTask()


@pytest.fixture
def sim(task: BurndyTask) -> BurndySim:
    with task.make_sim() as s:
        yield s


def hold(sim: IiwaSim, steps: int, q=None) -> None:
    """Step with the arm held where it is (the connector is pushed by wrenches only)."""
    q = sim.q if q is None else q
    for _ in range(steps):
        sim.step(q, STIFF, 0.9)


def push(sim: IiwaSim, axis: np.ndarray, force: float = 0.0, torque: float = 0.0) -> None:
    sim.clear_wrenches()
    sim.apply_wrench("connector", [*(force * axis), *(torque * axis)])


def robot_scene_contacts(sim: IiwaSim) -> list[tuple[str, str, float]]:
    """Penetrating contacts between a robot geom and anything else."""
    m, d = sim.model, sim.data
    base = m.body("base").id
    found = []
    for c in d.contact[: d.ncon]:
        robot = [m.body_rootid[m.geom_bodyid[g]] == base for g in (c.geom1, c.geom2)]
        if robot[0] != robot[1] and c.dist < 0.0:
            found.append((m.geom(c.geom1).name, m.geom(c.geom2).name, float(c.dist)))
    return found


def rotation(quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat.reshape(3, 3)


def solve_task(kin: Kinematics, task: BurndyTask) -> list[np.ndarray]:
    """IK of the three goals chained from home (as the primitives run): each within 1 mm."""
    q, solutions = kin.q_home, []
    for goal in (task.approach_pose, task.grasp_pose, task.pulled_pose):
        pos, quat = goal()
        q, info = kin.ik(q, pos, quat)
        assert info.converged
        fk_pos, fk_quat = kin.fk(q)
        assert np.linalg.norm(fk_pos - pos) < 1e-3
        assert abs(float(np.dot(fk_quat, quat))) > math.cos(1e-3 / 2)  # within 1 mrad
        assert kin.within_limits(q)
        solutions.append(q)
    return solutions


# ---------------------------------------------------------------------- the scene


def test_scene_file_loads_in_iiwasim_with_what_the_sim_needs() -> None:
    with IiwaSim.load(BURNDY_XML) as sim:
        np.testing.assert_allclose(sim.q, iiwa14.Q_HOME)
        assert {"front", "side", "top", "burndy", "burndy_axis"} <= set(sim.cameras)
        assert sim.obstacle_capacity == {"box": 8, "cylinder": 8}
        assert set(sim.graspable) == {"block", "connector"}
        assert "connector" in sim.wrench_targets
        m, d = sim.model, sim.data
        np.testing.assert_allclose(d.body("connector").xpos, NOMINAL_POS, atol=1e-9)
        np.testing.assert_allclose(d.body("burndy").xmat.reshape(3, 3)[:, 0], [-1, 0, 0], atol=1e-9)
        np.testing.assert_allclose(m.joint("connector_turn").range, [0.0, TURN_ANGLE], atol=1e-7)
        assert d.eq_active[m.equality("connector_lock").id]
        assert not d.eq_active[m.equality("connector_hold").id]
        assert robot_scene_contacts(sim) == []  # the home pose is clear of the device and pipe
        state = BurndyTask().state(sim)
        assert state["angle"] == 0.0 and state["extension"] == 0.0
        assert not (state["unlocked"] or state["disconnected"] or state["grasped"])


def test_pinocchio_still_loads_the_arm_and_agrees_with_the_scene(kin: Kinematics) -> None:
    with IiwaSim.load(BURNDY_XML) as sim:
        for q in (iiwa14.Q_HOME, np.array([0.3, 0.5, -0.2, -1.2, 0.4, 0.9, -0.6])):
            sim.reset(q=q)
            pos, quat = kin.fk(q)
            np.testing.assert_allclose(sim.tcp_pose[:3], pos, atol=1e-6)
            assert abs(float(np.dot(sim.tcp_pose[3:], quat))) == pytest.approx(1.0, abs=1e-9)


def test_load_scene_at_the_nominal_pose_is_the_file(task: BurndyTask) -> None:
    built = task.load_scene()
    written = mujoco.MjModel.from_xml_path(str(BURNDY_XML))
    for field in ("body_pos", "body_quat", "geom_pos", "geom_size", "jnt_range", "eq_data"):
        np.testing.assert_allclose(getattr(built, field), getattr(written, field), atol=1e-9)
    np.testing.assert_allclose(task.connector_pos, NOMINAL_POS)
    assert task.connector_yaw == NOMINAL_YAW


def test_load_scene_moves_the_device_and_keeps_it_on_the_table(task: BurndyTask) -> None:
    pos = np.asarray(NOMINAL_POS) + [0.04, -0.03, 0.05]
    yaw = NOMINAL_YAW + 0.2
    with BurndySim(task.load_scene(pos, yaw), task) as sim:
        d, m = sim.data, sim.model
        np.testing.assert_allclose(d.body("connector").xpos, pos, atol=1e-9)
        axis = d.body("burndy").xmat.reshape(3, 3)[:, 0]
        np.testing.assert_allclose(axis, [math.cos(yaw), math.sin(yaw), 0.0], atol=1e-9)
        np.testing.assert_allclose(task.axis, axis, atol=1e-12)
        pedestal = m.geom("burndy_pedestal").id
        assert d.geom_xpos[pedestal][2] - m.geom_size[pedestal][2] == pytest.approx(0.0, abs=1e-9)
        housing = d.geom("burndy_housing").xpos
        assert housing[1] < pos[1]  # the housing extends away from the robot's centre plane
        assert robot_scene_contacts(sim) == []
    mirrored = np.array([NOMINAL_POS[0], -NOMINAL_POS[1], NOMINAL_POS[2]])
    with BurndySim(task.load_scene(mirrored), task) as sim:
        assert sim.data.geom("burndy_housing").xpos[1] > mirrored[1]
        assert robot_scene_contacts(sim) == []


@pytest.mark.parametrize(
    "pos, yaw",
    [
        ((0.6, -0.18, 0.10), None),  # the housing would sink into the table
        ((0.6, -0.18), None),
        ((0.6, float("nan"), 0.22), None),
        ((1.5, 0.0, 0.22), None),
        (None, float("inf")),
        (None, "pi"),
    ],
)
def test_bad_poses_are_refused(task: BurndyTask, pos, yaw) -> None:
    with pytest.raises(SimError):
        task.load_scene(pos, yaw)
    np.testing.assert_allclose(task.connector_pos, NOMINAL_POS)  # the task's pose is unchanged


def test_a_scene_without_the_connector_is_refused() -> None:
    with pytest.raises(DriverError):
        BurndySim(mujoco.MjModel.from_xml_path(str(iiwa14.SCENE_XML)))


# ---------------------------------------------------------------------- rotate, then pull


def test_connector_cannot_be_pulled_before_it_is_turned(sim: BurndySim, task: BurndyTask) -> None:
    push(sim, task.axis, force=50.0)
    hold(sim, 1000)
    state = task.state(sim)
    assert state["extension"] < 1e-3  # 50 N for 1 s: the lock holds (0.4 mm of give)
    assert not state["unlocked"] and not state["disconnected"]
    np.testing.assert_allclose(state["position"], NOMINAL_POS, atol=1e-3)


def test_without_the_hook_the_plug_stays_locked_even_when_turned(task: BurndyTask) -> None:
    with IiwaSim(task.load_scene()) as sim:  # plain simulator: no interlock hook
        push(sim, task.axis, torque=1.5)
        hold(sim, 1500)
        assert task.state(sim)["turned"]
        push(sim, task.axis, force=50.0)
        hold(sim, 1000)
        assert task.state(sim)["extension"] < 1e-3
        assert not task.state(sim)["unlocked"]


def test_turning_needs_the_breakaway_torque(sim: BurndySim, task: BurndyTask) -> None:
    push(sim, task.axis, torque=0.6)  # below the 0.8 N*m of dry friction
    hold(sim, 500)
    assert task.state(sim)["angle"] < math.radians(0.5)
    push(sim, task.axis, torque=1.5)
    hold(sim, 1000)
    state = task.state(sim)
    assert state["turned"] and state["unlocked"]
    assert state["angle"] == pytest.approx(TURN_ANGLE, abs=math.radians(1.0))  # the end stop
    assert state["extension"] < 1e-3


def test_once_turned_it_pulls_out_and_cannot_turn_back(sim: BurndySim, task: BurndyTask) -> None:
    axis = task.axis
    push(sim, axis, torque=1.5)
    hold(sim, 1000)
    push(sim, axis, force=3.0)  # below the 5 N of dry friction
    hold(sim, 500)
    assert task.state(sim)["extension"] < 1e-3
    push(sim, axis, force=10.0)
    hold(sim, 1000)
    state = task.state(sim)
    assert state["disconnected"] and state["extension"] > DISCONNECT_DISTANCE
    np.testing.assert_allclose(
        state["position"], np.asarray(NOMINAL_POS) + state["extension"] * axis, atol=1e-6
    )
    push(sim, axis, torque=-3.0)  # out of the socket: the hinge is held
    hold(sim, 500)
    assert task.state(sim)["turned"]
    push(sim, axis, force=-10.0)  # back in, turn back: locked again
    hold(sim, 1500)
    push(sim, axis, torque=-1.5)
    hold(sim, 1500)
    state = task.state(sim)
    assert state["angle"] < math.radians(5.0) and not state["unlocked"]
    push(sim, axis, force=50.0)
    hold(sim, 500)
    assert task.state(sim)["extension"] < 1e-3
    sim.reset()
    state = task.state(sim)
    assert not state["unlocked"] and state["angle"] == 0.0 and state["extension"] == 0.0


def test_pulling_while_turning_waits_for_the_end_stop(sim: BurndySim, task: BurndyTask) -> None:
    assert TURN_ANGLE - UNLOCK_MARGIN >= NEAR_END_STOP
    sim.apply_wrench("connector", [*(20.0 * task.axis), *(1.2 * task.axis)])
    pulled_early = 0.0
    for _ in range(2000):
        hold(sim, 1, iiwa14.Q_HOME)
        state = task.state(sim)
        if state["angle"] < NEAR_END_STOP:
            pulled_early = max(pulled_early, state["extension"])
    assert pulled_early < 1e-3
    assert task.state(sim)["disconnected"]


# ---------------------------------------------------------------------- the primitives' goals


def test_nominal_poses_are_the_task_geometry(task: BurndyTask) -> None:
    axis = task.axis
    grasp_pos, grasp_quat = task.grasp_pose()
    np.testing.assert_allclose(grasp_pos, NOMINAL_POS)
    r_grasp = rotation(grasp_quat)
    np.testing.assert_allclose(r_grasp[:, 2], [0, 0, -1], atol=1e-12)  # TCP aimed down
    np.testing.assert_allclose(r_grasp[:, 0], axis, atol=1e-12)  # fingers close across the plug
    approach_pos, approach_quat = task.approach_pose()
    np.testing.assert_allclose(approach_pos, grasp_pos + [0, 0, APPROACH_HEIGHT])
    np.testing.assert_allclose(approach_quat, grasp_quat)
    pulled_pos, pulled_quat = task.pulled_pose()
    np.testing.assert_allclose(pulled_pos, grasp_pos + PULL_DISTANCE * axis, atol=1e-12)
    turn = rotation(pulled_quat) @ r_grasp.T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(turn) - 1.0) / 2.0)))
    assert angle == pytest.approx(TURN_ANGLE, abs=1e-9)
    vee = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    np.testing.assert_allclose(vee / np.linalg.norm(vee), axis, atol=1e-9)  # about the axis
    for _, quat in (task.approach_pose(), task.grasp_pose(), task.pulled_pose()):
        assert quat[0] >= 0.0 and np.linalg.norm(quat) == pytest.approx(1.0)


def test_nominal_poses_are_reachable_and_clear(kin: Kinematics, sim: BurndySim, task) -> None:
    for q in solve_task(kin, task):
        sim.reset(q=q)
        assert robot_scene_contacts(sim) == []


def test_randomised_poses_are_reachable(kin: Kinematics, task: BurndyTask) -> None:
    nominal = np.asarray(NOMINAL_POS)
    corners = [nominal + RANDOM_SPREAD * np.array(s) for s in itertools.product((-1, 1), repeat=3)]
    rng = np.random.default_rng(7)
    drawn = [BurndyTask.random_pos(rng) for _ in range(6)]
    assert all(np.all(np.abs(p - nominal) <= RANDOM_SPREAD) for p in drawn)
    for pos in corners + drawn:
        with BurndySim(task.load_scene(pos), task) as sim:
            assert robot_scene_contacts(sim) == [], pos
            for q in solve_task(kin, task):
                sim.reset(q=q)
                assert robot_scene_contacts(sim) == [], pos


def test_the_robot_turns_and_pulls_the_connector_out(kin: Kinematics, sim, task) -> None:
    """Grasp at the nominal pose, turn 90 deg in 3 s, pull 5 cm in 2 s, at the Table 5.6
    stiffness: the plug comes out and the TCP tracks within the coupling's 2 cm."""
    q, _ = kin.ik(kin.q_home, *task.grasp_pose())
    sim.reset(q=q)
    hold(sim, 200, q)
    sim.grasp("connector")
    hold(sim, 300, q)
    assert task.state(sim)["grasped"]

    def smooth(x: float) -> float:
        x = min(max(x, 0.0), 1.0)
        return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)

    q_cmd, worst, pulled_early = q.copy(), 0.0, 0.0
    for i in range(5500):
        t = i * 0.001
        target = task.tcp_pose_at(
            TURN_ANGLE * smooth(t / 3.0), PULL_DISTANCE * smooth((t - 3.0) / 2.0)
        )
        if i % 10 == 0:
            q_cmd, _ = kin.ik(q_cmd, *target, q_posture=q_cmd, restarts=0)
        sim.step(q_cmd, STIFF, 0.9)
        worst = max(worst, float(np.linalg.norm(sim.tcp_pose[:3] - target[0])))
        state = task.state(sim)
        if state["angle"] < NEAR_END_STOP:
            pulled_early = max(pulled_early, state["extension"])
    state = task.state(sim)
    assert pulled_early < 1e-3
    assert state["turned"] and state["unlocked"] and state["grasped"] and state["disconnected"]
    assert state["extension"] > PULL_DISTANCE - 0.01
    assert worst < 0.02


# ---------------------------------------------------------------------- rendering


def png_pixels(png: bytes) -> np.ndarray:
    """A PNG's RGB pixels, 0..255, shape (H, W, 3), read by matplotlib (an independent reader)."""
    image = pytest.importorskip("matplotlib.image").imread(io.BytesIO(png), format="png")
    return np.round(image[..., :3] * 255).astype(int)


def test_scene_renders_to_png(sim: BurndySim, tmp_path) -> None:
    path = tmp_path / "burndy.png"
    try:
        png = sim.render_png(path, camera="burndy", width=320, height=240)
    except SimError as exc:
        if "OpenGL backend" in exc.message:
            pytest.skip(exc.message)
        raise
    assert path.read_bytes() == png and png[:8] == b"\x89PNG\r\n\x1a\n"
    pixels = png_pixels(png)
    assert pixels.shape == (240, 320, 3)
    assert pixels.std() > 10.0
    # The plug is in view: hiding its geoms changes a patch of the picture.
    m = sim.model
    plug = m.geom_bodyid == m.body("connector").id
    m.geom_rgba[plug, 3] = 0.0
    hidden = png_pixels(sim.render_png(camera="burndy", width=320, height=240))
    changed = np.abs(pixels - hidden).sum(axis=2) > 30
    assert 50 < changed.sum() < 0.2 * changed.size

"""Kinematics: Pinocchio on the simulator's own MJCF, checked against MuJoCo (no mocks)."""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cdmp.errors import KinematicsError
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics

DT = 0.001


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def mj() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(iiwa14.SCENE_XML))
    return model, mujoco.MjData(model)


def random_configurations(n: int, seed: int, fraction: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(iiwa14.Q_MIN * fraction, iiwa14.Q_MAX * fraction, size=(n, 7))


def mj_site_pose(model, data, site: str) -> tuple[np.ndarray, np.ndarray]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, data.site(site).xmat)
    return data.site(site).xpos.copy(), quat if quat[0] >= 0 else -quat


def rotation_angle(quat_a: np.ndarray, quat_b: np.ndarray) -> float:
    """Angle [rad] between two unit quaternions (w x y z)."""
    return 2.0 * float(np.arccos(min(1.0, abs(float(quat_a @ quat_b)))))


def set_mj(model, data, q, fingers=0.02) -> None:
    data.qpos[:] = model.qpos0
    data.qpos[:7] = q
    data.qpos[7:9] = fingers
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)


# ---------------------------------------------------------------------- model


def test_model_has_the_arm_joints_limits_and_frames(kin: Kinematics) -> None:
    assert kin.model.nq == 7
    assert list(kin.model.names)[1:] == list(iiwa14.ARM_JOINTS)
    np.testing.assert_allclose(kin.model.lowerPositionLimit, iiwa14.Q_MIN)
    np.testing.assert_allclose(kin.model.upperPositionLimit, iiwa14.Q_MAX)
    np.testing.assert_allclose(kin.qd_max, np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
    np.testing.assert_allclose(kin.tau_max, [320, 320, 176, 176, 110, 40, 40])
    assert {"tcp", "flange", "link7", "base"} <= set(kin.frame_names)
    # DH figures: d = 0.36, 0.42, 0.40 and 0.126 m to the flange along the stretched arm.
    pos, _ = kin.fk(np.zeros(7), "flange")
    np.testing.assert_allclose(pos, [0.0, 0.0, 0.36 + 0.42 + 0.40 + 0.126], atol=1e-12)


def test_body_chain_agrees_with_the_reference_dh_table(kin: Kinematics) -> None:
    """Modified (Craig) DH: alpha_{i-1} = 0, -90, 90, 90, -90, -90, 90 deg, a = 0, d as listed."""
    d = [0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126]
    alpha = np.array([0.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0]) * np.pi / 2
    for q in random_configurations(20, seed=7):
        transform = pin.SE3.Identity()
        for i in range(7):
            link = pin.SE3(pin.utils.rotate("x", alpha[i]), np.zeros(3))
            link = link * pin.SE3(pin.utils.rotate("z", q[i]), np.array([0.0, 0.0, d[i]]))
            transform = transform * link
        pos, quat = kin.fk(q, "flange")
        np.testing.assert_allclose(pos, transform.translation, atol=1e-9)
        expected = pin.Quaternion(transform.rotation).coeffs()  # x y z w
        assert rotation_angle(quat, np.r_[expected[3], expected[:3]]) < 1e-6


def test_unknown_frame_names_the_valid_ones(kin: Kinematics) -> None:
    with pytest.raises(KinematicsError) as err:
        kin.fk(kin.q_home, "tool0")
    assert "tcp" in err.value.allowed and "flange" in err.value.allowed
    with pytest.raises(KinematicsError):
        kin.jacobian(np.zeros(6))
    with pytest.raises(KinematicsError):
        Kinematics.from_mjcf("/nonexistent/iiwa.xml")


# ---------------------------------------------------------------------- agreement with MuJoCo


def test_fk_matches_the_mujoco_tcp_and_flange_sites(kin: Kinematics, mj) -> None:
    model, data = mj
    for q in random_configurations(50, seed=1):
        set_mj(model, data, q)
        for site in ("tcp", "flange"):
            pos, quat = kin.fk(q, site)
            mj_pos, mj_quat = mj_site_pose(model, data, site)
            np.testing.assert_allclose(pos, mj_pos, atol=1e-6)
            np.testing.assert_allclose(quat, mj_quat, atol=1e-6)
            assert quat[0] >= 0.0 and np.linalg.norm(quat) == pytest.approx(1.0)


def test_gravity_matches_mujoco(kin: Kinematics, mj) -> None:
    model, data = mj
    for q, fingers in zip(random_configurations(50, seed=2), np.linspace(0, 0.04, 50), strict=True):
        set_mj(model, data, q, fingers)  # zero velocity: qfrc_bias is gravity alone
        np.testing.assert_allclose(kin.gravity(q), data.qfrc_bias[:7], atol=1e-6)


def test_mass_matrix_matches_mujoco_with_armature(kin: Kinematics, mj) -> None:
    model, data = mj
    dense = np.zeros((model.nv, model.nv))
    for q in random_configurations(10, seed=3):
        set_mj(model, data, q, fingers=0.04)  # Pinocchio locks the fingers at home (0.04)
        mujoco.mj_fullM(model, data, dense)
        mass = kin.mass_matrix(q)
        np.testing.assert_allclose(mass, dense[:7, :7], atol=1e-9)
        np.testing.assert_allclose(mass, mass.T)
        assert np.all(np.linalg.eigvalsh(mass) > 0.0)


def test_jacobian_matches_mujoco(kin: Kinematics, mj) -> None:
    model, data = mj
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for q in random_configurations(10, seed=4):
        set_mj(model, data, q)
        mujoco.mj_jacSite(model, data, jacp, jacr, model.site("tcp").id)
        np.testing.assert_allclose(kin.jacobian(q), np.vstack([jacp, jacr])[:, :7], atol=1e-9)


def test_jacobian_matches_finite_differences(kin: Kinematics) -> None:
    h = 1e-6
    for q in random_configurations(10, seed=5):
        jac = kin.jacobian(q)
        pos, quat = kin.fk(q)
        rot = pin.Quaternion(*quat).toRotationMatrix()
        numeric = np.zeros((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            pos_p, quat_p = kin.fk(q + dq)
            pos_m, quat_m = kin.fk(q - dq)
            numeric[:3, j] = (pos_p - pos_m) / (2 * h)
            rot_p = pin.Quaternion(*quat_p).toRotationMatrix()
            rot_m = pin.Quaternion(*quat_m).toRotationMatrix()
            numeric[3:, j] = (pin.log3(rot_p @ rot.T) - pin.log3(rot_m @ rot.T)) / (2 * h)
        np.testing.assert_allclose(jac, numeric, atol=1e-6)


def test_manipulability_is_yoshikawa_and_vanishes_at_a_singularity(kin: Kinematics) -> None:
    q = np.array([0.3, 0.7, -0.2, -1.4, 0.5, 1.0, 0.2])
    jac = kin.jacobian(q)
    assert kin.manipulability(q) == pytest.approx(np.sqrt(np.linalg.det(jac @ jac.T)))
    assert kin.manipulability(q) > 0.02
    assert kin.manipulability(np.zeros(7)) < 1e-9  # stretched: axes 1, 3, 5, 7 aligned


# ---------------------------------------------------------------------- inverse kinematics


def test_ik_reaches_random_reachable_targets(kin: Kinematics) -> None:
    for q_true in random_configurations(25, seed=6, fraction=0.85):
        target_pos, target_quat = kin.fk(q_true)
        q, info = kin.ik(kin.q_home, target_pos, target_quat)
        pos, quat = kin.fk(q)
        assert np.linalg.norm(pos - target_pos) < 1e-3
        assert rotation_angle(quat, target_quat) < 1e-3
        assert info.converged
        assert kin.within_limits(q, margin=0.02 - 1e-12)


def test_ik_failure_raises_with_the_best_configuration(kin: Kinematics) -> None:
    with pytest.raises(KinematicsError) as err:
        kin.ik(kin.q_home, [2.0, 0.0, 0.5], [1, 0, 0, 0], restarts=1, max_iterations=50)
    assert len(err.value.value) == 7


def test_ik_step_respects_velocity_limits(kin: Kinematics) -> None:
    q = kin.q_home.copy()
    far_pos, far_quat = kin.fk(np.array([1.0, 0.2, -0.5, -1.0, 0.8, -0.5, 1.0]))
    for scale in (1.0, 0.5):
        q_next, info = kin.ik_step(q, far_pos, far_quat, DT, velocity_scale=scale)
        step = np.abs(q_next - q)
        assert np.all(step <= kin.qd_max * DT * scale + 1e-12)
        # the whole step is scaled until the binding joint is at its limit: the largest
        # share of a joint's limit is 1 (two joints may share it, to rounding)
        assert (step / (kin.qd_max * DT * scale)).max() == pytest.approx(1.0, abs=1e-9)
        assert info.velocity_scale < 1.0


def test_ik_step_respects_joint_limits(kin: Kinematics) -> None:
    q = np.array([0.0, 0.8, 0.0, -2.0, 0.0, 0.5, 0.0])
    beyond = q.copy()
    beyond[3] = -2.4  # elbow past its -120 deg limit
    target_pos, target_quat = kin.fk(beyond)
    held = False
    for _ in range(3000):
        q, info = kin.ik_step(q, target_pos, target_quat, DT)
        assert kin.within_limits(q, margin=0.02 - 1e-12)
        held |= 3 in info.limited
    assert held
    assert q[3] == pytest.approx(kin.q_min[3] + 0.02, abs=1e-6)


def test_ik_step_tracks_a_moving_target(kin: Kinematics) -> None:
    q = kin.q_home.copy()
    centre, quat = kin.fk(q)
    radius, omega = 0.05, 2.0 * np.pi * 0.5  # 5 cm circle at 0.5 Hz
    worst = 0.0
    for i in range(2000):
        t = (i + 1) * DT
        target = centre + radius * np.array([0.0, np.sin(omega * t), 1.0 - np.cos(omega * t)])
        velocity = radius * omega * np.array([0.0, np.cos(omega * t), np.sin(omega * t)])
        q, info = kin.ik_step(q, target, quat, DT, twist_ff=np.r_[velocity, 0, 0, 0], gain=200.0)
        pos, _ = kin.fk(q)
        worst = max(worst, float(np.linalg.norm(pos - target)))
    assert worst < 1e-3
    assert info.manipulability > 0.02


def test_null_space_posture_moves_the_elbow_not_the_tcp(kin: Kinematics) -> None:
    q = np.array([0.0, 0.7, 0.0, -1.4, 0.0, 0.9, 0.0])
    target_pos, target_quat = kin.fk(q)
    # Another solution for the same TCP pose, with the elbow swivelled: the posture to reach.
    swivelled = q + np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    posture, _ = kin.ik(swivelled, target_pos, target_quat, tol_position=1e-9, tol_orientation=1e-9)
    start = np.linalg.norm(q - posture)
    assert start > 0.3
    for _ in range(3000):
        q, _ = kin.ik_step(q, target_pos, target_quat, DT, q_posture=posture)
    pos, quat = kin.fk(q)
    assert np.linalg.norm(pos - target_pos) < 1e-5
    assert rotation_angle(quat, target_quat) < 1e-5
    assert np.linalg.norm(q - posture) < 0.05 * start


def test_ik_step_damping_grows_near_a_singularity(kin: Kinematics) -> None:
    q_regular = np.array([0.0, 0.7, 0.0, -1.4, 0.0, 0.9, 0.0])
    q_singular = np.array([0.0, 0.3, 0.0, -0.02, 0.0, 0.2, 0.0])  # nearly stretched
    _, regular = kin.ik_step(q_regular, *kin.fk(q_regular), DT)
    pos, quat = kin.fk(q_singular)
    q_next, singular = kin.ik_step(q_singular, pos + [0.0, 0.0, 0.05], quat, DT)
    assert singular.manipulability < regular.manipulability
    assert singular.damping > 10 * regular.damping
    assert np.all(np.isfinite(q_next))
    assert np.all(np.abs(q_next - q_singular) <= kin.qd_max * DT + 1e-12)


def test_ik_step_rejects_bad_input(kin: Kinematics) -> None:
    pos, quat = kin.fk(kin.q_home)
    with pytest.raises(KinematicsError):
        kin.ik_step(kin.q_home, pos, [0, 0, 0, 0], DT)
    with pytest.raises(KinematicsError):
        kin.ik_step(kin.q_home, [np.nan, 0, 0], quat, DT)
    with pytest.raises(KinematicsError):
        kin.ik_step(kin.q_home, pos, quat, 0.0)
    with pytest.raises(KinematicsError) as err:
        kin.ik_step(kin.q_home, pos, quat, DT, frame="hand")
    assert "tcp" in err.value.allowed


def _cpu_per_call(fn, n: int = 400, blocks: int = 5) -> float:
    """The thread's CPU time per call [s], the best of ``blocks`` blocks of ``n`` calls: the
    call's cost, not the machine's load (a wall-clock figure failed in a loaded CI run: 609
    us against a bound of 500; the thread is not charged while it waits for a core)."""
    best = math.inf
    for _ in range(blocks):
        start = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time() - start) / n)
    return best


def test_per_call_cost(kin: Kinematics) -> None:
    q = kin.q_home.copy()
    pos, quat = kin.fk(q)
    target = pos + [0.01, 0.0, 0.0]
    ik_cost = _cpu_per_call(lambda: kin.ik_step(q, target, quat, DT))
    fk_cost = _cpu_per_call(lambda: kin.fk(q))
    print(f"ik_step {ik_cost * 1e6:.1f} us, fk {fk_cost * 1e6:.1f} us (CPU)")
    assert ik_cost < 500e-6 and fk_cost < 100e-6

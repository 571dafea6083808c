"""cdmp.robot.frames: the URDF's joint transforms, composed from the root, put every link
where Pinocchio's model of the MJCF (cdmp.robot.kinematics, a different model file and
loader) puts it; bad input is refused by name."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cdmp.errors import KinematicsError
from cdmp.robot import iiwa14
from cdmp.robot.frames import LinkFrames
from cdmp.robot.kinematics import Kinematics

RIGID = ("base", *(f"link{i}" for i in range(1, 8)), "gripper", "flange", "tcp")


@pytest.fixture(scope="module")
def frames() -> LinkFrames:
    return LinkFrames.iiwa(gripper=True)


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.from_mjcf()


def compose(frames: LinkFrames, rows: np.ndarray) -> dict[str, pin.SE3]:
    """Each link's pose in the root, from the parent -> child rows (x y z qw qx qy qz)."""
    poses = {frames.root: pin.SE3.Identity()}
    pending = list(zip(frames.joints, rows, strict=True))
    while pending:
        left = []
        for joint, row in pending:
            if joint.parent not in poses:
                left.append((joint, row))
                continue
            w, x, y, z = row[3:]
            rel = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), row[:3].copy())
            poses[joint.child] = poses[joint.parent] * rel
        assert len(left) < len(pending), f"links not reachable from the root: {left}"
        pending = left
    return poses


def test_composed_transforms_match_pinocchio_fk_of_the_mjcf_at_random_configurations(
        frames, kin):
    rng = np.random.default_rng(17)
    assert set(RIGID) | {"finger_left", "finger_right"} == set(frames.links)
    for _ in range(50):
        q = rng.uniform(iiwa14.Q_MIN, iiwa14.Q_MAX)
        poses = compose(frames, frames.transforms(q, gripper=float(rng.uniform())).copy())
        for link in RIGID:
            pos, quat = kin.fk(q, link)
            rot = pin.Quaternion(*quat).toRotationMatrix()
            assert np.abs(poses[link].translation - pos).max() < 1e-9, link
            angle = np.linalg.norm(pin.log3(poses[link].rotation.T @ rot))
            assert angle < 1e-9, link


def test_fingers_open_with_the_gripper_and_world_agrees_with_the_composition(frames):
    q = np.array(iiwa14.Q_HOME)
    closed = compose(frames, frames.transforms(q, 0.0).copy())
    opened = compose(frames, frames.transforms(q, 1.0).copy())
    gap = [np.linalg.norm(p["finger_left"].translation - p["finger_right"].translation)
           for p in (closed, opened)]
    assert gap[1] - gap[0] == pytest.approx(0.08, abs=1e-9)  # 2 x 0.04 m stroke
    for link in frames.links:
        pos, quat = frames.world(q, link, 1.0)
        assert np.abs(opened[link].translation - pos).max() < 1e-12
        assert quat[0] >= 0.0 and abs(np.linalg.norm(quat) - 1.0) < 1e-12


def test_without_the_gripper_the_arm_ends_at_link7_and_still_has_the_tcp():
    frames = LinkFrames.iiwa(gripper=False)
    assert "finger_left" not in frames.links and "tcp" in frames.links
    rows = frames.transforms(iiwa14.Q_HOME)
    assert rows.shape == (len(frames.joints), 7)


@pytest.mark.parametrize("q", [np.zeros(6), np.full(7, np.nan), "abc"])
def test_bad_q_is_refused(frames, q):
    with pytest.raises(KinematicsError, match="q must be 7 finite"):
        frames.transforms(q)


def test_bad_gripper_and_unknown_link_are_refused_by_name(frames):
    with pytest.raises(KinematicsError, match=r"gripper opening must be in \[0, 1\]"):
        frames.transforms(iiwa14.Q_HOME, 1.5)
    with pytest.raises(KinematicsError, match="unknown link 'hand'") as err:
        frames.world(iiwa14.Q_HOME, "hand")
    assert "tcp" in err.value.allowed


def test_a_urdf_that_is_not_the_arm_is_refused():
    with pytest.raises(KinematicsError, match="cannot load the URDF"):
        LinkFrames("<robot")
    two_links = ('<robot name="r"><link name="a"/><link name="b"/>'
                 '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
                 '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
                 '</joint></robot>')
    with pytest.raises(KinematicsError, match="movable joints must be"):
        LinkFrames(two_links)


def test_python_rows_and_root_pose_match_pinocchio_fk_of_the_mjcf(frames, kin):
    """``rows`` / ``root_pose`` (the view's tick, in plain floats) against the MJCF's model:
    a different code path, model file and loader than the closed form's self-check."""
    rng = np.random.default_rng(117)
    for _ in range(50):
        q = rng.uniform(iiwa14.Q_MIN, iiwa14.Q_MAX)
        gripper = float(rng.uniform())
        rows = frames.rows(q.tolist(), gripper)
        assert np.abs(np.array(rows) - frames.transforms(q, gripper)).max() < 1e-12
        poses = compose(frames, np.array(rows))
        for link in RIGID:
            pos, quat = frames.root_pose(rows, link)
            ref_pos, ref_quat = kin.fk(q, link)
            assert np.abs(np.array(pos) - ref_pos).max() < 1e-9, link
            angle = np.linalg.norm(pin.log3(pin.Quaternion(*quat).toRotationMatrix().T
                                            @ pin.Quaternion(*ref_quat).toRotationMatrix()))
            assert angle < 1e-9, link
            assert quat[0] >= 0.0 and abs(np.linalg.norm(quat) - 1.0) < 1e-12
        for link in ("finger_left", "finger_right"):
            pos, _ = frames.root_pose(rows, link)
            assert np.abs(np.array(pos) - poses[link].translation).max() < 1e-12


@pytest.mark.parametrize("q", [[0.0] * 6, [0.0] * 6 + [float("nan")], "abcdefg", None,
                               [0.0] * 6 + [float("inf")]])
def test_bad_q_is_refused_by_the_python_rows(frames, q):
    with pytest.raises(KinematicsError, match="q must be 7 finite"):
        frames.rows(q)
    with pytest.raises(KinematicsError, match=r"gripper opening must be in \[0, 1\]"):
        frames.rows(list(iiwa14.Q_HOME), -0.1)
    with pytest.raises(KinematicsError, match="unknown link 'hand'") as err:
        frames.root_pose(frames.rows(list(iiwa14.Q_HOME)), "hand")
    assert "tcp" in err.value.allowed

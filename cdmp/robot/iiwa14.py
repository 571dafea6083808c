"""The KUKA LBR iiwa 14 R820: per-axis figures and the packaged model files.

Figures from ``shared/reference/iiwa14.md`` (KUKA data sheet values). Both the simulator
(:mod:`drivers.mujoco.sim`) and the controller's kinematics (:mod:`cdmp.robot.kinematics`) read
them from here, so there is one copy. Radians, seconds, newton-metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = [
    "ARM_XML",
    "SCENE_XML",
    "ARM_JOINTS",
    "ARM_BODIES",
    "N_JOINTS",
    "Q_MIN",
    "Q_MAX",
    "QD_MAX",
    "TAU_MAX",
    "Q_HOME",
    "TCP_SITE",
    "FLANGE_SITE",
    "STIFFNESS_MAX",
    "DAMPING_RATIO_RANGE",
    "AUTONOMOUS_STIFFNESS",
    "GUIDANCE_STIFFNESS",
    "HAND_STIFFNESS",
    "HOLD_STIFFNESS",
    "DAMPING_RATIO",
]

_ASSETS = Path(__file__).resolve().parent / "assets"

ARM_XML: Path = _ASSETS / "iiwa14.xml"
"""The robot alone (arm + gripper): loaded by Pinocchio, included by the scene."""

SCENE_XML: Path = _ASSETS / "scene.xml"
"""The simulation scene: robot, table, block, obstacle slots, cameras."""

ARM_JOINTS: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
ARM_BODIES: tuple[str, ...] = ("base", *(f"link{i}" for i in range(1, 8)))
N_JOINTS = 7


def _frozen(values) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


Q_MAX: np.ndarray = _frozen([2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433])
"""Upper joint limits [rad] (A1..A7: 170, 120, 170, 120, 170, 120, 175 deg)."""

Q_MIN: np.ndarray = _frozen(-Q_MAX)
"""Lower joint limits [rad]."""

QD_MAX: np.ndarray = _frozen(np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]))
"""Maximum joint speeds [rad/s]."""

TAU_MAX: np.ndarray = _frozen([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])
"""Maximum joint torques [N*m]."""

Q_HOME: np.ndarray = _frozen([0.0, 0.785398, 0.0, -1.5708, 0.0, 0.0, 0.0])
"""The ``home`` keyframe [rad]."""

TCP_SITE = "tcp"
FLANGE_SITE = "flange"

STIFFNESS_MAX = 5000.0
"""Largest joint stiffness the Sunrise joint impedance controller accepts [N*m/rad]."""

DAMPING_RATIO_RANGE: tuple[float, float] = (0.1, 1.0)
"""Damping ratio ("Lehr's damping") accepted by the Sunrise controller."""

# The default joint impedance per mode (A1..A7): the one spelling the cell file's defaults
# (cdmp.config), the supervisor's policy, the generator and the driver's hold start from.
AUTONOMOUS_STIFFNESS: tuple[float, ...] = (300.0, 150.0, 150.0, 150.0, 150.0, 150.0, 150.0)
"""Joint stiffness of autonomous runs, the thesis's table 5.6 [N*m/rad]."""

GUIDANCE_STIFFNESS: tuple[float, ...] = (150.0, 75.0, 75.0, 75.0, 75.0, 75.0, 75.0)
"""Joint stiffness of robot guidance: half the autonomous one [N*m/rad]."""

HAND_STIFFNESS: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0, 1.0, 0.5, 0.5)
"""Joint stiffness of hand guidance, nearly free, the thesis's table 5.2 [N*m/rad]."""

HOLD_STIFFNESS: tuple[float, ...] = (300.0, 300.0, 150.0, 150.0, 150.0, 100.0, 100.0)
"""The driver's joint stiffness before the first command [N*m/rad]."""

DAMPING_RATIO: tuple[float, ...] = (0.9,) * N_JOINTS
"""Damping ratio (Lehr's) of every mode, the hold included [-]."""

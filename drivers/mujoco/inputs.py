"""Argument checks and name tables shared by the simulator's parts (no state).

Every check raises :class:`~cdmp.errors.SimError` carrying the offending value and what was
allowed, so a bad ``<ns>/sim/**`` request gets a clear reply.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from cdmp.errors import DriverError, SimError
from cdmp.robot import iiwa14

__all__ = ["as_vector", "as_unit_quat", "check_arm_model", "object_names"]


def object_names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    """The names of the model's objects of one type, by id (``""`` for an unnamed one)."""
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def as_vector(value: Any, size: int, what: str) -> np.ndarray:
    """``value`` as ``size`` finite float64 numbers.

    Raises:
        SimError: not ``size`` finite numbers.
    """
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SimError(f"{what} must be {size} numbers, got {value!r}", value=value) from exc
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise SimError(
            f"{what} must be {size} finite numbers, got {value!r}", value=value, allowed=size
        )
    return array


def as_unit_quat(quat: Any, what: str = "quat") -> np.ndarray:
    """``quat`` (``w x y z``) normalised; ``None`` is the identity.

    Raises:
        SimError: not 4 finite numbers, or (nearly) zero.
    """
    if quat is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    q = as_vector(quat, 4, what)
    norm = mujoco.mju_normalize4(q)
    if norm < 1e-9:
        raise SimError(f"{what} must be a non-zero quaternion (w x y z), got {quat!r}", value=quat)
    return q


def check_arm_model(m: mujoco.MjModel) -> None:
    """Check that a scene has what the simulator needs: the arm joints ``joint1..joint7`` first,
    their motors (with the iiwa torque limits), the TCP and flange sites, the gripper.

    Raises:
        DriverError: the model lacks one of them; the message names it.
    """
    for i, name in enumerate(iiwa14.ARM_JOINTS):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0 or m.jnt_qposadr[jid] != i or m.jnt_dofadr[jid] != i:
            raise DriverError(f"model must start with the arm joint {name!r} at index {i}")
        aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if aid != i or m.actuator_trnid[aid, 0] != jid:
            raise DriverError(f"actuator {i} must be the motor {name!r} on joint {name!r}")
        limit = m.jnt_actfrcrange[jid]
        if not np.allclose(limit, [-iiwa14.TAU_MAX[i], iiwa14.TAU_MAX[i]]):
            raise DriverError(
                f"{name} actuatorfrcrange {limit.tolist()} differs from the iiwa torque limit",
                value=limit.tolist(),
                allowed=float(iiwa14.TAU_MAX[i]),
            )
    for kind, names in (
        (mujoco.mjtObj.mjOBJ_SITE, (iiwa14.TCP_SITE, iiwa14.FLANGE_SITE)),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, ("finger_left", "finger_right")),
        (mujoco.mjtObj.mjOBJ_JOINT, ("finger_left_joint", "finger_right_joint")),
        (mujoco.mjtObj.mjOBJ_BODY, ("gripper",)),
    ):
        for name in names:
            if mujoco.mj_name2id(m, kind, name) < 0:
                raise DriverError(f"model has no {kind.name[6:].lower()} named {name!r}")

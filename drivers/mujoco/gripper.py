"""The simulated gripper: two finger servos and a weld-style grasp.

The fingers are position servos (each pushes with at most 40 N). A grasp welds a body to the
gripper where it is now (the scene's ``grasp_<body>`` weld equality, activated with the
relative pose of that moment): the body then follows the gripper rigidly until released, and
its weight shows up in the robot's external torque.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from cdmp.errors import SimError
from cdmp.protocol import GripperAction
from cdmp.robot import iiwa14

from .inputs import object_names

__all__ = ["GRIPPER_STROKE", "Gripper"]

GRIPPER_STROKE = 0.04
"""How far each finger travels [m]: the pads are 0 (closed) to 0.08 m (open) apart."""


class Gripper:
    """The gripper of one simulation (see the module docstring).

    Args:
        model: the compiled scene (the weld's relative pose is written into it).
        data: its data.
        on_change: called after a grasp or release, to recompute what depends on the state.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 on_change: Callable[[], None]) -> None:
        m = model
        self._model = model
        self._data = data
        self._on_change = on_change
        self._tcp_id = m.site(iiwa14.TCP_SITE).id
        self._finger_act = np.array([m.actuator("finger_left").id, m.actuator("finger_right").id])
        self._finger_qpos = np.array(
            [m.jnt_qposadr[m.joint(f"finger_{s}_joint").id] for s in ("left", "right")]
        )
        self._finger_a, self._finger_b = (int(i) for i in self._finger_qpos)
        self._welds = {
            name.removeprefix("grasp_"): i
            for i, name in enumerate(object_names(m, mujoco.mjtObj.mjOBJ_EQUALITY, m.neq))
            if name.startswith("grasp_") and m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD
        }
        self._grasped: str | None = None
        self._rel_quat = np.zeros(4)
        self._inv_quat = np.zeros(4)

    @property
    def opening(self) -> float:
        """Distance between the finger pads [m] (0 closed, 0.08 fully open)."""
        qpos = self._data.qpos  # two scalar reads: a fancy index and a sum cost 10x more
        return float(qpos[self._finger_a] + qpos[self._finger_b])

    @property
    def grasped(self) -> str | None:
        """The body held by the weld, if any."""
        return self._grasped

    @property
    def graspable(self) -> tuple[str, ...]:
        """Bodies :meth:`grasp` can hold (those with a ``grasp_<body>`` weld in the scene)."""
        return tuple(self._welds)

    def command(self, command: str | float) -> None:
        """Command the finger servos: ``"open"``, ``"close"`` or a pad distance [m] in [0, 0.08].

        Raises:
            SimError: any other command.
        """
        if command == GripperAction.OPEN:
            width = 2 * GRIPPER_STROKE
        elif command == GripperAction.CLOSE:
            width = 0.0
        elif (
            isinstance(command, int | float)
            and not isinstance(command, bool)
            and 0.0 <= command <= 2 * GRIPPER_STROKE
        ):
            width = float(command)
        else:
            raise SimError(
                f"unknown gripper command {command!r}",
                value=command,
                allowed=(GripperAction.OPEN.value, GripperAction.CLOSE.value,
                         f"a width in [0, {2 * GRIPPER_STROKE}] m"),
            )
        self._data.ctrl[self._finger_act] = width / 2

    def grasp(self, body: str, *, max_distance: float) -> None:
        """Close the fingers and weld ``body`` to the gripper where it is now.

        Raises:
            SimError: unknown body, or the body is farther than ``max_distance`` [m] from the TCP.
        """
        if body not in self._welds:
            raise SimError(f"cannot grasp {body!r}", value=body, allowed=list(self._welds))
        m, d = self._model, self._data
        eq = self._welds[body]
        body1, body2 = int(m.eq_obj1id[eq]), int(m.eq_obj2id[eq])
        distance = float(np.linalg.norm(d.xpos[body2] - d.site_xpos[self._tcp_id]))
        if distance > max_distance:
            raise SimError(
                f"{body!r} is {distance:.3f} m from the TCP, farther than {max_distance} m",
                value=distance,
                allowed=max_distance,
            )
        # Weld data: anchor (in body2), relative position (in body1), relative quat, torquescale.
        rel_pos = np.zeros(3)
        mujoco.mju_mulMatTVec3(rel_pos, d.xmat[body1], d.xpos[body2] - d.xpos[body1])
        mujoco.mju_negQuat(self._inv_quat, d.xquat[body1])
        mujoco.mju_mulQuat(self._rel_quat, self._inv_quat, d.xquat[body2])
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = rel_pos
        m.eq_data[eq, 6:10] = self._rel_quat
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1
        self._grasped = body
        self.command(GripperAction.CLOSE)
        self._on_change()

    def release(self, *, open_gripper: bool = True) -> None:
        """Drop whatever is grasped (deactivate the weld) and, by default, open the fingers."""
        self.drop()
        if open_gripper:
            self.command(GripperAction.OPEN)
        self._on_change()

    def drop(self) -> None:
        """Deactivate every weld (without calling ``on_change``: the caller recomputes)."""
        for eq in self._welds.values():
            self._data.eq_active[eq] = 0
        self._grasped = None

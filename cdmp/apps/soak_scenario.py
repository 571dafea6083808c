"""The soak's task: three generated demonstrations (joint-space minimum-jerk motions between
IK poses, the TCP pose by forward kinematics), the wall that blocks the first, the five-step
task over them, and storing and learning them in a cell."""

from __future__ import annotations

import time

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.errors import SupervisorError
from cdmp.protocol import GripperAction, Space
from cdmp.robot.kinematics import Kinematics
from generator import make_continuous

__all__ = ["PRIMITIVES", "WALL", "make_demos", "soak_task", "prepare"]

PRIMITIVES = ("soak-out", "soak-lift", "soak-home")
WALL = "soak-wall"
"""The wall obstacle's name."""


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def make_demos(duration: float = 2.0, rate: float = 1000.0) -> tuple[dict, dict]:
    """The three demonstrations of the soak task (library ``demo`` bodies) and the wall that
    blocks the first: ``({name: body}, obstacle args)``.

    From the home pose: 25 cm sideways (+y), 10 cm up, back home; each a minimum-jerk
    joint-space motion between IK solutions, the TCP pose by forward kinematics.
    """
    kin = Kinematics.from_mjcf()
    q = np.array(kin.q_home, float)
    p_home, quat = kin.fk(q)
    targets = [p_home + np.array([0.0, 0.25, 0.0]), p_home + np.array([0.0, 0.25, 0.10]),
               p_home]
    n = int(round(duration * rate)) + 1
    t = np.linspace(0.0, duration, n)
    s = _min_jerk(n)
    demos, first_path = {}, None
    for k, (name, target) in enumerate(zip(PRIMITIVES, targets, strict=True)):
        q_goal = np.array(kin.q_home, float) if k == len(PRIMITIVES) - 1 else np.asarray(
            kin.ik(q, target, quat)[0], float)
        qs = q[None, :] + s[:, None] * (q_goal - q)[None, :]
        y = np.empty((n, 14))
        y[:, :7] = qs
        for i in range(n):
            pos, qu = kin.fk(qs[i])
            y[i, 7:10] = pos
            y[i, 10:14] = qu
        y[:, 10:14] = make_continuous(y[:, 10:14])
        demos[name] = {
            "t": t, "Y": y, "groups": {"joints": 7, "position": 3, "quaternion": "quaternion"},
            "columns": [f"q{i}" for i in range(1, 8)] + ["x", "y", "z", "qw", "qx", "qy", "qz"],
            "rate_hz": rate, "duration": duration, "mean_tcp_force": 0.0,
            "max_tcp_force": 0.0, "source": "generated", "label": f"soak {name}",
            "recorded_at": time.time(),
        }
        if first_path is None:
            first_path = y[:, 7:10].copy()
        q = q_goal
    # a wall across the first motion, 56 % of the way along (as the supervisor scenario's)
    progress = (first_path[:, 1] - first_path[0, 1]) / (first_path[-1, 1] - first_path[0, 1])
    at = first_path[int(np.argmin(np.abs(progress - 0.56)))]
    wall = {"name": WALL, "shape": "box", "size": [0.1, 0.02, 0.15], "pos": at.tolist()}
    return demos, wall


def soak_task() -> dict:
    """The five-step task: out, close the gripper, lift, open it, home."""
    step = {"kind": "primitive", "space": Space.TASK, "threshold": 0.005, "timeout": 20.0}
    return {"name": "soak", "description": "cdmp bench soak", "steps": [
        {**step, "primitive": PRIMITIVES[0]},
        {"kind": "gripper", "action": GripperAction.CLOSE},
        {**step, "primitive": PRIMITIVES[1]},
        {"kind": "gripper", "action": GripperAction.OPEN},
        {**step, "primitive": PRIMITIVES[2]},
    ]}


def prepare(cell: Cell, demos: dict, *, attempts: int = 3) -> None:
    """Store the demonstrations in the cell's library and have its supervisor learn them.
    A learn the supervisor interrupted (the driver state went stale while it learned: a VM
    stall of the real-time run) is tried again, up to ``attempts`` times in all.

    Raises:
        LibraryError, SupervisorError: the library or the supervisor refused.
    """
    for name, body in demos.items():
        cell.library.put("demo", name, body, label=body["label"])
        for attempt in range(attempts):
            try:
                cell.learn(name, name=name, label=body["label"])
                break
            except SupervisorError as e:
                if "interrupted" not in str(e) or attempt == attempts - 1:
                    raise
                time.sleep(1.0)


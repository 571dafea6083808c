"""A task whose goal moves while it runs (thesis 5.4, the online goal change).

Starts its own lockstep sim cell on a free port, teaches a 15 cm reach by the simulated hand,
runs it as a one-step task and, a second into the motion, moves the goal 6 cm further along
+X with ``cell.goal``: the DMP bends its path towards the new goal smoothly and ends there.

    python examples/goal_change.py
"""

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.protocol import Mode, Space


def main() -> None:
    with Cell.launch(lockstep=True) as cell:
        cell.mode(Mode.HAND_GUIDANCE)
        cell.teach("reach", cell.path_from_here([(0.0, 0.15, -0.05)], [2.5]))
        taught_end = np.array(cell.state().tcp_pose[:3])
        cell.learn("reach")
        cell.mode(Mode.IDLE)
        cell.sim.reset()
        cell.wait_robot(0.3)

        task = {"name": "reach-and-adapt", "steps": [
            {"kind": "primitive", "primitive": "reach", "space": Space.TASK,
             "threshold": 0.005, "timeout": 60.0}]}
        cell.run(task)
        cell.wait_mode(Mode.AUTONOMOUS)
        cell.wait_robot(1.0)
        new_goal = taught_end + np.array([0.06, 0.0, 0.0])
        cell.goal(new_goal)  # x, y, z [m]; the orientation stays the learned one
        print(f"goal moved to {np.round(new_goal, 3).tolist()} at phase "
              f"{cell.generator().phase:.2f}")
        cell.wait_mode(Mode.IDLE, timeout=120)
        end = np.array(cell.state().tcp_pose[:3])
        done = any(e.kind == "task_done" for e in cell.events())
        print(f"task {'done' if done else 'NOT done'}: ended "
              f"{np.linalg.norm(end - new_goal) * 1e3:.1f} mm from the new goal "
              f"({np.linalg.norm(end - taught_end) * 1e3:.0f} mm from the taught one)")


if __name__ == "__main__":
    main()

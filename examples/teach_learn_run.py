"""Teach, learn, run: the whole loop of compliant-dmp in a few lines.

Starts its own cell (MuJoCo driver on the lockstep clock, generator, library in a temporary
folder, supervisor) on a free loopback port; the simulated operator's hand guides the TCP
12 cm sideways and 8 cm down in HAND_GUIDANCE while the supervisor records; the recording is
learned into a DMP; the robot is put back at home and runs the primitive on its own.

    python examples/teach_learn_run.py
"""

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.protocol import Mode, Space


def main() -> None:
    with Cell.launch(lockstep=True) as cell:
        start = np.array(cell.state().tcp_pose[:3])
        cell.mode(Mode.HAND_GUIDANCE)
        path = cell.path_from_here([(0.06, 0.06, -0.04), (0.06, 0.06, -0.04)], [1.2, 1.2])
        demo = cell.teach("reach", path)  # the hand guides the arm; the supervisor records
        print(f"taught 'reach': {demo['duration']:.2f} s, mean hand force "
              f"{demo['mean_tcp_force']:.1f} N")
        # where the demonstration ended, as recorded (the arm, let go, coasts on after it)
        taught_end = np.array(cell.library.get("demo", "reach")["Y"][-1][7:10])
        learned = cell.learn("reach")
        print(f"learned 'reach' in {learned['learn_ms']:.1f} ms, "
              f"max RMSE {max(learned['rmse']):.1e}")

        cell.mode(Mode.IDLE)
        cell.sim.reset()  # back home: the driver holds the new pose
        cell.wait_robot(0.3)
        cell.run(primitive="reach", space=Space.TASK, threshold=0.005)
        cell.wait_mode(Mode.AUTONOMOUS)
        cell.wait_mode(Mode.IDLE, timeout=120)
        end = np.array(cell.state().tcp_pose[:3])
        kinds = [e.kind for e in cell.events()]
        print(f"ran 'reach' from {np.round(start, 3).tolist()}: ended "
              f"{np.linalg.norm(end - taught_end) * 1e3:.1f} mm from the taught end "
              f"({'task_done' if 'task_done' in kinds else 'no task_done event'})")


if __name__ == "__main__":
    main()

"""How far the arm goes on in HAND_GUIDANCE once the simulated hand has finished guiding it
(``examples/teach_learn_run.py``'s demonstration: 12 cm sideways and 8 cm down in 2.4 s).

Launches a lockstep cell (``--ideal`` without the sensor model), teaches the demonstration,
then prints every 0.25 s of robot time for 2 s how far the TCP is from where it was when the
recording stopped [mm] and the TCP force [N], and how far that pose was from the recorded
demonstration's last sample [mm]. A comparison with "the TCP once the teach returned" depends
on how much robot time passed before it was read (the example's test failed once at 26.8 mm).

    .venv/bin/python scripts/measure/hand_release_coast.py [--ideal]
"""

from __future__ import annotations

import argparse

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.protocol import Mode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ideal", action="store_true", help="exact force (no sensor model)")
    args = ap.parse_args()
    with Cell.launch(lockstep=True, ideal_sensing=args.ideal, record=True) as cell:  # 1 ms
        cell.mode(Mode.HAND_GUIDANCE)
        path = cell.path_from_here([(0.06, 0.06, -0.04), (0.06, 0.06, -0.04)], [1.2, 1.2])
        demo = cell.teach("reach", path)
        st = cell.state()
        at_stop = np.array(st.tcp_pose[:3])
        recorded = np.array(cell.library.get("demo", "reach")["Y"][-1][7:10])
        print(f"demonstration {demo['duration']:.2f} s; TCP read at robot time "
              f"{st.robot_time:.3f} s, {np.linalg.norm(at_stop - recorded) * 1e3:.2f} mm from "
              "the recorded last sample")
        for _ in range(8):
            cell.wait_robot(0.25)
            s = cell.state()
            away = np.linalg.norm(s.tcp_pose[:3] - at_stop) * 1e3
            print(f"  t {s.robot_time:6.3f} s: {away:6.2f} mm from there, "
                  f"|F| {np.linalg.norm(s.wrench_tcp[:3]):5.2f} N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

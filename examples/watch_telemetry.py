"""Watch the robot's state stream with a plain Zenoh subscriber (what ``cdmp telemetry`` does).

Starts its own lockstep sim cell on a free port, opens a second, independent Zenoh session
from the cell's bus profile (``cdmp.bus.make_config``), subscribes to ``<ns>/driver/state``
(one msgpack message every robot cycle, 1 kHz) and decodes a few samples while the simulated
hand pushes the TCP: robot time, joint 1, the TCP position and the force at the TCP.

    python examples/watch_telemetry.py
"""

import queue

import numpy as np
import zenoh

from cdmp.apps.cell import Cell
from cdmp.bus import make_config
from cdmp.protocol import DriverState, Keys, Mode, decode


def main() -> None:
    with Cell.launch(lockstep=True) as cell:
        samples: queue.Queue[bytes] = queue.Queue()
        with zenoh.open(make_config(None, port=cell.port)) as session:
            sub = session.declare_subscriber(  # the callback only stores (the bus rule)
                Keys("iiwa").driver_state, lambda s: samples.put(s.payload.to_bytes()))
            cell.mode(Mode.HAND_GUIDANCE)
            cell.sim.wrench("tcp", [0.0, 3.0, 0.0, 0.0, 0.0, 0.0], duration=1.0)
            for _ in range(6):
                cell.wait_robot(0.3)
                while samples.qsize() > 1:  # keep only the newest
                    samples.get_nowait()
                s = decode(samples.get(timeout=10), DriverState)
                print(f"state seq {s.seq}: t {s.robot_time:6.3f} s  q1 {s.q[0]:+.4f} rad  "
                      f"TCP {np.round(s.tcp_pose[:3], 3).tolist()} m  "
                      f"|F| {np.linalg.norm(s.wrench_tcp[:3]):5.2f} N")
            sub.undeclare()
            cell.mode(Mode.IDLE)
        print("watched 6 driver states")


if __name__ == "__main__":
    main()

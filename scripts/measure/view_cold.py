"""CPU cost of each part of a ``cdmp view`` tick warm (a tight loop) and cold (one call after
each sleep of a tick's period, as in the view's loop: on a machine running other processes
the caches have been used by them in between).

Each part runs ``--n`` times per way on random configurations (not the tests' data), timed by
the thread's CPU time (``time.thread_time_ns``) around the one call; prints the median [us]
per part and way, and the load average. Parts: ``decode`` (a DriverState's bytes),
``numpy_transforms`` (``LinkFrames.transforms``, numpy), ``pinocchio_tcp`` (``LinkFrames.world``
of the TCP), ``python_rows`` and ``python_tcp`` (``LinkFrames.rows``, ``root_pose``: what the
view uses), ``sdk_tf`` (``/tf`` as the SDK's message objects, encoded by the SDK) and
``writer_tf`` (``ProtoWriter.frame_transforms``: what the view sends), ``state`` (the view's
whole ``Scene.state`` of a moving arm, with the plots' and the arrow's encoding).

Usage::

    nice -n 10 .venv/bin/python scripts/measure/view_cold.py --n 150
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from foxglove import messages as fm

from cdmp import protocol as P
from cdmp.apps.view import _dumps
from cdmp.apps.view_native import NativeSpelling, ProtoWriter
from cdmp.record.scene import Scene


def _states(n: int, rng) -> list[bytes]:
    z = np.zeros(7)
    return [P.encode(P.DriverState(
        seq=i, stamp=time.time(), robot_time=i * 0.02, q=rng.uniform(-2, 2, 7), qd=z,
        tau_measured=z, tau_ext=z, wrench_tcp=rng.normal(0, 5, 6),
        tcp_pose=np.array([0.5, 0, 0.5, 1, 0, 0, 0.0]), q_cmd=rng.uniform(-2, 2, 7),
        last_command_seq=i, status=P.DriverStatus.COMMANDING, clock=P.ClockMode.REALTIME,
        driver="sim", gripper=float(rng.uniform()))) for i in range(n)]


def _sdk_tf(joints, stamp: float, rows) -> bytes:
    sec, nsec = divmod(round(stamp * 1e9), 1_000_000_000)
    t = fm.Timestamp(sec, nsec)
    return fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=t, parent_frame_id=j.parent, child_frame_id=j.child,
        translation=fm.Vector3(x=x, y=y, z=z), rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))
        for j, (x, y, z, qw, qx, qy, qz) in zip(joints, rows, strict=True)]).encode()


def _state(scene: Scene, payload: bytes) -> None:
    for topic, body in scene.state(P.decode(payload, P.DriverState)):
        if isinstance(body, dict):
            _dumps(topic, body)
        elif not isinstance(body, bytes):
            body.encode()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=150, help="calls per part and way (150)")
    ap.add_argument("--sleep", type=float, default=1 / 30, help="the cold way's sleep [s]")
    args = ap.parse_args()
    rng = np.random.default_rng(7)
    payloads = _states(args.n, rng)
    scene = Scene(spelling=NativeSpelling())
    frames = scene.frames
    writer = ProtoWriter(frames.joints)
    states = [P.decode(p, P.DriverState) for p in payloads]
    qs = [s.q for s in states]
    rows = [frames.rows(q.tolist(), 0.5) for q in qs]
    parts = {
        "decode": lambda i: P.decode(payloads[i], P.DriverState),
        "numpy_transforms": lambda i: frames.transforms(qs[i], 0.5).tolist(),
        "pinocchio_tcp": lambda i: frames.world(qs[i], "tcp", 0.5),
        "python_rows": lambda i: frames.rows(qs[i].tolist(), 0.5),
        "python_tcp": lambda i: frames.root_pose(frames.rows(qs[i].tolist(), 0.5), "tcp"),
        "sdk_tf": lambda i: _sdk_tf(frames.joints, states[i].stamp, rows[i]),
        "writer_tf": lambda i: writer.frame_transforms(ProtoWriter.time(states[i].stamp),
                                                       rows[i]),
        "state": lambda i: _state(scene, payloads[i]),
    }
    out: dict = {"n": args.n, "load0": Path("/proc/loadavg").read_text().split()[:3]}
    for way, sleep in (("warm", 0.0), ("cold", args.sleep)):
        out[way] = {}
        for name, part in parts.items():
            part(0)
            costs = []
            for i in range(args.n):
                t0 = time.thread_time_ns()
                part(i)
                costs.append(time.thread_time_ns() - t0)
                if sleep:
                    time.sleep(sleep)
            out[way][name] = round(float(np.median(costs)) / 1e3, 1)
    out["load1"] = Path("/proc/loadavg").read_text().split()[:3]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

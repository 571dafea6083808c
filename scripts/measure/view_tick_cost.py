"""CPU cost of one ``cdmp view`` tick's work on one DriverState: decode, the scene's forward
kinematics and the encoding of every state channel (``/tf``, TCP poses, wrench, joints,
contact), three ways: ``json`` (every channel JSON, as recordings spell them and as the view
did before), ``native`` (what the view does: the 3D channels as protobuf bytes of
``view_native.ProtoWriter``, the plots JSON by msgspec) and ``held`` (a held arm: decode,
the wrench arrow and the plots).

Usage::

    nice -n 10 .venv/bin/python scripts/measure/view_tick_cost.py --n 2000

Prints the mean CPU time per state [us] (``time.process_time``) and what it makes of one core
at 30 Hz, per way. The states are random configurations with a random wrench (not the tests'
data). A tight loop keeps caches warm: inside the view, a tick every 33 ms costs more.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from cdmp import protocol as P
from cdmp.apps.view import _dumps as view_dumps  # the view's JSON (msgspec for the plots)
from cdmp.apps.view_native import NativeSpelling
from cdmp.record.scene import Scene


def _json(topic: str, body: dict) -> bytes:
    return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()


def _cost(scene: Scene, payloads: list[bytes], spatial: bool, dumps) -> float:
    """Mean CPU time per state [s]."""
    t0 = time.process_time()
    for payload in payloads:
        for topic, body in scene.state(P.decode(payload, P.DriverState), arm=spatial):
            if isinstance(body, dict):
                dumps(topic, body)
            elif not isinstance(body, bytes):  # ProtoWriter's bytes are what is sent
                body.encode()
    return (time.process_time() - t0) / len(payloads)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="states (2000)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    z = np.zeros(7)
    payloads = [P.encode(P.DriverState(
        seq=i, stamp=time.time(), robot_time=i * 1e-3, q=rng.uniform(-2, 2, 7), qd=z,
        tau_measured=z, tau_ext=z, wrench_tcp=rng.normal(0, 5, 6),
        tcp_pose=np.array([0.5, 0, 0.5, 1, 0, 0, 0.0]), q_cmd=rng.uniform(-2, 2, 7),
        last_command_seq=i, status=P.DriverStatus.COMMANDING, clock=P.ClockMode.REALTIME,
        driver="sim", gripper=0.5)) for i in range(args.n)]
    out: dict = {"states": args.n}
    for way, scene, spatial, dumps in (
            ("json", Scene(), True, _json),
            ("native", Scene(spelling=NativeSpelling()), True, view_dumps),
            ("held", Scene(spelling=NativeSpelling()), False, view_dumps)):
        _cost(scene, payloads[:50], spatial, dumps)  # warm up
        per = _cost(scene, payloads, spatial, dumps)
        out[way] = {"cpu_us_per_state": round(per * 1e6, 1),
                    "pct_of_one_core_at_30_hz": round(100 * per * 30, 2)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

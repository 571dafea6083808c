"""Issue 15 item 1: encode + decode cost of the hot messages, in-process, against plain
msgpack of the same fields as lists (the reference, from the same run).

The DriverState is the one ``cdmp bench bus`` sends. Best and median of 31 rounds of 4000
calls each, garbage collection off while timing.

    .venv/bin/python scripts/measure/codec.py
    PYTHONPATH=<a checkout of 0ce4edc> .venv/bin/python scripts/measure/codec.py   # before
"""

from __future__ import annotations

import dataclasses
import gc
import time
import timeit

import msgpack
import numpy as np

from cdmp import protocol as P

try:
    from cdmp.apps.bench_bus import _sample_state
except ImportError:  # an older tree (PYTHONPATH=<checkout of 0ce4edc>): the bench sat in cdmp/
    from cdmp.bench_bus import _sample_state


def command() -> P.JointCommand:
    rng = np.random.default_rng(1)
    return P.JointCommand(seq=12345, stamp=time.time(), q_des=rng.uniform(-1, 1, 7),
                          stiffness=np.full(7, 300.0), damping_ratio=np.full(7, 0.7),
                          state_seq=12344)


def telemetry() -> P.GeneratorTelemetry:
    rng = np.random.default_rng(2)
    return P.GeneratorTelemetry(seq=12345, stamp=time.time(), robot_time=12.345,
                                state=P.GeneratorState.RUNNING, phase=0.4, alpha=0.1,
                                q_des=rng.uniform(-1, 1, 7), q=rng.uniform(-1, 1, 7),
                                y=rng.uniform(-1, 1, 7), force=3.0, error=0.01,
                                manipulability=0.08)


def as_lists(msg) -> dict:
    out = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        out[f.name] = v.tolist() if isinstance(v, np.ndarray) else getattr(v, "value", v)
    return out


def timed(fn, n: int = 4000, rounds: int = 31) -> tuple[float, float]:
    for _ in range(2000):
        fn()
    per = []
    gc.disable()
    try:
        per = sorted(timeit.timeit(fn, number=n) / n * 1e6 for _ in range(rounds))
    finally:
        gc.enable()
    return per[0], per[len(per) // 2]


def main() -> None:
    print(f"{'message':20s} {'codec':14s} {'bytes':>5s} {'min':>7s} {'median':>7s}  "
          "[us, encode + decode]")
    for msg in (_sample_state(12345), command(), telemetry()):
        cls = type(msg)
        payload = P.encode(msg)
        if P.decode(payload, cls).seq != msg.seq:
            raise SystemExit(f"{cls.__name__} does not round-trip")
        best, median = timed(lambda m=msg, c=cls: P.decode(P.encode(m), c))
        print(f"{cls.__name__:20s} {'cdmp':14s} {len(payload):5d} {best:7.2f} {median:7.2f}")
        plain = as_lists(msg)
        packed = msgpack.packb(plain)
        best, median = timed(lambda d=plain: msgpack.unpackb(msgpack.packb(d)))
        print(f"{'':20s} {'plain msgpack':14s} {len(packed):5d} {best:7.2f} {median:7.2f}")


if __name__ == "__main__":
    main()

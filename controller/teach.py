"""The teaching pipeline: record -> demonstration -> learn -> labelled primitive.

:class:`Recorder` keeps every DriverState of a hand-guided demonstration (robot rate): joints,
TCP position and orientation, and the TCP force. :func:`build_demo` turns it into the
library's ``demo`` body (orientation made sign-continuous, 4.1.2.3); :func:`learn` fits it into
a primitive holding both joint-space and task-space DOFs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cdmp.errors import SupervisorError
from cdmp.protocol import DriverState
from generator import fit, make_continuous

__all__ = ["Recorder", "DEMO_GROUPS", "build_demo", "learn", "demo_arrays"]

DEMO_GROUPS: dict[str, Any] = {"joints": 7, "position": 3, "quaternion": "quaternion"}
"""Columns of a demonstration: q1..q7 [rad], x y z [m], qw qx qy qz."""

_COLS = 14


class Recorder:
    """Accumulates DriverStates into preallocated, growing arrays.

    Args:
        max_seconds: refuse to record longer than this [s] of robot time.
        started_at: when the recording started [s since epoch] (default: now).
    """

    def __init__(self, *, max_seconds: float = 600.0, rate_hint: float = 1000.0,
                 started_at: float | None = None) -> None:
        self.max_seconds = max_seconds
        self._cap = 4096
        self._t = np.empty(self._cap)
        self._y = np.empty((self._cap, _COLS))
        self._force = np.empty(self._cap)
        self._n = 0
        self._last_time = -np.inf
        self.started_at = time.time() if started_at is None else started_at

    def __len__(self) -> int:
        return self._n

    @property
    def duration(self) -> float:
        return float(self._t[self._n - 1] - self._t[0]) if self._n > 1 else 0.0

    def add(self, st: DriverState) -> bool:
        """Record one state (duplicates and out-of-order states are skipped)."""
        if st.robot_time <= self._last_time:
            return False
        if self._n and st.robot_time - self._t[0] > self.max_seconds:
            raise SupervisorError(f"demonstration longer than {self.max_seconds} s",
                                  value=float(st.robot_time - self._t[0]),
                                  allowed=f"<= {self.max_seconds} s")
        if self._n == self._cap:
            self._cap *= 2
            self._t = np.resize(self._t, self._cap)
            self._y = np.resize(self._y, (self._cap, _COLS))
            self._force = np.resize(self._force, self._cap)
        i = self._n
        self._t[i] = st.robot_time
        self._y[i, :7] = st.q
        self._y[i, 7:] = st.tcp_pose
        w = st.wrench_tcp
        self._force[i] = float(np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
        self._n += 1
        self._last_time = st.robot_time
        return True

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._n
        return self._t[:n].copy(), self._y[:n].copy(), self._force[:n].copy()


def build_demo(rec: Recorder, *, label: str = "", min_samples: int = 50,
               motion_threshold: float = 0.002) -> dict[str, Any]:
    """The library body of a recorded demonstration.

    Leading and trailing still parts (TCP speed under ``motion_threshold`` m/s... measured as
    displacement from the first / last sample under 1 mm) are trimmed, so the primitive's
    duration is the motion's.

    Raises:
        SupervisorError: too short, or the arm did not move.
    """
    t, y, force = rec.arrays()
    if t.size < min_samples:
        raise SupervisorError(f"demonstration has {t.size} samples, at least {min_samples} "
                              "are needed", value=int(t.size))
    pos = y[:, 7:10]
    moved_from_start = np.linalg.norm(pos - pos[0], axis=1) > 1e-3
    moved_from_end = np.linalg.norm(pos - pos[-1], axis=1) > 1e-3
    joints_moved = np.max(np.abs(y[:, :7] - y[0, :7]), axis=1) > 1e-3
    if not (moved_from_start.any() or joints_moved.any()):
        raise SupervisorError("the arm did not move during the demonstration")
    first = int(np.argmax(moved_from_start | joints_moved))
    last = len(t) - 1 - int(np.argmax((moved_from_end | (
        np.max(np.abs(y[:, :7] - y[-1, :7]), axis=1) > 1e-3))[::-1]))
    first = max(first - 1, 0)
    last = min(last + 1, len(t) - 1)
    if last - first + 1 < min_samples:
        first, last = 0, len(t) - 1
    t, y, force = t[first:last + 1], y[first:last + 1], force[first:last + 1]
    y[:, 10:14] = make_continuous(y[:, 10:14])
    moving = force[1:]
    return {
        "t": t - t[0],
        "Y": y,
        "groups": {"joints": 7, "position": 3, "quaternion": "quaternion"},
        "columns": [f"q{i}" for i in range(1, 8)] + ["x", "y", "z", "qw", "qx", "qy", "qz"],
        "rate_hz": float((len(t) - 1) / (t[-1] - t[0])) if t[-1] > t[0] else 0.0,
        "duration": float(t[-1] - t[0]),
        "mean_tcp_force": float(moving.mean()) if moving.size else 0.0,
        "max_tcp_force": float(force.max()) if force.size else 0.0,
        "source": "hand_guidance",
        "label": label,
        "recorded_at": rec.started_at,
    }


def demo_arrays(body: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """``(t, Y, groups)`` of a demo body read from the library (validated)."""
    try:
        t = np.asarray(body["t"], dtype=float)
        y = np.asarray(body["Y"], dtype=float)
        groups = dict(body.get("groups") or DEMO_GROUPS)
    except (KeyError, TypeError, ValueError) as e:
        raise SupervisorError(f"not a demonstration body: {e}") from None
    if t.ndim != 1 or y.ndim != 2 or y.shape[0] != t.shape[0]:
        raise SupervisorError(f"demonstration arrays disagree: t {t.shape}, Y {y.shape}")
    return t, y, groups


def learn(body: dict[str, Any], *, n_kernels: int = 50, **params) -> tuple[Any, dict]:
    """Fit a demo body into a primitive. Returns ``(primitive, fit report)``."""
    t, y, groups = demo_arrays(body)
    t0 = time.perf_counter()
    prim = fit(t, y, n_kernels=n_kernels, groups=groups, **params)
    prim.rmse  # the reproduction error is part of learning here: read (computed) in the time  # noqa: B018
    learn_ms = (time.perf_counter() - t0) * 1e3
    report = {
        "learn_ms": learn_ms,
        "n_samples": int(t.size),
        "duration": float(t[-1] - t[0]),
        "n_kernels": n_kernels,
        "rmse": [float(v) for v in np.asarray(prim.rmse).ravel()],
        "dof_names": list(prim.dof_names),
    }
    return prim, report

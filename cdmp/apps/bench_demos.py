"""Recorded-style demonstrations for ``cdmp bench dmp``, regenerated from a seed at bench start.

Nothing is stored on disk: every case is rebuilt in-process, deterministic for a seed.

- :func:`hand_2d`: short 2-D demonstrations shaped like a recorded hand trajectory: minimum-jerk
  strokes [m] between seeded via-points, with pauses (the hand stands still 80-250 ms between
  strokes), white sensor noise (0.2 mm standard deviation) and uneven sample times (a 1 kHz
  clock whose periods vary uniformly by +-30 %, the times the recorder stamped); about 1000
  samples each. :func:`generator.fit` resamples such a time vector to a uniform grid.
- :func:`sim_guided`: hand-guided 14-DOF demonstrations recorded from the MuJoCo sim the way
  ``cdmp teach`` records them: the real sim backend (:class:`drivers.mujoco.driver.SimBackend`,
  default noisy torque sensing) under the generator's hand-guidance follow law
  (:class:`generator.handguide.HandGuidance`, Table 5.2 stiffness and damping ratios),
  pushed along seeded TCP waypoints (with a pause mid-way) by the sim's scripted hand (the
  ``<ns>/sim/hand`` op's :class:`drivers.mujoco.hand.ScriptedHand`); every 1 ms state goes
  into the supervisor's :class:`controller.teach.Recorder`, and
  :func:`controller.teach.build_demo` trims it into the library's demo body (joints [rad],
  TCP position [m], TCP quaternion w x y z, base frame). The bus between the processes is
  left out (the states are the driver's, one per cycle, in lockstep: their robot times are
  uniform, as the sim's are over the bus), and so is the driver's command guard: the
  setpoints are those of the follow law, which the guard passes in a teach.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from controller.teach import DEMO_GROUPS, Recorder, build_demo
from drivers.contract import Setpoint
from drivers.mujoco.driver import SimBackend
from generator.handguide import D_FREE, HandGuidance

__all__ = ["Demo", "hand_2d", "sim_guided"]


class Demo(NamedTuple):
    """One benchmark demonstration: times [s], samples ``(N, D)``, DOF groups, description."""

    name: str
    t: np.ndarray
    y: np.ndarray
    groups: dict | None
    what: str


def _min_jerk(u: np.ndarray) -> np.ndarray:
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def hand_2d(seed: int, *, n: int = 1000, rate: float = 1000.0, noise: float = 2e-4,
            jitter: float = 0.3) -> Demo:
    """A 2-D hand-like demonstration of ``n`` samples (see the module doc).

    Args:
        seed: the random seed (via-points, pause lengths, noise, sample-time jitter).
        n: samples; rate: nominal sample rate [Hz]; noise: sensor noise std [m];
        jitter: relative spread of the sample periods (uniform, +-).
    """
    rng = np.random.default_rng(seed)
    periods = (1.0 + jitter * rng.uniform(-1.0, 1.0, n - 1)) / rate
    t = np.concatenate([[0.0], np.cumsum(periods)])
    duration = float(t[-1])
    # strokes and pauses filling the duration: 3-4 strokes, a pause after all but the last
    n_strokes = int(rng.integers(3, 5))
    pauses = rng.uniform(0.08, 0.25, n_strokes - 1)
    moving = duration - pauses.sum()
    weights = rng.uniform(0.7, 1.3, n_strokes)
    strokes = moving * weights / weights.sum()
    via = np.cumsum(rng.normal(0.0, 0.08, (n_strokes + 1, 2)), axis=0)  # [m]
    edges = [0.0]
    for i in range(n_strokes):
        edges.append(edges[-1] + strokes[i])
        if i < n_strokes - 1:
            edges.append(edges[-1] + pauses[i])
    y = np.empty((n, 2))
    seg = np.searchsorted(np.asarray(edges), t, side="right") - 1
    seg = np.clip(seg, 0, len(edges) - 2)
    for k in range(len(edges) - 1):
        rows = seg == k
        if k % 2 == 0:  # a stroke
            i = k // 2
            u = (t[rows] - edges[k]) / (edges[k + 1] - edges[k])
            y[rows] = via[i] + _min_jerk(np.clip(u, 0.0, 1.0))[:, None] * (via[i + 1] - via[i])
        else:  # a pause at the stroke's end
            y[rows] = via[k // 2 + 1]
    y += rng.normal(0.0, noise, y.shape)
    return Demo(f"hand 2-D #{seed}", t, y, None,
                f"{n} samples, {n_strokes} strokes, {n_strokes - 1} pauses, "
                f"noise {noise * 1e3:g} mm, periods +-{jitter * 100:g} %")


class _State:
    """What :class:`controller.teach.Recorder` reads of a DriverState."""

    __slots__ = ("robot_time", "q", "tcp_pose", "wrench_tcp")


def sim_guided(seed: int, *, duration: float = 3.0, pause: float = 0.4,
               reach: float = 0.15) -> Demo:
    """A hand-guided 14-DOF demonstration recorded from the sim (see the module doc).

    Args:
        seed: the random seed (the waypoints).
        duration: the hand's guided time [s] (plus ``pause`` mid-way and its 0.3 s hold).
        pause: how long the hand stands still half way [s].
        reach: scale of the TCP displacements [m].
    """
    rng = np.random.default_rng(seed)
    backend = SimBackend()
    measured = backend.open()
    try:
        p0 = np.array(measured.tcp_pose[:3])
        q0 = np.array(measured.tcp_pose[3:])
        half = duration / 2.0
        mid = p0 + rng.uniform(-reach, reach, 3) * (1.0, 1.0, 0.5)
        end = mid + rng.uniform(-reach, reach, 3) * (1.0, 1.0, 0.5)
        waypoints = [[0.0, *p0, *q0], [half, *mid, *q0], [half + pause, *mid, *q0],
                     [duration + pause, *end, *q0]]
        guide = HandGuidance(cycle=backend.dt)
        q_des = np.array(measured.q)
        guide.reset(q_des)
        rec = Recorder()
        state = _State()
        setpoint = Setpoint(q_des=q_des, stiffness=guide.k_free.copy(),
                            damping_ratio=D_FREE.copy())
        report = backend.hand.start(waypoints, hold=0.3, release=0.2)
        cycles = int(math.ceil(report["duration"] / backend.dt)) + 50
        for _ in range(cycles):
            q_des, k = guide.step(measured.q, setpoint.q_des)
            setpoint.q_des = q_des
            setpoint.stiffness = k
            measured = backend.cycle(setpoint)
            state.robot_time, state.q = measured.robot_time, measured.q
            state.tcp_pose, state.wrench_tcp = measured.tcp_pose, measured.wrench_tcp
            rec.add(state)
    finally:
        backend.close()
    body = build_demo(rec, label=f"bench {seed}")
    t = np.asarray(body["t"])
    return Demo(f"sim hand-guided 14-DOF #{seed}", t, np.asarray(body["Y"]), dict(DEMO_GROUPS),
                f"{t.size} samples, {body['duration']:.2f} s, {pause:g} s pause, "
                f"mean hand force {body['mean_tcp_force']:.1f} N")

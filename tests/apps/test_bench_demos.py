"""The benchmark's recorded-style demonstrations are deterministic per seed and have what they
promise: pauses, noise and uneven times (2-D); a real hand-guided motion from the sim with the
teach pipeline's columns (14-DOF)."""

from __future__ import annotations

import numpy as np

from cdmp.apps.bench_demos import hand_2d, sim_guided
from generator import fit


def test_hand_2d_is_deterministic_and_uneven_with_pauses():
    a, b = hand_2d(7), hand_2d(7)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.y, b.y)
    assert not np.array_equal(a.y, hand_2d(8).y)
    assert a.y.shape == (1000, 2) and a.groups is None
    dt = np.diff(a.t)
    assert dt.min() > 0.0 and dt.max() / dt.min() > 1.5  # uneven sample times
    # a pause: a run of 50 samples (> 50 ms) moving less than the noise band
    still = np.abs(np.diff(a.y, axis=0)).max(axis=1) < 2e-3
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], still, [0]]))))[::2]
    assert runs.max() >= 50
    # sensor noise: the second difference of a smooth stroke would be far below it
    assert np.std(np.diff(a.y, 2, axis=0)) > 1e-4


def test_sim_guided_records_a_hand_guided_14_dof_motion():
    d = sim_guided(3, duration=1.0, pause=0.2)
    again = sim_guided(3, duration=1.0, pause=0.2)
    assert np.array_equal(d.y, again.y)  # the sim is deterministic for a seed
    assert d.y.shape[1] == 14 and d.t[0] == 0.0
    assert np.allclose(np.diff(d.t), 1e-3)
    assert np.allclose(np.linalg.norm(d.y[:, 10:14], axis=1), 1.0, atol=1e-9)
    assert np.ptp(d.y[:, 7:10], axis=0).max() > 0.02  # the hand moved the TCP [m]
    prim = fit(d.t, d.y, n_kernels=50, groups=d.groups)
    assert prim.rmse.max() < 1e-2

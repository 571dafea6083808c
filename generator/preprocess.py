"""Demonstration preprocessing (thesis 4.1.2.1): resampling, low-pass, normalisation, derivatives.

All functions work column-wise on ``(N, F)`` arrays sampled at a uniform period ``dt`` [s].
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DmpError

__all__ = ["uniform_time", "normalize", "central_differences", "lowpass", "MIN_SAMPLES"]

MIN_SAMPLES = 5
_UNIFORM_TOL = 1e-3  # relative jitter of the sample period still treated as uniform


def uniform_time(t, y) -> tuple[float, np.ndarray]:
    """Check a time vector and return ``(dt, y)`` on a uniform grid.

    A demonstration recorded with jitter (period varying by more than 0.1 %) is linearly
    resampled onto ``N`` uniform samples between its first and last time, so the central
    differences of 4.2/4.3 apply exactly. Quaternion columns must be renormalised by the caller.

    Raises:
        DmpError: ``t`` not 1-D, too short, not finite or not strictly increasing; ``y`` not
            ``(N,)`` or ``(N, F)`` with ``t``'s ``N``.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < MIN_SAMPLES:
        raise DmpError(f"t must be 1-D with at least {MIN_SAMPLES} samples, got shape "
                       f"{t.shape!r}", value=t.shape)
    steps = t[1:] - t[:-1]
    lo = float(np.minimum.reduce(steps))  # steps.min() without its Python wrapper
    hi = float(np.maximum.reduce(steps))
    # finite steps from a finite start: every t is finite (one check instead of N)
    if not (math.isfinite(float(t[0])) and math.isfinite(hi) and lo == lo):
        raise DmpError("t contains NaN or inf", value="t")
    if lo <= 0.0:
        i = int(np.argmin(steps))
        raise DmpError(f"t must be strictly increasing; t[{i + 1}] - t[{i}] = {steps[i]!r}",
                       value=float(steps[i]))
    n = t.size
    shape = np.shape(y)
    if len(shape) not in (1, 2) or shape[0] != n:
        raise DmpError(f"y must be (N,) or (N, F) with N = {n} samples as t, got shape "
                       f"{shape!r}", value=shape)
    dt = float(t[-1] - t[0]) / (n - 1)
    if max(hi - dt, dt - lo) <= _UNIFORM_TOL * dt:
        return dt, y
    grid = t[0] + dt * np.arange(n)
    grid[-1] = t[-1]
    y = np.asarray(y, dtype=float)
    flat = y.ndim == 1
    if flat:
        y = y[:, None]
    if y.strides[1] != y.itemsize:  # the complex view below needs adjacent columns
        y = np.ascontiguousarray(y)
    out = np.empty(y.shape)
    # two columns per call: np.interp takes a complex signal and interpolates its real and
    # imaginary parts alike (to rounding), so adjacent columns are viewed as one complex one
    pairs = y.shape[1] // 2
    if pairs:
        yc = y[:, :2 * pairs].view(np.complex128)
        oc = out[:, :2 * pairs].view(np.complex128)
        for j in range(pairs):
            oc[:, j] = np.interp(grid, t, yc[:, j])
    if y.shape[1] % 2:
        out[:, -1] = np.interp(grid, t, y[:, -1])
    return float(dt), out[:, 0] if flat else out


def normalize(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean normalisation (eq. 4.1): ``(x - mean) / (max - min)`` per column.

    Returns:
        ``(x_hat, offset, scale)``; a column that does not move gets scale 1.
    """
    offset = x.mean(axis=0)
    scale = x.max(axis=0) - x.min(axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    return (x - offset) / scale, offset, scale


def central_differences(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives by central differences (eqs. 4.2, 4.3).

    Interior samples use ``(x[n+1] - x[n-1]) / 2h`` and ``(x[n+1] - 2x[n] + x[n-1]) / h^2``;
    the two end samples use the second-order one-sided stencils, so every sample is second
    order accurate.

    Args:
        x: ``(N, F)`` with N >= 4.
        dt: sample period h [s].
    """
    if x.shape[0] < 4:
        raise DmpError("need at least 4 samples for derivatives", value=x.shape[0])
    inv = 1.0 / dt
    xd = np.empty_like(x)
    xdd = np.empty_like(x)
    xd[1:-1] = (x[2:] - x[:-2]) * (0.5 * inv)
    xd[0] = (-3.0 * x[0] + 4.0 * x[1] - x[2]) * (0.5 * inv)
    xd[-1] = (3.0 * x[-1] - 4.0 * x[-2] + x[-3]) * (0.5 * inv)
    inv2 = inv * inv
    xdd[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) * inv2
    xdd[0] = (2.0 * x[0] - 5.0 * x[1] + 4.0 * x[2] - x[3]) * inv2
    xdd[-1] = (2.0 * x[-1] - 5.0 * x[-2] + 4.0 * x[-3] - x[-4]) * inv2
    return xd, xdd


def lowpass(x: np.ndarray, dt: float, cutoff: float) -> np.ndarray:
    """Zero-phase low-pass: a Gaussian kernel whose gain is -3 dB at ``cutoff`` [Hz].

    The Gaussian has no overshoot and no phase lag (the thesis asks for a low-pass before
    differentiating; a forward-backward Butterworth would need scipy). The signal is extended
    by odd reflection about each end, which keeps the end values (start and goal) and the end
    slopes exactly.

    Args:
        x: ``(N, F)``.
        dt: sample period [s].
        cutoff: -3 dB frequency [Hz], > 0 and below Nyquist.
    """
    if not (cutoff > 0.0 and math.isfinite(cutoff)) or cutoff >= 0.5 / dt:
        raise DmpError(f"lowpass cutoff must be in (0, {0.5 / dt:g}) Hz, got {cutoff!r}",
                       value=cutoff, allowed=(0.0, 0.5 / dt))
    # gain exp(-2 pi^2 sigma^2 f^2) is 1/sqrt(2) at the cutoff
    sigma = math.sqrt(math.log(2.0)) / (2.0 * math.pi * cutoff) / dt  # samples
    half = max(1, int(math.ceil(4.0 * sigma)))
    n = x.shape[0]
    half = min(half, n - 1)
    k = np.arange(-half, half + 1, dtype=float)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    kernel /= kernel.sum()
    head = 2.0 * x[0] - x[half:0:-1]
    tail = 2.0 * x[-1] - x[-2:-half - 2:-1]
    padded = np.concatenate([head, x, tail])
    out = np.empty_like(x)
    for j in range(x.shape[1]):
        out[:, j] = np.convolve(padded[:, j], kernel, mode="valid")
    return out

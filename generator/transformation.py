"""Transformation system: the spring-damper that turns the phase into motion, and its inverse.

With ``tau`` the temporal scale (1 = the demonstration's speed), position ``x``, scaled velocity
``v = tau * dx/dt``, goal ``g``, start ``x0`` and forcing ``f(s)``:

- modified (thesis eq. 3.9, Hoffmann/Pastor 2009, as integrated in 4.8)::

      tau * dv/dt = K (g - x) - D v - K (g - x0) s + K f(s)

  invariant to translations and well-behaved when ``g == x0`` or the goal crosses zero;
- classic (eq. 3.1, Ijspeert)::

      tau * dv/dt = K (g - x) - D v + (g - x0) f(s)

  kept for comparison: it cannot move when ``g == x0`` and mirrors its shape when the goal
  crosses the start.

Both share ``tau * dx/dt = v``. Integration is forward Euler exactly as eq. 4.8
(``x_{n+1} = x_n + h v_n / tau``, ``v_{n+1} = v_n + h a_n / tau``).
:func:`euler_rollout` runs that recursion for a whole open-loop rollout at once: with the phase
known in advance, the recursion is a linear time-invariant filter (one 2x2 matrix ``A`` shared by
all DOFs), evaluated in blocks with matrix products instead of a Python loop; it gives the same
numbers as stepping (to rounding).
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DmpError

__all__ = ["FORMS", "acceleration", "forcing_target", "euler_rollout", "lti_euler",
           "euler_step_limit", "SAFE_FRACTION"]

SAFE_FRACTION = 0.25  # steps beyond this fraction of the stability limit are split

FORMS = ("modified", "classic")


def check_form(form: str) -> str:
    if form not in FORMS:
        raise DmpError(f"unknown transformation form {form!r}", value=form, allowed=FORMS)
    return form


def acceleration(form, x, v, s, f, goal, start, stiffness, damping):
    """``tau * dv/dt`` of the chosen form (vectorised; ``s`` broadcasts against rows)."""
    s = np.asarray(s, dtype=float)
    if s.ndim == 1 and np.ndim(x) == 2:
        s = s[:, None]
    base = stiffness * (goal - x) - damping * v
    if check_form(form) == "modified":
        return base - stiffness * (goal - start) * s + stiffness * f
    return base + (goal - start) * f


def forcing_target(form, x, xd, xdd, s, goal, start, stiffness, damping, tau=1.0):
    """The forcing values that make the form reproduce ``x(t)`` exactly (eq. 3.10 for modified).

    Args:
        x, xd, xdd: positions, velocities [unit/s], accelerations [unit/s^2], shape ``(N, F)``.
        s: phase at each sample, ``(N,)``.
        goal, start: ``(F,)``.
        tau: temporal scale of the demonstration relative to the primitive.

    Returns:
        ``(N, F)``. For the classic form a DOF with ``goal == start`` has no defined target;
        its target is 0 (the classic form cannot represent that motion).
    """
    s = np.asarray(s, dtype=float)[:, None]
    tv = tau * xd  # v
    ta = tau * tau * xdd  # tau * dv/dt
    if check_form(form) == "modified":
        return (ta + damping * tv) / stiffness - (goal - x) + (goal - start) * s
    span = goal - start
    ok = np.abs(span) > 1e-12 * np.maximum(1.0, np.abs(goal))
    num = ta - stiffness * (goal - x) + damping * tv
    return np.where(ok, num / np.where(ok, span, 1.0), 0.0)


def euler_step_limit(stiffness: float, damping: float) -> float:
    """Largest ``c = h / tau`` for which forward Euler (4.8) on ``K, D`` is stable.

    The step matrix ``[[1, c], [-K c, 1 - D c]]`` has its eigenvalues inside the unit circle
    iff ``K c < D`` and ``K c^2 - 2 D c + 4 > 0`` (Jury's test): 0.1 for K=400, D=40 and
    0.025 for the thesis's K=50, D=80.
    """
    k, d = stiffness, damping
    limit = d / k if d > 0.0 else 1.0 / math.sqrt(k)
    disc = d * d - 4.0 * k
    if disc > 0.0:
        limit = min(limit, (d - math.sqrt(disc)) / k)  # smaller root of K c^2 - 2 D c + 4
    return limit


def _powers(a: np.ndarray, n: int) -> np.ndarray:
    """``a^m`` for m = 0..n of a 2x2 matrix, shape ``(n + 1, 2, 2)`` (by doubling)."""
    out = np.empty((n + 1, 2, 2))
    out[0] = np.eye(2)
    if n >= 1:
        out[1] = a
    m = 1
    while m < n:  # P[m+1 .. m+k] = P[1..k] @ A^m
        k = min(m, n - m)
        out[m + 1:m + 1 + k] = out[1:1 + k] @ out[m]
        m += k
    return out


def _block_lower(p: np.ndarray, n: int, row: int | None = None) -> np.ndarray:
    """Lower-triangular Toeplitz of ``p[m - 1 - k]`` for k < m < n (zeros elsewhere).

    ``row`` picks ``p[..., row, 1]`` (an ``(n, n)`` matrix); ``None`` keeps the 2x2 blocks and
    returns ``(2n, 2n)``.
    """
    idx = np.arange(n)
    lag = idx[:, None] - 1 - idx[None, :]
    mask = lag >= 0
    lag = np.where(mask, lag, 0)
    if row is not None:
        return np.where(mask, p[lag, row, 1], 0.0)
    blocks = np.where(mask[:, :, None, None], p[lag], 0.0)  # (n, n, 2, 2)
    return blocks.transpose(0, 2, 1, 3).reshape(2 * n, 2 * n)


def _block_size(n: int) -> int:
    """Block length for :func:`lti_euler`: 32, or a divisor of ``n`` in [24, 40] (no ragged
    last block). The in-block product costs ``b + 2`` multiply-adds per sample and the scan
    ``log2(n / b)`` passes; 32 is the measured optimum (thesis size: 13 x 6751)."""
    if n <= 32:
        return max(n, 1)
    if n % 32 == 0:
        return 32
    for b in (*range(31, 23, -1), *range(33, 41)):
        if n % b == 0:
            return b
    return 32


_LTI_CACHE: dict[tuple, tuple] = {}  # step matrices per (c, K, D, b, rows): fits reuse them


def _lti_constants(c: float, stiffness: float, damping: float, b: int, velocity: bool):
    """``(T, g_in, steps)`` of :func:`lti_euler`, cached: they depend only on the parameters.

    ``T`` maps a block's inputs and start state to its outputs, ``g_in`` the inputs to the next
    block's start state, ``steps`` holds ``A^b, A^2b, A^4b, ...`` for the scan (grown on use).
    """
    key = (c, stiffness, damping, b, velocity)
    hit = _LTI_CACHE.get(key)
    if hit is None:
        rows = [0, 1] if velocity else [0]
        a = np.array([[1.0, c], [-c * stiffness, 1.0 - c * damping]])
        p = _powers(a, b)
        t = np.empty((b + 2, b * len(rows)))
        for i, r in enumerate(rows):
            t[:b, i * b:(i + 1) * b] = _block_lower(p, b, r).T * c
            t[b:, i * b:(i + 1) * b] = p[:b, r, :].T
        g_in = np.ascontiguousarray(c * p[b - 1 - np.arange(b), :, 1])  # (b, 2)
        if len(_LTI_CACHE) > 32:
            _LTI_CACHE.clear()
        hit = _LTI_CACHE[key] = (t, g_in, [p[b]])
    return hit


_DIRECT_BLOCKS = 64  # up to this many blocks, the block-start states are one product


def _start_states(step: np.ndarray, nb: int) -> np.ndarray:
    """``(2 nb, 2 nb)`` map from ``e_0..e_{nb-1}`` (state-major) to the block-start states
    ``z_j = sum_{i <= j} step^(j - i) e_i``; cached with the other constants."""
    key = (step.tobytes(), nb)
    hit = _LTI_CACHE.get(key)
    if hit is None:
        pw = _powers(step, nb - 1)  # (nb, 2, 2)
        lag = np.arange(nb)[:, None] - np.arange(nb)[None, :]
        blocks = np.where((lag >= 0)[:, :, None, None], pw[np.maximum(lag, 0)], 0.0)
        hit = _LTI_CACHE[key] = np.ascontiguousarray(
            blocks.transpose(2, 0, 3, 1).reshape(2 * nb, 2 * nb))
    return hit


def lti_euler(xi0, u_t, c: float, stiffness: float, damping: float, *, velocity: bool = True,
              workspace=None):
    """Core of :func:`euler_rollout` in coordinate-major layout.

    Args:
        xi0: ``x_0 - g``, shape ``(F,)``; ``v_0 = 0``.
        u_t: inputs, shape ``(F, N)`` (any strides).
        workspace: optional :class:`generator._workspace.Workspace` for the large temporaries;
            the results are then views into it, valid until its next use.

    Returns:
        ``(xi, v)``, each ``(F, N)`` (``v`` is ``None`` unless ``velocity``).

    Two levels of blocks: inside a block of ``b`` steps the response is one matrix product with
    a Toeplitz matrix of powers of ``A``; the states at block starts follow the same recursion
    with ``A^b`` and are solved by a prefix scan, so nothing loops over samples in Python. The
    matrices depend only on ``c, K, D`` and are cached.
    """
    nf, n = u_t.shape
    b = _block_size(n)
    nb = -(-n // b)
    nr = 2 if velocity else 1
    t, g_in, steps = _lti_constants(float(c), float(stiffness), float(damping), b, velocity)
    # inputs in blocks, plus two columns for the state at the block start
    wa = _scratch(workspace, "lti_in", (nf, nb, b + 2))
    full = n // b
    wa[:, :full, :b] = u_t[:, :full * b].reshape(nf, full, b)
    if full < nb:  # ragged last block: zero inputs past the end
        r = n - full * b
        wa[:, full, :r] = u_t[:, full * b:]
        wa[:, full, r:b] = 0.0
    # states at block starts: z_{j+1} = A^b z_j + sum_k A^(b-1-k) [0, c u_k], solved with a
    # prefix scan (log2(nb) vectorised passes) on e_0 = z_0, e_j = that sum for block j-1
    scan = _scratch(workspace, "lti_scan", (2, nb, nf))
    scan[:, 0, :] = 0.0
    scan[0, 0, :] = xi0
    if nb > 1:
        agg = np.matmul(wa[:, :-1, :b], g_in, out=_scratch(workspace, "lti_agg",
                                                          (nf, nb - 1, 2)))
        scan[:, 1:, :] = agg.transpose(2, 1, 0)
    if 1 < nb <= _DIRECT_BLOCKS:  # few blocks: the scan as one product (cached matrix)
        scan = (_start_states(steps[0], nb) @ scan.reshape(2 * nb, nf)).reshape(2, nb, nf)
    elif nb > 1:
        d = 1
        i = 0
        while d < nb:
            if i == len(steps):  # a new list, never mutated: safe across threads
                steps = [*steps, steps[-1] @ steps[-1]]
                _LTI_CACHE[(float(c), float(stiffness), float(damping), b, velocity)] = (
                    t, g_in, steps)
            shifted = steps[i] @ scan[:, :-d, :].reshape(2, -1)
            scan[:, d:, :] += shifted.reshape(2, nb - d, nf)
            d *= 2
            i += 1
    wa[:, :, b:] = scan.transpose(2, 1, 0)
    # within a block: x[m] = sum_k c P[m-1-k][r,1] u_k + P[m][r,:] z_start
    out = _scratch(workspace, "lti_out", (nf * nb, b * nr))
    np.matmul(wa.reshape(nf * nb, b + 2), t, out=out)
    out = out.reshape(nf, nb, nr, b)
    xi = out[:, :, 0, :].reshape(nf, nb * b)[:, :n]
    v = out[:, :, 1, :].reshape(nf, nb * b)[:, :n] if velocity else None
    return xi, v


def _scratch(workspace, name: str, shape):
    return np.empty(shape) if workspace is None else workspace.array(name, shape)


def euler_rollout(start, goal, u, c: float, stiffness: float, damping: float):
    """Open-loop forward-Euler (4.8) response of ``tau dv/dt = K(g - x) - D v + u_n``.

    Args:
        start: ``x_0`` per coordinate, ``(F,)``; the system starts at rest (``v_0 = 0``).
        goal: ``g``, ``(F,)``.
        u: the state-independent part of ``tau dv/dt`` at each sample, ``(N, F)``
            (for the modified form ``-K(g - x0) s_n + K f(s_n)``).
        c: ``h / tau``.

    Returns:
        ``(x, v, a)``, each ``(N, F)``: positions, scaled velocities and ``tau dv/dt``.
    """
    u = np.asarray(u, dtype=float)
    goal = np.asarray(goal, dtype=float)
    xi, v = lti_euler(np.asarray(start, dtype=float) - goal, u.T, c, stiffness, damping)
    xi = xi.T
    v = v.T
    a = -stiffness * xi - damping * v + u
    return xi + goal, v, a

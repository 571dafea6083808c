"""The regressions that turn forcing targets into kernel weights (thesis 3.10-3.13).

:func:`forcing_targets` computes the normalised targets ``f_target`` of a block of
coordinates (3.10, or the classic form's) from the mean-normalised signal and its central
differences, fused into one stencil per row; :func:`lwr_weights` is batch locally weighted
regression (3.12/3.13), :func:`ridge_weights` and :func:`ridge_banded` the joint ridge
solve over every kernel at once (dense, row-blocked or banded design). Why ridge is the
default, and what both cost: :mod:`generator.learning`.
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DmpError

from ._workspace import Workspace

__all__ = ["REGRESSORS", "lwr_weights", "ridge_weights", "ridge_banded", "solve_normal",
           "forcing_targets"]

REGRESSORS = ("ridge", "lwr")
"""``ridge`` (default): the joint regularised solve; ``lwr``: the thesis's batch LWR."""

_WS = Workspace()


def lwr_weights(psi: np.ndarray, s: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Batch LWR (3.12/3.13) for all kernels and DOFs: ``(M, F)`` from ``psi (N, M)``."""
    num = psi.T @ (s[:, None] * f)
    den = psi.T @ (s * s)
    return num / np.maximum(den, 1e-300)[:, None]


def ridge_weights(phi: np.ndarray, f: np.ndarray, regularization: float, *,
                  chunks=None) -> np.ndarray:
    """Joint regularised least squares over all kernels and DOFs at once: ``(M, F)``.

    Args:
        phi: design matrix ``(N, M)``, or with ``chunks`` the list of its blocks
            (:meth:`Basis.design_blocks`).
        f: targets ``(N, F)``.
        regularization: relative ridge weight (see the module docstring).
        chunks: row blocks ``(n0, n1, k0, k1)`` from :meth:`Basis.chunks`; the normal
            equations are then assembled from the blocks only (they are banded).
    """
    if chunks is None:
        m = phi.shape[1]
        gram = phi.T @ phi
        rhs = phi.T @ f
    else:
        m = max(k1 for _, _, _, k1 in chunks)
        gram = np.zeros((m, m))
        rhs = np.zeros((m, f.shape[1]))
        for block, (n0, n1, k0, k1) in zip(phi, chunks, strict=True):
            gram[k0:k1, k0:k1] += block.T @ block
            rhs[k0:k1] += block.T @ f[n0:n1]
    return solve_normal(gram, rhs, regularization)


def ridge_banded(values: np.ndarray, k0: np.ndarray, targets: np.ndarray,
                  regularization: float, m: int) -> np.ndarray:
    """:func:`ridge_weights` from the banded design of :meth:`Basis.design_banded`.

    Args:
        values: ``(nc, width, rows)`` blocks; k0: first kernel of each block.
        targets: ``(F, nc * rows)``, coordinate-major (padding rows 0).

    The normal equations are two batched products over the blocks, scattered into the
    ``(M, M)`` and ``(M, F)`` sums with one ``bincount`` each.
    """
    nc, width, rows = values.shape
    nf = targets.shape[0]
    vt = values.transpose(0, 2, 1)
    g3 = np.matmul(values, vt)  # (nc, width, width)
    r3 = np.matmul(targets.reshape(nf, nc, rows).transpose(1, 0, 2), vt)  # (nc, F, width)
    in_gram, in_rhs = _scatter_patterns(width, m, nf)
    gram = np.bincount(np.add.outer(k0 * (m + 1), in_gram).ravel(), g3.ravel(),
                       minlength=m * m).reshape(m, m)
    rhs = np.bincount(np.add.outer(k0, in_rhs).ravel(), r3.ravel(),
                      minlength=m * nf).reshape(nf, m)
    return solve_normal(gram, rhs.T, regularization)


_PATTERNS: dict[tuple, tuple] = {}


def _scatter_patterns(width: int, m: int, nf: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat offsets of a block's ``(width, width)`` gram and ``(F, width)`` right-hand side
    inside the ``(M, M)`` and ``(F, M)`` sums, relative to its first kernel (cached)."""
    key = (width, m, nf)
    hit = _PATTERNS.get(key)
    if hit is None:
        w = np.arange(width)
        if len(_PATTERNS) > 64:
            _PATTERNS.clear()
        hit = _PATTERNS[key] = ((w[:, None] * m + w).ravel(),
                                (m * np.arange(nf)[:, None] + w).ravel())
    return hit


def solve_normal(gram: np.ndarray, rhs: np.ndarray, regularization: float) -> np.ndarray:
    """Solve the regularised normal equations (``gram`` is modified)."""
    m = gram.shape[0]
    lam = regularization * gram.trace() / m
    gram.flat[:: m + 1] += lam
    if _GUFUNC_SOLVE is not None:  # np.linalg.solve without its checks and type resolution
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            x = _GUFUNC_SOLVE(gram, rhs, signature="dd->d")  # singular: NaN, then the wrapper
        if math.isfinite(float(np.add.reduce(x, axis=None))):
            return x
    try:
        return np.linalg.solve(gram, rhs)
    except np.linalg.LinAlgError as exc:
        raise DmpError("the normal equations are singular; raise regularization or use "
                       "fewer kernels", value=regularization) from exc


try:  # the LAPACK gufunc behind np.linalg.solve (stable since numpy 1.8)
    from numpy.linalg._umath_linalg import solve as _GUFUNC_SOLVE
except ImportError:  # pragma: no cover - a numpy without it: the public wrapper
    _GUFUNC_SOLVE = None


def forcing_targets(form, x, dt, s, g, x0, scale, k, d, tau, *, out) -> None:
    """Normalised forcing targets of a block of coordinates, written into ``out`` (n, N).

    ``x`` holds one coordinate per row. Equal to
    :func:`generator.transformation.forcing_target` applied to the mean-normalised signal
    (4.1) and its central differences (4.2, 4.3), fused into one three-point stencil per row:
    the normalisation is affine, so its offset cancels and its scale folds into the stencil
    weights. The end samples use second-order one-sided differences (one small product).
    """
    ta = tau * tau / (dt * dt)  # weight of the second difference
    tv = tau * d / (2.0 * dt)  # weight of the first difference
    if form == "modified":
        wp, w0, wm = (ta + tv) / k, 1.0 - 2.0 * ta / k, (ta - tv) / k
        inv = 1.0 / scale
        const = -g * inv
        slope = (g - x0) * inv
        gain = 1.0 / k  # of the derivative stencils; the position enters with weight 1
        pos = 1.0
    else:
        wp, w0, wm = ta + tv, k - 2.0 * ta, ta - tv
        span = g - x0
        ok = np.abs(span) > 1e-12 * np.maximum(1.0, np.abs(g))
        inv = np.where(ok, 1.0 / np.where(ok, span, 1.0), 0.0)  # g == x0: target 0
        const = -k * g * inv
        slope = None
        gain = 1.0
        pos = k
    # the three stencil taps with the row's 1 / scale folded into their weights (they nearly
    # cancel, so they are summed first), the end samples' one-sided stencils, then the affine
    # part of every row (phase slope and constant)
    taps = np.multiply.outer(inv, (wp, w0, wm))
    inner = out[:, 1:-1]
    tmp = _WS.array("stencil", out.shape)
    t_in = tmp[:, 1:-1]
    np.multiply(x[:, 2:], taps[:, 0:1], out=inner)
    np.multiply(x[:, 1:-1], taps[:, 1:2], out=t_in)
    inner += t_in
    np.multiply(x[:, :-2], taps[:, 2:3], out=t_in)
    inner += t_in
    # ends: tau^2 xdd + tau D xd by the one-sided stencils of preprocess.central_differences
    ends = x[:, _END_SAMPLES] @ _end_stencils(ta, tv, gain, pos)
    ends *= inv[:, None]
    out[:, _ENDS] = ends
    if slope is not None:
        out += np.multiply.outer(slope, s, out=tmp)
    out += const[:, None]


_END_SAMPLES = np.array([0, 1, 2, 3, -4, -3, -2, -1])
_ENDS = np.array([0, -1])
_STENCILS: dict[tuple, np.ndarray] = {}


def _end_stencils(ta: float, tv: float, gain: float, pos: float) -> np.ndarray:
    """``(8, 2)`` weights of samples ``0..3, N-4..N-1`` for the first and last target:
    ``gain * (tau^2 xdd + tau D xd) + pos * x`` (``ta``, ``tv`` as in :func:`_targets`)."""
    key = (ta, tv, gain, pos)
    w = _STENCILS.get(key)
    if w is not None:
        return w
    if len(_STENCILS) > 64:
        _STENCILS.clear()
    w = _STENCILS[key] = np.zeros((8, 2))
    w[0:4, 0] = gain * (ta * np.array([2.0, -5.0, 4.0, -1.0])
                        + tv * np.array([-3.0, 4.0, -1.0, 0.0]))
    w[4:8, 1] = gain * (ta * np.array([-1.0, 4.0, -5.0, 2.0])
                        + tv * np.array([0.0, 1.0, -4.0, 3.0]))
    w[0, 0] += pos
    w[7, 1] += pos
    return w

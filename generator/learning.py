"""Learning a primitive from demonstrations (thesis 3.4 and 4.1.2).

Pipeline, per demonstration, all DOFs at once:

1. global parameters: start, goal, duration, sample period (4.1.2.1); a jittery time vector is
   resampled to a uniform grid;
2. quaternion groups: unit norm, sign continuity (4.1.2.3), then linear coordinates
   ``2 log(q * conj(goal))`` (default ``orientation="log"``) or the raw components (thesis);
3. optional zero-phase low-pass (``lowpass=`` cutoff [Hz]);
4. mean normalisation (4.1), pooled over all demonstrations;
5. central differences (4.2, 4.3);
6. time mapped to phase; ``f_target`` (3.10, or its classic counterpart);
7. one regression for every kernel and every DOF at once;
8. the reproduction RMSE of the Euler rollout against each demonstration, per DOF.

Several demonstrations of one motion (:func:`fit_many`) are aligned in phase: demonstration k of
duration ``T_k`` is treated as the primitive run at ``tau_k = T_k / mean(T)``, so all of them
span the same phase interval; their targets are stacked into one regression. The primitive's
start and goal are the demonstrations' means.

Regressors (``regressor=``):

- ``"lwr"``: batch locally weighted regression, eqs. 3.12/3.13, one closed form per kernel,
  ``w_i = (S^T Gamma_i f) / (S^T Gamma_i S)``, for all kernels and DOFs in two matrix products;
- ``"ridge"`` (default): one joint least-squares solve over the same normalised kernels,
  ``min ||Phi W - F||^2 + lambda ||W||^2`` with ``Phi = s psi / sum psi`` the actual regressors
  of 3.7 and ``lambda = regularization * trace(Phi^T Phi) / M``.

Why ridge is the default: LWR fits every kernel as if it were alone, but the forcing term blends
neighbouring kernels, so LWR's weights are biased wherever ``f`` curves; the joint solve fits
the blended function itself. Measured on the thesis-size demonstration of
:func:`cdmp.apps.bench_dmp.demo_thesis` (14 DOF, 6.75 s at 1 kHz, 50 kernels, defaults
otherwise), mean reproduction RMSE joints [rad] / position [m] / quaternion:

- ridge: 6.1e-5 / 5.2e-5 / 6.3e-5;
- LWR at its best bandwidth (overlap 0.1): 1.6e-3 / 5.9e-4 / 6.0e-4 (10-26x worse; at overlap
  0.5: 5.0e-3 / 1.9e-3 / 1.9e-3);
- with 1e-3 white noise and ``lowpass=5``: ridge at the noise floor (1.0e-3), LWR 1.9e-3.

The cost is one 50x50 solve of normal equations assembled from banded products (the kernels
are local). LWR stays available as the thesis's method (``regressor="lwr"``);
``tests/generator/test_learning.py`` keeps the comparison as a test.

Speed (``cdmp bench dmp``, one BLAS thread, same data as ``movement_primitives``, on the
2-core VM): 2-D, 1000 samples 0.35 ms vs 5.1 ms (14.7x) and thesis size 2.1 ms vs 34 ms (16.4x)
in steady state; timed as single calls alternating with movement_primitives' (every call
starting with caches full of the other library's work) 0.55 ms (9.4x) and 3.1 ms (11.1x).
The 2-D fit is nearly all fixed per-call cost, about 150 numpy calls of a few microseconds
(200 samples cost 94 % of 1000), so every call saved counts; the thesis-size fit is
memory-bound (the RMSE rollout is ~40 % of it).
How: the samples of each demonstration are padded to whole blocks of 64..512 rows, each block
with one window of kernels, so the design matrix is one ``(blocks, window, rows)`` array
(:meth:`generator.forcing.Basis.design_banded`: windows of 12-14 of 50 kernels); the normal
equations are two batched products scattered with ``bincount``; the RMSE rollout's input is one
more batched product (the ``-K (g - x0) s`` term is folded into the weights, since the
regressors of a row sum to ``s``) and :func:`generator.transformation.lti_euler` with cached
step matrices. Equal kernel parameters share one cached :class:`~generator.forcing.Basis`. The
RMSE is that of the dense Euler rollout to ~1e-9 relative.

Other defaults, measured the same way:

- ``stiffness=400, damping=40`` (critically damped, 20 rad/s) instead of the thesis's
  overdamped ``K=50, D=80`` (Table 5.4, slowest pole 0.63 rad/s). On a 0.8 m reach blocked
  half way, the thesis values keep the command moving 34 cm into the obstacle after the
  collision is detected and end the latched retreat 0.69 m short of the start; the critically
  damped attractor overshoots 6 cm (2 cm of it the crossing error) and ends back at the start.
  Forward Euler (4.8) also stays stable up to ~100 ms steps instead of 25 ms. The price is a
  slightly larger reproduction error on joints (6.1e-5 vs 3.7e-5 rad; position and quaternion
  are better: 5.2e-5 vs 8.2e-5 m, 6.3e-5 vs 9.8e-5). Pass ``stiffness=50, damping=80`` for
  the thesis's values.
- automatic bandwidth with ``overlap=0.2``: RMSE 3x lower than at 0.1, and the kernels stay
  local enough (10 of 50 carry all but 1e-12 of the weight) for banded products; 0.5 is another
  2x more accurate on joints but needs dense products (about twice the fit time). The thesis's
  fixed ``h=1.0`` is far too wide in phase (ridge RMSE 3.6e-2) and stays available as
  ``bandwidth=1.0``.
- ``regularization=1e-6``: no measurable bias (1e-9..1e-6 give the same RMSE), guards
  ill-conditioned bases.
- no low-pass by default (it biases smooth data and costs time); a noisy recording needs
  ``lowpass`` of 5-10 Hz (without it, 1e-3 noise gives an RMSE of 1.8e-2: central differences
  amplify noise).

Several demonstrations are averaged in the forcing term's absolute units (the modified form's
``f`` is not scaled by ``g - x0``): they may differ in duration and position, not much in
amplitude.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from cdmp.errors import DmpError

from ._workspace import Workspace
from .canonical import decay_rate
from .forcing import DEFAULT_OVERLAP, Basis
from .layout import QUATERNION, Layout
from .orientation import exp_rows, log_rows, make_continuous, quat_conjugate, quat_matrix
from .preprocess import lowpass, uniform_time
from .primitive import Primitive
from .transformation import SAFE_FRACTION, check_form, euler_step_limit, lti_euler

__all__ = ["fit", "fit_many", "REGRESSORS", "DEFAULTS", "lwr_weights", "ridge_weights"]

REGRESSORS = ("ridge", "lwr")

DEFAULTS: dict[str, object] = {
    "stiffness": 400.0,
    "damping": 40.0,
    "bandwidth": None,
    "overlap": DEFAULT_OVERLAP,
    "phase_end": 0.01,
    "form": "modified",
    "orientation": "log",
    "regressor": "ridge",
    "regularization": 1e-6,
    "lowpass": None,
    "alpha_goal": 10.0,
}

_WS = Workspace()


def fit(t, Y, *, n_kernels: int = 50, groups=None, **params) -> Primitive:
    """Learn a primitive from one demonstration.

    Args:
        t: sample times [s], shape ``(N,)``, strictly increasing.
        Y: samples, shape ``(N, D)`` in the column order of ``groups``.
        n_kernels: kernels per DOF (the thesis uses 50).
        groups: DOF layout, e.g. ``{"joints": 7, "position": 3, "quaternion": "quaternion"}``;
            default one scalar group ``"dof"`` of D columns.
        **params: any of :data:`DEFAULTS`: ``stiffness`` K, ``damping`` D, ``bandwidth``
            (``None`` = automatic, or the thesis's h), ``overlap`` (automatic rule),
            ``phase_end`` (phase at the end of the demonstration), ``form``
            (``"modified"``/``"classic"``), ``orientation`` (``"log"``/``"components"``),
            ``regressor`` (``"ridge"``/``"lwr"``), ``regularization``, ``lowpass`` (cutoff
            [Hz] or ``None``), ``alpha_goal`` (goal dynamics rate [1/s]).

    Returns:
        The :class:`Primitive`, with ``rmse`` holding the per-DOF reproduction error.

    Raises:
        DmpError: bad data (shape, NaN, time), bad layout or an unknown/invalid parameter.
    """
    return fit_many([(t, Y)], n_kernels=n_kernels, groups=groups, **params)


def fit_many(demos: Sequence[tuple], *, n_kernels: int = 50, groups=None,
             **params) -> Primitive:
    """Learn one primitive from several demonstrations of the same motion (see module doc).

    Args:
        demos: ``[(t1, Y1), (t2, Y2), ...]``, each as for :func:`fit`; same column layout.
        n_kernels, groups, params: as for :func:`fit`.
    """
    p = _params(params)
    if not isinstance(demos, Sequence) or isinstance(demos, (str, bytes)) or len(demos) == 0:
        raise DmpError("demos must be a non-empty sequence of (t, Y) pairs", value=demos)
    form = check_form(p["form"])
    if p["regressor"] not in REGRESSORS:
        raise DmpError(f"unknown regressor {p['regressor']!r}", value=p["regressor"],
                       allowed=REGRESSORS)
    k = _positive("stiffness", p["stiffness"])
    d = _positive("damping", p["damping"], zero=True)
    lam = _positive("regularization", p["regularization"], zero=True)
    phase_end = float(p["phase_end"])
    if not (0.0 < phase_end < 1.0):
        raise DmpError(f"phase_end must be in (0, 1), got {phase_end!r}", value=phase_end,
                       allowed=(0.0, 1.0))
    layout = _layout(groups, _n_columns(demos[0]), p["orientation"])
    prepared = [_prepare(i, t, y, layout, p) for i, (t, y) in enumerate(_pairs(demos))]
    _align_quaternion_signs(prepared, layout)

    n_demos = len(prepared)
    duration = sum(pr.duration for pr in prepared) / n_demos
    dt = sum(pr.dt for pr in prepared) / n_demos
    alpha = decay_rate(duration, phase_end)
    basis = Basis.in_time(n_kernels, alpha, duration, bandwidth=p["bandwidth"],
                          overlap=p["overlap"])
    m = basis.size
    nf = layout.n_linear
    offset, scale = _pooled_normalisation(prepared, nf)

    n_all = sum(pr.n for pr in prepared)
    if m >= n_all:
        raise DmpError(f"n_kernels={m} needs more samples than kernels, got {n_all}: the "
                       "kernels between samples would be unconstrained", value=m,
                       allowed=f"< {n_all}")
    ridge = p["regressor"] == "ridge"
    # ridge on local kernels: every demonstration padded to whole blocks of `rows` samples,
    # so the design matrix is computed and used in banded blocks (Basis.band_layout)
    rows = _block_rows(n_all, m) if ridge and basis.band_width() is not None else None
    padded = [pr.n if rows is None else -(-pr.n // rows) * rows for pr in prepared]
    n_pad = sum(padded)
    targets = _WS.array("targets", (nf, n_pad))  # coordinate-major: one row per coordinate
    s_all = _WS.array("phase", (n_pad,))
    row = 0
    for pr, size in zip(prepared, padded, strict=True):
        tau_k = pr.duration / duration
        s = s_all[row:row + pr.n]
        np.multiply(np.arange(pr.n), -alpha * pr.dt / tau_k, out=s)
        np.exp(s, out=s)
        for lin, x, _ in pr.blocks:
            _targets(form, x, pr.dt, s, pr.g[lin], pr.x0[lin], scale[lin], k, d, tau_k,
                     out=targets[lin, row:row + pr.n])
        pr.rows = slice(row, row + pr.n)
        if size > pr.n:  # padding: the last phase again, zero targets (rows zeroed below)
            s_all[row + pr.n:row + size] = s[-1]
            targets[:, row + pr.n:row + size] = 0.0
        row += size
    band = None
    if rows is not None:
        lay = basis.band_layout(s_all, rows)
        if lay is not None:
            k0, width = lay
            values = basis.design_banded(s_all, k0, width,
                                         out=_WS.array("design", (k0.size, width, rows)))
            if values is not None:
                for pr in prepared:  # padding rows carry no weight
                    stop = pr.rows.stop
                    if stop % rows:
                        values[stop // rows, :, stop % rows:] = 0.0
                band = (values, k0)
    phi = None
    if band is not None:
        weights = _ridge_banded(band[0], band[1], targets, lam, m)
    else:
        if n_pad > n_all:  # banding was refused after all: drop the padding
            s_all, targets = _unpad(prepared, s_all, targets)
        phi = basis.design(s_all, out=_WS.array("design", (s_all.size, m)))
        if ridge:
            weights = ridge_weights(phi, targets.T, lam)
        else:
            weights = lwr_weights(basis.activations(s_all), s_all, targets.T)

    prim = Primitive._trusted(
        layout=layout, form=form, stiffness=k, damping=d, alpha=alpha, phase_end=phase_end,
        duration=duration, dt=dt, alpha_goal=float(p["alpha_goal"]), basis=basis,
        weights=weights, offset=offset, scale=scale,
        start=_mean_pose([pr.start for pr in prepared], layout),
        goal=_mean_pose([pr.goal for pr in prepared], layout),
        regressor=p["regressor"], n_demos=n_demos)
    prim._store_rmse(_reproduction_rmse(prim, prepared, s_all, phi, band, duration))
    return prim


_LAYOUTS: dict[tuple, Layout] = {}


def _layout(groups, n_dofs: int, orientation) -> Layout:
    """:class:`Layout` of the fit, shared between fits with equal (hashable) arguments: a
    layout is immutable, and parsing one is a noticeable share of a small fit."""
    try:
        key = (None if groups is None else tuple(groups.items()), n_dofs, orientation)
        hit = _LAYOUTS.get(key)
    except (TypeError, AttributeError):  # unhashable or not a mapping: Layout says why
        return Layout(groups, n_dofs=n_dofs, orientation=orientation)
    if hit is None:
        hit = Layout(groups, n_dofs=n_dofs, orientation=orientation)
        if len(_LAYOUTS) > 64:
            _LAYOUTS.clear()
        _LAYOUTS[key] = hit
    return hit


def _block_rows(n: int, m: int) -> int:
    """Rows per block of the banded design: about two kernels' worth of samples, 64..512."""
    per_kernel = n / max(m - 1, 1)
    return int(min(512, max(64, 64 * round(2.0 * per_kernel / 64))))


def _unpad(prepared, s_all, targets):
    """Compact padded phases and targets (and ``rows`` of each demonstration) again."""
    keep = np.concatenate([np.arange(pr.rows.start, pr.rows.stop) for pr in prepared])
    row = 0
    for pr in prepared:
        pr.rows = slice(row, row + pr.n)
        row += pr.n
    return s_all[keep], np.ascontiguousarray(targets[:, keep])


# ---------------------------------------------------------------------- regression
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
    return _solve(gram, rhs, regularization)


def _ridge_banded(values: np.ndarray, k0: np.ndarray, targets: np.ndarray,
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
    return _solve(gram, rhs.T, regularization)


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


def _solve(gram: np.ndarray, rhs: np.ndarray, regularization: float) -> np.ndarray:
    """Solve the regularised normal equations (``gram`` is modified)."""
    m = gram.shape[0]
    lam = regularization * np.trace(gram) / m
    gram.flat[:: m + 1] += lam
    if _GUFUNC_SOLVE is not None:  # np.linalg.solve without its checks and type resolution
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            x = _GUFUNC_SOLVE(gram, rhs, signature="dd->d")  # singular: NaN, then the wrapper
        if math.isfinite(float(x.sum())):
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


def _targets(form, x, dt, s, g, x0, scale, k, d, tau, *, out) -> None:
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
    out[:, _END_PHASES] = ends
    if slope is not None:
        out += np.multiply.outer(slope, s, out=tmp)
    out += const[:, None]


_END_SAMPLES = np.array([0, 1, 2, 3, -4, -3, -2, -1])
_END_PHASES = np.array([0, -1])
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


# ---------------------------------------------------------------------- reproduction error
def _col(v: np.ndarray) -> np.ndarray:
    """Per-row coefficients as a column, to broadcast along the samples."""
    return v[:, None]


def _reproduction_rmse(prim: Primitive, prepared, s_all, phi, band, duration) -> np.ndarray:
    """Per-DOF RMSE of the primitive's Euler rollout against each demonstration."""
    layout = prim.layout
    nf = layout.n_linear
    wf = prim._forcing_weights()
    modified = prim.form == "modified"
    sq = np.zeros(layout.n_dofs)
    count = 0
    for pr in prepared:
        n = pr.n
        x0, g, q_goal = pr.x0, pr.g, pr.goal  # the demonstration's own start and goal
        tau = pr.duration / duration
        if pr.dt / tau > SAFE_FRACTION * euler_step_limit(prim.stiffness, prim.damping):
            # a coarse recording: the runner would sub-step, so does the rollout
            y = prim.rollout(pr.dt, start=pr.start, goal=pr.goal, tau=tau,
                             duration=pr.duration).y[:n].T
            e = y - pr.yT
            for sl in layout.quaternion_groups:
                e[sl.dof] = np.where((e[sl.dof] ** 2).sum(0) <= ((y[sl.dof] + pr.quats[
                    sl.dof.start]) ** 2).sum(0), y[sl.dof] - pr.quats[sl.dof.start],
                    y[sl.dof] + pr.quats[sl.dof.start])
            sq += np.einsum("ij,ij->i", e, e)
            count += n
            continue
        # the input u = -K (g - x0) s + K f(s) (modified) or (g - x0) f(s) (classic) in one
        # product: the regressors of a row sum to s (3.7), so the slope term is a constant
        # added to every kernel's weight
        wk = wf + (-prim.stiffness * (g - x0)) if modified else wf * (g - x0)
        if band is None:
            u_t = np.matmul(wk.T, phi[pr.rows].T, out=_WS.array("forcing", (nf, n)))
        else:
            values, k0 = band
            nc, width, rows = values.shape
            c0, c1 = pr.rows.start // rows, -(-pr.rows.stop // rows)
            u_t = _WS.array("forcing", (nf, (c1 - c0) * rows))
            wg = wk[k0[c0:c1, None] + np.arange(width)]  # (chunks, width, F)
            np.matmul(wg.transpose(0, 2, 1), values[c0:c1],
                      out=u_t.reshape(nf, c1 - c0, rows).transpose(1, 0, 2))
        xi, _ = lti_euler(x0 - g, u_t, pr.dt * duration / pr.duration, prim.stiffness,
                          prim.damping, velocity=False, workspace=_WS)
        xi = xi[:, :n]  # the padding runs after the demonstration: causal, no effect
        for sl in layout.slices:
            if sl.kind == QUATERNION:
                ref = pr.quats[sl.dof.start]  # (4, n)
                if layout.orientation == "log":
                    q = quat_matrix(q_goal[sl.dof], side="right") @ exp_rows(0.5 * xi[sl.lin])
                else:
                    q = xi[sl.lin] + g[sl.lin, None]
                    q = q / np.sqrt((q * q).sum(axis=0))
                # q and -q are the same orientation: compare with the nearer of ref, -ref
                # (|q + ref| < |q - ref| iff q . ref < 0 for unit quaternions)
                flip = np.einsum("ij,ij->j", q, ref) < 0.0
                e = np.subtract(q, ref, out=q)
                if flip.any():
                    e[:, flip] += 2.0 * ref[:, flip]
                sq[sl.dof] += np.einsum("ij,ij->i", e, e)
            else:
                e = _WS.array("error", (sl.lin.stop - sl.lin.start, n))
                np.subtract(xi[sl.lin], pr.yT[sl.dof], out=e)
                e += g[sl.lin, None]
                sq[sl.dof] += np.einsum("ij,ij->i", e, e)
        count += n
    return np.sqrt(sq / count)


# ---------------------------------------------------------------------- preparation
class _Prepared:
    """One demonstration ready for learning (internal)."""

    __slots__ = ("dt", "duration", "n", "yT", "quats", "blocks", "x0", "g", "start", "goal",
                 "rows")


def _n_columns(pair) -> int:
    try:
        y = pair[1]
    except (TypeError, IndexError, KeyError):
        raise DmpError("demos must be (t, Y) pairs", value=type(pair).__name__) from None
    shape = np.shape(y)
    return 1 if len(shape) == 1 else (shape[1] if len(shape) == 2 else -1)


def _pairs(demos):
    for i, pair in enumerate(demos):
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
            raise DmpError(f"demo {i} must be a (t, Y) pair", value=type(pair).__name__)
        yield pair


def _prepare(index: int, t, y, layout: Layout, p) -> _Prepared:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[1] != layout.n_dofs:
        raise DmpError(f"demo {index}: Y must be (N, {layout.n_dofs}), got shape {y.shape!r}",
                       value=y.shape, allowed=("N", layout.n_dofs))
    if np.shape(t) != (y.shape[0],):
        raise DmpError(f"demo {index}: t has shape {np.shape(t)!r} but Y has {y.shape[0]} rows",
                       value=np.shape(t), allowed=(y.shape[0],))
    dt, y = uniform_time(t, y)
    pr = _Prepared()
    pr.dt = dt
    pr.n = y.shape[0]
    pr.duration = dt * (pr.n - 1)
    pr.yT = np.ascontiguousarray(y.T)  # coordinate-major from here on
    if not math.isfinite(float(pr.yT.sum())) and not np.all(np.isfinite(pr.yT)):
        bad = np.argwhere(~np.isfinite(y))[0]
        raise DmpError(f"demo {index}: Y[{bad[0]}, {bad[1]}] is not finite", value=y[tuple(bad)])
    pr.quats = {}
    pr.start, pr.goal = y[_END_PHASES]  # one copy of both rows
    for s in layout.quaternion_groups:
        q = pr.yT[s.dof]
        norm = np.sqrt((q * q).sum(axis=0))
        if not norm.min() > 1e-6:
            raise DmpError(f"demo {index}: quaternion group {s.name!r} has a zero quaternion",
                           value=float(norm.min()))
        q = q / norm
        dots = (q[:, 1:] * q[:, :-1]).sum(axis=0)
        if dots.min() < 0.0:  # sign continuity, 4.1.2.3 (see orientation.make_continuous)
            q = make_continuous(q.T).T
        pr.quats[s.dof.start] = q
        pr.start[s.dof] = q[:, 0]
        pr.goal[s.dof] = q[:, -1]
    _linearize(pr, layout)
    if p["lowpass"] is not None:
        pr.blocks = [(lin, np.ascontiguousarray(lowpass(x.T, dt, float(p["lowpass"])).T), dof)
                     for lin, x, dof in pr.blocks]
    return pr


def _linearize(pr: _Prepared, layout: Layout) -> None:
    """Blocks of linear coordinates (one per row), with the linear start ``x0`` and goal ``g``."""
    pr.blocks = []
    pr.x0 = np.empty(layout.n_linear)
    pr.g = np.empty(layout.n_linear)
    for s in layout.slices:
        if s.kind == QUATERNION:
            q = pr.quats[s.dof.start]
            if layout.orientation == "log":
                x = 2.0 * log_rows(quat_matrix(quat_conjugate(q[:, -1]), side="right") @ q)
                pr.x0[s.lin] = x[:, 0]
                pr.g[s.lin] = 0.0
            else:
                x = q
                pr.x0[s.lin] = q[:, 0]
                pr.g[s.lin] = q[:, -1]
        else:
            x = pr.yT[s.dof]
            pr.x0[s.lin] = x[:, 0]
            pr.g[s.lin] = x[:, -1]
            prev = pr.blocks[-1] if pr.blocks else None
            if prev is not None and prev[2] is not None and prev[2].stop == s.dof.start \
                    and prev[0].stop == s.lin.start:  # adjacent scalar groups: one block
                dof = slice(prev[2].start, s.dof.stop)
                pr.blocks[-1] = (slice(prev[0].start, s.lin.stop), pr.yT[dof], dof)
                continue
            pr.blocks.append((s.lin, x, s.dof))
            continue
        pr.blocks.append((s.lin, x, None))


def _pooled_normalisation(prepared, nf: int) -> tuple[np.ndarray, np.ndarray]:
    """Offset (mean) and scale (max - min) of eq. 4.1 per linear coordinate, over all demos."""
    if len(prepared) == 1 and len(prepared[0].blocks) == 1:  # one demo, one block
        x = prepared[0].blocks[0][1]  # all nf coordinates
        hi = x.max(axis=1)
        scale = np.subtract(hi, x.min(axis=1), out=hi)
        if not scale.min() > 0.0:
            scale[scale <= 0.0] = 1.0  # a coordinate that does not move
        mean = x.sum(axis=1)
        mean /= x.shape[1]
        return mean, scale
    total = np.empty(nf)
    hi = np.empty(nf)
    lo = np.empty(nf)
    count = 0
    for i, pr in enumerate(prepared):
        for lin, x, _ in pr.blocks:
            if i == 0:
                np.add.reduce(x, axis=1, out=total[lin])
                np.maximum.reduce(x, axis=1, out=hi[lin])
                np.minimum.reduce(x, axis=1, out=lo[lin])
            else:
                total[lin] += x.sum(axis=1)
                np.maximum(hi[lin], x.max(axis=1), out=hi[lin])
                np.minimum(lo[lin], x.min(axis=1), out=lo[lin])
        count += pr.n
    scale = np.subtract(hi, lo, out=hi)
    scale[scale <= 0.0] = 1.0  # a coordinate that does not move
    total /= count
    return total, scale


def _align_quaternion_signs(prepared: list[_Prepared], layout: Layout) -> None:
    """Make every demonstration's quaternions share the first one's hemisphere."""
    if len(prepared) < 2:
        return
    for s in layout.quaternion_groups:
        ref = prepared[0].start[s.dof]
        for pr in prepared[1:]:
            if float(np.dot(pr.start[s.dof], ref)) < 0.0:
                pr.quats[s.dof.start] = -pr.quats[s.dof.start]  # (4, N)
                pr.start[s.dof] *= -1.0
                pr.goal[s.dof] *= -1.0
                if layout.orientation == "components":
                    _linearize(pr, layout)


def _mean_pose(values: list[np.ndarray], layout: Layout) -> np.ndarray:
    if len(values) == 1:
        return values[0]
    out = np.mean(values, axis=0)
    for s in layout.quaternion_groups:
        out[s.dof] /= np.linalg.norm(out[s.dof])
    return out


def _params(params: Mapping) -> dict:
    unknown = sorted(set(params) - set(DEFAULTS))
    if unknown:
        raise DmpError(f"unknown fit parameter(s) {unknown!r}", value=unknown,
                       allowed=sorted(DEFAULTS))
    p = dict(DEFAULTS)
    p.update(params)
    try:
        ok = float(p["alpha_goal"]) > 0.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise DmpError(f"alpha_goal must be > 0, got {p['alpha_goal']!r}", value=p["alpha_goal"])
    return p


def _positive(name: str, value, *, zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DmpError(f"{name} must be a number, got {value!r}", value=value) from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero):
        raise DmpError(f"{name} must be finite and {'>=' if zero else '>'} 0, got {value!r}",
                       value=value)
    return v

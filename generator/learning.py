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
memory-bound (the RMSE rollout is ~40 % of it). The bench's recorded-style cases (2-D hand
trajectories with pauses, noise and uneven times; hand-guided 14-DOF ones from the sim) cost
the same per sample, the uneven times add one ``np.interp`` per pair of columns. On a loaded
machine a single call costs 2-3x its steady-state CPU time after movement_primitives' fit,
and as much after a busy wait or a sleep of the same length
(``scripts/measure/dmp_cold_controls.py``): the machine's other processes, not the other
library, make that difference.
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

import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from cdmp.errors import DmpError

from ._workspace import Workspace
from .canonical import decay_rate
from .demos import (
    align_quaternion_signs,
    mean_pose,
    n_columns,
    pairs,
    pooled_normalisation,
    prepare,
)
from .forcing import DEFAULT_OVERLAP, Basis
from .layout import QUATERNION, Layout
from .orientation import exp_rows, quat_matrix
from .primitive import Primitive
from .regression import REGRESSORS, forcing_targets, lwr_weights, ridge_banded, ridge_weights
from .transformation import SAFE_FRACTION, check_form, euler_step_limit, lti_euler

__all__ = ["fit", "fit_many", "REGRESSORS", "DEFAULTS", "lwr_weights", "ridge_weights"]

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
    layout = _layout(groups, n_columns(demos[0]), p["orientation"])
    prepared = [prepare(i, t, y, layout, p) for i, (t, y) in enumerate(pairs(demos))]
    align_quaternion_signs(prepared, layout)

    n_demos = len(prepared)
    duration = sum(pr.duration for pr in prepared) / n_demos
    dt = sum(pr.dt for pr in prepared) / n_demos
    alpha = decay_rate(duration, phase_end)
    basis = Basis.in_time(n_kernels, alpha, duration, bandwidth=p["bandwidth"],
                          overlap=p["overlap"])
    m = basis.size
    nf = layout.n_linear
    offset, scale = pooled_normalisation(prepared, nf)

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
            forcing_targets(form, x, pr.dt, s, pr.g[lin], pr.x0[lin], scale[lin], k, d, tau_k,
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
        weights = ridge_banded(band[0], band[1], targets, lam, m)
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
        start=mean_pose([pr.start for pr in prepared], layout),
        goal=mean_pose([pr.goal for pr in prepared], layout),
        regressor=p["regressor"], n_demos=n_demos)
    # the reproduction error, when first read: what it needs outlives this call (the design
    # is a workspace buffer the next fit reuses: copied; the prepared demonstrations are the
    # fit's own)
    if band is not None:
        band = (band[0].copy(), band[1])
    elif phi is not None:
        phi = phi.copy()
    prim._defer_rmse(functools.partial(_reproduction_rmse, prepared, phi, band, duration))
    return prim


_LAYOUTS: dict[tuple, Layout] = {}


def _einsum_rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


# the dot products of matching rows, ``(a * b).sum(axis=1)``: the vecdot ufunc (numpy >= 2)
# costs a quarter of einsum's 3 us on a (2, 1000) pair
_rowdot = getattr(np, "vecdot", _einsum_rowdot)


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


# ---------------------------------------------------------------------- reproduction error
def _reproduction_rmse(prepared, phi, band, duration, prim: Primitive) -> np.ndarray:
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
            sq += _rowdot(e, e)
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
                flip = _rowdot(q.T, ref.T) < 0.0
                e = np.subtract(q, ref, out=q)
                if flip.any():
                    e[:, flip] += 2.0 * ref[:, flip]
                sq[sl.dof] += _rowdot(e, e)
            else:
                e = _WS.array("error", (sl.lin.stop - sl.lin.start, n))
                np.subtract(xi[sl.lin], pr.yT[sl.dof], out=e)
                e += g[sl.lin, None]
                sq[sl.dof] += _rowdot(e, e)
        count += n
    return np.sqrt(sq / count)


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

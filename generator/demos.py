"""Demonstrations made ready for learning (thesis 4.1.2): checked, resampled to a uniform
time grid, quaternions normalised and made sign-continuous (4.1.2.3), mapped to linear
coordinates (``2 log(q * conj(goal))`` or the raw components), optionally low-passed; the
pooled mean normalisation of 4.1 and the mean start and goal of several demonstrations.
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DmpError

from .layout import QUATERNION, Layout
from .orientation import log_rows, make_continuous, quat_conjugate, quat_matrix
from .preprocess import lowpass, uniform_time

__all__ = ["Prepared", "n_columns", "pairs", "prepare", "pooled_normalisation",
           "align_quaternion_signs", "mean_pose"]

_ENDS = np.array([0, -1])
# the reductions without ndarray.sum/min/max's Python wrappers (same results; a fit is
# mostly fixed per-call cost, see generator.learning)
_sum = np.add.reduce
_min = np.minimum.reduce
_max = np.maximum.reduce


class Prepared:
    """One demonstration ready for learning: uniform samples, coordinate-major ``yT``,
    unit and sign-continuous quaternions, blocks of linear coordinates with their start
    ``x0`` and goal ``g`` (``rows``: where its samples sit in the stacked regression)."""

    __slots__ = ("dt", "duration", "n", "yT", "quats", "blocks", "x0", "g", "start", "goal",
                 "rows")


def n_columns(pair) -> int:
    try:
        y = pair[1]
    except (TypeError, IndexError, KeyError):
        raise DmpError("demos must be (t, Y) pairs", value=type(pair).__name__) from None
    shape = np.shape(y)
    return 1 if len(shape) == 1 else (shape[1] if len(shape) == 2 else -1)


def pairs(demos):
    for i, pair in enumerate(demos):
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
            raise DmpError(f"demo {i} must be a (t, Y) pair", value=type(pair).__name__)
        yield pair


def prepare(index: int, t, y, layout: Layout, p) -> Prepared:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[1] != layout.n_dofs:
        raise DmpError(f"demo {index}: Y must be (N, {layout.n_dofs}), got shape {y.shape!r}",
                       value=y.shape, allowed=("N", layout.n_dofs))
    if (t.shape if isinstance(t, np.ndarray) else np.shape(t)) != (y.shape[0],):
        raise DmpError(f"demo {index}: t has shape {np.shape(t)!r} but Y has {y.shape[0]} rows",
                       value=np.shape(t), allowed=(y.shape[0],))
    dt, y = uniform_time(t, y)
    pr = Prepared()
    pr.dt = dt
    pr.n = y.shape[0]
    pr.duration = dt * (pr.n - 1)
    pr.yT = np.ascontiguousarray(y.T)  # coordinate-major from here on
    if np.may_share_memory(pr.yT, y):  # (1 column, Fortran order, a uniform grid: a view of
        pr.yT = pr.yT.copy()           # the caller's array; the deferred RMSE reads it later)
    # the sum of finite values is finite (one reduction, without ndarray.sum's wrapper)
    if not math.isfinite(float(_sum(pr.yT, axis=None))) and not np.all(np.isfinite(pr.yT)):
        bad = np.argwhere(~np.isfinite(y))[0]
        raise DmpError(f"demo {index}: Y[{bad[0]}, {bad[1]}] is not finite", value=y[tuple(bad)])
    pr.quats = {}
    pr.start, pr.goal = y[_ENDS]  # one copy of both rows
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


def _linearize(pr: Prepared, layout: Layout) -> None:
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


def pooled_normalisation(prepared, nf: int) -> tuple[np.ndarray, np.ndarray]:
    """Offset (mean) and scale (max - min) of eq. 4.1 per linear coordinate, over all demos."""
    if len(prepared) == 1 and len(prepared[0].blocks) == 1:  # one demo, one block
        x = prepared[0].blocks[0][1]  # all nf coordinates
        hi = _max(x, axis=1)
        scale = np.subtract(hi, _min(x, axis=1), out=hi)
        if not _min(scale) > 0.0:
            scale[scale <= 0.0] = 1.0  # a coordinate that does not move
        mean = _sum(x, axis=1)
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


def align_quaternion_signs(prepared: list[Prepared], layout: Layout) -> None:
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


def mean_pose(values: list[np.ndarray], layout: Layout) -> np.ndarray:
    if len(values) == 1:
        return values[0]
    out = np.mean(values, axis=0)
    for s in layout.quaternion_groups:
        out[s.dof] /= np.linalg.norm(out[s.dof])
    return out

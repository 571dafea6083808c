"""Forcing term: normalised Gaussian kernels in phase (thesis eqs. 3.7, 3.8).

::

    psi_i(s) = exp(-h_i (s - c_i)^2)                       (3.8)
    f(s)     = s * sum_i psi_i(s) w_i / sum_i psi_i(s)      (3.7)

Centres are spaced evenly in *time* over the demonstration and mapped to phase,
``c_i = s0 * exp(-alpha * t_i)``, so every kernel covers the same stretch of motion even though
the phase decays exponentially.

Bandwidth: either given (the thesis's ``h``, scalar or one per kernel; Table 5.4 uses 1.0) or
set by the automatic rule: each kernel has decayed to ``overlap`` at the next centre,
``h_i = ln(1 / overlap) / (c_i - c_{i+1})^2`` (the last kernel reuses its neighbour's width).
The default ``overlap = 0.2`` was chosen by measurement (see :mod:`generator.learning`).

Locality: with the automatic rule only a few neighbouring kernels matter at any phase
(:meth:`Basis.band_width`: 10 of 50 carry all but ``BAND_TOL = 1e-12`` of the weight), so the
learning products skip the far kernels: the samples are cut into equal blocks, each with one
window of kernels (:meth:`Basis.band_layout`), and the design matrix is computed only inside
the windows, as one ``(blocks, window, rows)`` array (:meth:`Basis.design_banded`) that batched
matrix products consume; the result equals the dense products to that tolerance.
(:meth:`Basis.chunks` and :meth:`Basis.design_blocks` are the older list-of-blocks form.)
Exponentials below ``exp(-230)`` are flushed to zero (:meth:`Basis.design`) or clamped at
``exp(-230) ~ 1e-100`` (:meth:`Basis.design_banded`, one pass fewer; irrelevant next to the
O(1) nearest kernel) so that no subnormal number ever enters a product (they are ~100x slower
on x86).

A :class:`Basis` is immutable; :meth:`Basis.in_time` returns one shared instance for equal
parameters, so repeated fits reuse its kernels and band width.
"""

from __future__ import annotations

import math

import numpy as np

from cdmp.errors import DmpError

__all__ = ["Basis", "DEFAULT_OVERLAP", "BAND_TOL"]

DEFAULT_OVERLAP = 0.2
BAND_TOL = 1e-12
_BAND_CACHE: dict[tuple, int | None] = {}  # bases from the automatic rule repeat across fits
_BASIS_CACHE: dict[tuple, Basis] = {}


class Basis:
    """A fixed set of Gaussian kernels in phase.

    Args:
        centres: kernel centres ``c_i`` in phase, shape ``(M,)``, decreasing.
        widths: bandwidths ``h_i`` > 0, shape ``(M,)``.

    Raises:
        DmpError: shapes differ, values not finite, widths not positive.
    """

    def __init__(self, centres, widths) -> None:
        c = np.array(centres, dtype=float).ravel()
        h = np.array(widths, dtype=float).ravel()
        if c.size < 1 or c.shape != h.shape:
            raise DmpError(f"centres {c.shape} and widths {h.shape} must be equal, non-empty",
                           value=(c.shape, h.shape))
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and np.all(h > 0.0)):
            raise DmpError("kernel centres must be finite and widths finite and > 0",
                           value=float(np.min(h)))
        c.setflags(write=False)
        h.setflags(write=False)
        self.centres = c
        self.widths = h

    @classmethod
    def in_time(
        cls,
        n_kernels: int,
        alpha: float,
        duration: float,
        *,
        bandwidth=None,
        overlap: float = DEFAULT_OVERLAP,
        phase_start: float = 1.0,
    ) -> Basis:
        """Kernels with centres evenly spaced in time over ``duration`` [s].

        Args:
            n_kernels: number of kernels M >= 2.
            alpha: canonical decay rate [1/s].
            duration: demonstration duration [s].
            bandwidth: ``None`` for the automatic rule, else ``h`` (scalar or ``(M,)``).
            overlap: value in (0, 1) each kernel has at the next centre (automatic rule).
        """
        if isinstance(n_kernels, bool) or not isinstance(n_kernels, (int, np.integer)) \
                or n_kernels < 2:
            raise DmpError(f"n_kernels must be an int >= 2, got {n_kernels!r}",
                           value=n_kernels, allowed=">= 2")
        key = None
        if bandwidth is None or isinstance(bandwidth, (int, float)):
            key = (int(n_kernels), alpha, duration, bandwidth, overlap, phase_start)
            try:
                hit = _BASIS_CACHE.get(key)
            except TypeError:  # unhashable parameters: no sharing
                key = hit = None
            if hit is not None:  # a Basis is immutable: equal parameters share one
                return hit
        t = np.linspace(0.0, duration, int(n_kernels))
        c = phase_start * np.exp(-alpha * t)
        if bandwidth is None:
            if not (0.0 < overlap < 1.0):
                raise DmpError(f"overlap must be in (0, 1), got {overlap!r}", value=overlap,
                               allowed=(0.0, 1.0))
            gap = -np.diff(c)
            h = np.empty_like(c)
            h[:-1] = math.log(1.0 / overlap) / gap**2
            h[-1] = h[-2]
        else:
            h = np.broadcast_to(np.asarray(bandwidth, dtype=float), c.shape).copy()
        basis = cls(c, h)
        if key is not None:
            if len(_BASIS_CACHE) > 64:
                _BASIS_CACHE.clear()
            _BASIS_CACHE[key] = basis
        return basis

    @property
    def size(self) -> int:
        return int(self.centres.size)

    def exponents(self, s) -> np.ndarray:
        """``-h_i (s - c_i)^2``, shape ``(N, M)`` for phases ``s`` of shape ``(N,)``."""
        d = np.asarray(s, dtype=float).reshape(-1, 1) - self.centres
        d *= d
        d *= -self.widths
        return d

    def activations(self, s) -> np.ndarray:
        """Unnormalised kernel values ``psi_i(s)`` (3.8), shape ``(N, M)``.

        Values below ~1e-100 are flushed to exactly 0 (see :func:`_flushed_exp`).
        """
        return _flushed_exp(self.exponents(s))

    def band_width(self, tol: float = BAND_TOL) -> int | None:
        """Smallest even number of neighbouring kernels that carries all but ``tol`` of the
        normalised weight at every phase, or ``None`` if that is most of the kernels.

        Found numerically on a grid of phases between and below the centres, so it holds for
        any bandwidth. Used to skip far-away kernels in products (:meth:`chunks`).
        """
        if tol == BAND_TOL and "_band" in self.__dict__:
            return self.__dict__["_band"]
        key = (self.centres.tobytes(), self.widths.tobytes(), tol)
        if key in _BAND_CACHE:
            return _BAND_CACHE[key]
        m = self.size
        result = None
        if m >= 8:
            c = self.centres
            frac = np.linspace(0.0, 1.0, 11)[:-1]
            grid = (c[:-1, None] + (c[1:] - c[:-1])[:, None] * frac).ravel()
            grid = np.concatenate([grid, c[-1] * np.array([1.0, 0.99, 0.9, 0.5, 0.1, 0.01])])
            phi = self.design(grid) / grid[:, None]
            cum = np.concatenate([np.zeros((grid.size, 1)), np.cumsum(phi, axis=1)], axis=1)
            seg = self.segments(grid)
            for w in range(4, m // 2 + 1, 2):
                start = np.clip(seg - w // 2 + 1, 0, m - w)
                rows = np.arange(grid.size)
                inside = cum[rows, start + w] - cum[rows, start]
                if np.max(1.0 - inside) <= tol:
                    result = w
                    break
        if len(_BAND_CACHE) > 64:
            _BAND_CACHE.clear()
        _BAND_CACHE[key] = result
        if tol == BAND_TOL:
            self.__dict__["_band"] = result
        return result

    def segments(self, s) -> np.ndarray:
        """Index ``i`` of the centre at or above each phase (``c_{i+1} < s <= c_i``)."""
        # the count of centres c_1..c_{M-1} at or above s: the index above, clamped to 0..M-1
        return self._neg_centres()[1:].searchsorted(-np.asarray(s, dtype=float), side="right")

    def _neg_centres(self) -> np.ndarray:
        c = self.__dict__.get("_negc")
        if c is None:
            c = -self.centres
            c.setflags(write=False)
            self.__dict__["_negc"] = c
        return c

    def chunks(self, s, *, rows: int = 512, tol: float = BAND_TOL):
        """Row blocks ``(n0, n1, k0, k1)`` covering phases ``s``: outside kernels ``k0:k1`` every
        row of the block has less than ``tol`` of its normalised weight.

        Returns ``None`` when banding does not pay (few or very wide kernels); products over the
        design matrix may then use all kernels.
        """
        w = self.band_width(tol)
        n = np.size(s)
        if w is None or n == 0:
            return None
        start = np.clip(self.segments(s) - w // 2 + 1, 0, self.size - w)
        edges = np.arange(0, n, rows)
        ends = np.append(edges[1:], n)
        if np.all(start[1:] >= start[:-1]):  # one demonstration: phases decrease in order
            lo, hi = start[edges], start[ends - 1] + w
        else:
            lo = np.minimum.reduceat(start, edges)
            hi = np.maximum.reduceat(start, edges) + w
        return [(int(a), int(b), int(c), int(d))
                for a, b, c, d in zip(edges, ends, lo, hi, strict=True)]

    def design_blocks(self, s, chunks) -> list[np.ndarray]:
        """The design matrix restricted to the blocks of :meth:`chunks` (banded products).

        Each block ``(n1 - n0, k1 - k0)`` is normalised over its own kernels, which carry all
        but ``tol`` of every row's weight, so it equals the dense block to that tolerance.
        """
        s = np.asarray(s, dtype=float)
        c, h = self.centres, self.widths
        out = []
        for n0, n1, k0, k1 in chunks:
            ss = s[n0:n1]
            e = ss[:, None] - c[k0:k1]
            e *= e
            e *= -h[k0:k1]
            _flushed_exp(e)
            e *= (ss / e.sum(axis=1))[:, None]
            out.append(e)
        return out

    def band_layout(self, s, rows: int, *, tol: float = BAND_TOL):
        """Kernel windows for phases ``s`` cut into equal blocks of ``rows`` samples.

        Args:
            s: phases, ``(nc * rows,)``, non-increasing inside each block (one demonstration
                per block, padded with its last phase).

        Returns:
            ``(k0, width)``: block ``j`` uses kernels ``k0[j]:k0[j] + width``, outside which
            every one of its rows has less than ``tol`` of its normalised weight; or ``None``
            when banding does not pay (few or very wide kernels).
        """
        w = self.band_width(tol)
        n = s.size if isinstance(s, np.ndarray) else np.size(s)
        if w is None or n == 0 or rows < 2 or n % rows:
            return None
        m = self.size
        ends = np.asarray(s, dtype=float).reshape(-1, rows)[:, ::rows - 1]  # phases only fall
        start = self.segments(ends.ravel())
        start += 1 - w // 2
        start = np.minimum(np.maximum(start, 0, out=start), m - w, out=start).reshape(-1, 2)
        width = int(np.maximum.reduce(start[:, 1] - start[:, 0])) + w
        if 2 * width > m:
            return None
        return np.minimum(start[:, 0], m - width), width

    def design_banded(self, s, k0: np.ndarray, width: int, *,
                      out: np.ndarray | None = None) -> np.ndarray | None:
        """The design matrix (3.7) in banded blocks, from :meth:`band_layout`.

        Returns:
            ``(nc, width, rows)``: ``out[j, i, r]`` is regressor ``k0[j] + i`` at phase
            ``s[j * rows + r]``, normalised over the block's kernels (equal to the dense design
            to ``BAND_TOL``); ``None`` if a row's kernels all underflow (use :meth:`design`).
        """
        nc = k0.size
        s2 = np.asarray(s, dtype=float).reshape(nc, -1)
        kk = k0[:, None] + np.arange(width)
        powers = np.empty((nc, 3, s2.shape[1]))
        powers[:, 0] = 1.0
        powers[:, 1] = s2
        np.multiply(s2, s2, out=powers[:, 2])
        e = np.matmul(self._quadratic_t()[kk], powers, out=out)  # exponents (nc, width, rows)
        np.maximum(e, EXP_FLOOR, out=e)  # no subnormals (see module doc)
        np.exp(e, out=e)
        total = np.matmul(_ones(width), e)  # (nc, rows): the sums over kernels, as a product
        if not total.min() > 1e-250:
            return None
        np.divide(s2, total, out=total)
        e *= total[:, None, :]
        return e

    def _quadratic_t(self) -> np.ndarray:
        """:meth:`quadratic` transposed, ``(M, 3)``, computed once per basis."""
        q = self.__dict__.get("_qt")
        if q is None:
            q = self.__dict__["_qt"] = np.ascontiguousarray(self.quadratic().T)
            q.setflags(write=False)
        return q

    def design(self, s, out: np.ndarray | None = None) -> np.ndarray:
        """Regressors of the forcing term, ``s * psi_i / sum_j psi_j`` (3.7), shape ``(N, M)``.

        Rows whose kernels all underflow (far past the last centre, or a very narrow given
        bandwidth) are normalised in the log domain instead, so no row is ever 0/0.

        Args:
            s: phases ``(N,)``.
            out: optional ``(N, M)`` destination (may be a strided view).
        """
        s = np.asarray(s, dtype=float).reshape(-1)
        powers = np.empty((s.size, 3))
        powers[:, 0] = 1.0
        powers[:, 1] = s
        np.multiply(s, s, out=powers[:, 2])
        e = np.matmul(powers, self.quadratic(), out=out)
        _flushed_exp(e)
        total = e.sum(axis=1)
        bad = ~(total > 1e-250)
        if np.any(bad):
            safe = self.exponents(s[bad])
            safe -= safe.max(axis=1, keepdims=True)
            np.exp(safe, out=safe)
            e[bad] = safe
            total[bad] = safe.sum(axis=1)
        e *= (s / total)[:, None]
        return e

    def forcing(self, s, weights) -> np.ndarray:
        """``f(s)`` for weights ``(M, F)``: shape ``(N, F)``."""
        return self.design(s) @ np.asarray(weights, dtype=float)

    def quadratic(self) -> np.ndarray:
        """Coefficients ``(3, M)`` so that ``exponents(s) = [1, s, s^2] @ Q`` (runner fast path)."""
        c, h = self.centres, self.widths
        return np.stack([-h * c * c, 2.0 * h * c, -h])


_ONES: dict[int, np.ndarray] = {}


def _ones(n: int) -> np.ndarray:
    """A read-only vector of ``n`` ones (cached): sums along a middle axis as one product."""
    v = _ONES.get(n)
    if v is None:
        v = np.ones(n)
        v.setflags(write=False)
        if len(_ONES) > 64:
            _ONES.clear()
        _ONES[n] = v
    return v


EXP_FLOOR = -230.0
_EXP_FLOOR_VALUE = float(np.exp(EXP_FLOOR))


def _flushed_exp(e: np.ndarray) -> np.ndarray:
    """In-place ``exp`` that returns exactly 0 instead of values below ``exp(-230)``.

    Far-away kernels otherwise produce subnormal numbers, which are two orders of magnitude
    slower in every later product on x86; ``1e-100`` is irrelevant next to the O(1) nearest
    kernel, so flushing changes no result beyond rounding.
    """
    np.maximum(e, EXP_FLOOR, out=e)
    np.exp(e, out=e)
    e -= _EXP_FLOOR_VALUE
    return e

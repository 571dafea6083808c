"""Quaternion arithmetic on one quaternion ``(w, x, y, z)`` as Python floats.

The runner's per-step helpers: for four numbers plain Python is cheaper than numpy's call
overhead. ``exp`` and ``log`` map between pure quaternions ``u`` (3 floats) and unit quaternions,
``exp(u) = (cos |u|, sin |u| u / |u|)``; :mod:`generator.orientation` holds the vectorised
forms.
"""

from __future__ import annotations

import math

__all__ = ["mul", "conj", "exp", "log", "exp_times"]


def mul(p, q):
    """The product ``p q``."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return [pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw]


def conj(q):
    """The conjugate (the inverse of a unit quaternion)."""
    return [q[0], -q[1], -q[2], -q[3]]


def exp(ux, uy, uz):
    """``exp(u)`` of the pure quaternion ``u``."""
    th = math.sqrt(ux * ux + uy * uy + uz * uz)
    sc = math.sin(th) / th if th > 1e-12 else 1.0 - th * th / 6.0
    return [math.cos(th), ux * sc, uy * sc, uz * sc]


def log(q):
    """``log(q)`` of a unit quaternion, in the hemisphere ``w >= 0``."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    nv = math.sqrt(x * x + y * y + z * z)
    f = math.atan2(nv, w) / nv if nv > 1e-12 else 1.0 / max(w, 1e-12)
    return [x * f, y * f, z * f]


def exp_times(ux, uy, uz, udx, udy, udz, g):
    """``q = exp(u) * g`` and ``dq/dt`` for ``du/dt = ud`` (pure-Python, one quaternion)."""
    th = math.sqrt(ux * ux + uy * uy + uz * uz)
    cth = math.cos(th)
    if th > 1e-9:
        sth = math.sin(th)
        sc = sth / th
        hx, hy, hz = ux / th, uy / th, uz / th
        thd = hx * udx + hy * udy + hz * udz
        a = cth * thd - sc * thd
        ew, ex, ey, ez = cth, ux * sc, uy * sc, uz * sc
        dw = -sth * thd
        dx = a * hx + sc * udx
        dy = a * hy + sc * udy
        dz = a * hz + sc * udz
    else:
        ew, ex, ey, ez = cth, ux, uy, uz
        dw, dx, dy, dz = 0.0, udx, udy, udz
    gw, gx, gy, gz = g
    return (ew * gw - ex * gx - ey * gy - ez * gz,
            ew * gx + ex * gw + ey * gz - ez * gy,
            ew * gy - ex * gz + ey * gw + ez * gx,
            ew * gz + ex * gy - ey * gx + ez * gw,
            dw * gw - dx * gx - dy * gy - dz * gz,
            dw * gx + dx * gw + dy * gz - dz * gy,
            dw * gy - dx * gz + dy * gw + dz * gx,
            dw * gz + dx * gy - dy * gx + dz * gw)

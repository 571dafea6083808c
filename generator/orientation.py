"""Unit quaternions for TCP orientation: Euler conversion, sign continuity, log and exp.

Quaternions are ``(w, x, y, z)`` arrays with the scalar part first, shape ``(..., 4)``; every
function is vectorised over the leading axes. Angles are in radians.

Euler angles follow the KUKA convention ``(A, B, C)`` = ``(alpha, beta, gamma)``: rotations
about z, then the new y, then the new x (intrinsic ZYX, ``R = Rz(alpha) Ry(beta) Rx(gamma)``).
This is the convention of the thesis's eq. 4.5. The printed eq. 4.4 swaps the roles of beta and
gamma (its output, fed to 4.5, returns ``(alpha, gamma, beta)``), so :func:`euler_to_quat` is
implemented as the exact inverse of 4.5 instead; the round trip holds.
"""

from __future__ import annotations

import numpy as np

from cdmp.errors import DmpError

__all__ = [
    "euler_to_quat",
    "quat_to_euler",
    "make_continuous",
    "quat_multiply",
    "quat_conjugate",
    "quat_log",
    "quat_exp",
    "quat_normalize",
]

_SMALL = 1e-12


def _out(parts) -> np.ndarray:
    """Stack components into ``(..., k)``; memory is component-first so that the components
    stay contiguous for the next vectorised call."""
    return np.moveaxis(np.stack(np.broadcast_arrays(*parts)), 0, -1)


def euler_to_quat(alpha, beta, gamma) -> np.ndarray:
    """Euler angles ``(A, B, C)`` [rad] to unit quaternions ``(w, x, y, z)`` (thesis eq. 4.4).

    Args:
        alpha: rotation about z [rad], scalar or array.
        beta: rotation about the new y [rad].
        gamma: rotation about the new x [rad].

    Returns:
        Array of shape ``broadcast(alpha, beta, gamma).shape + (4,)``.
    """
    a = 0.5 * np.asarray(alpha, dtype=float)
    b = 0.5 * np.asarray(beta, dtype=float)
    g = 0.5 * np.asarray(gamma, dtype=float)
    ca, sa = np.cos(a), np.sin(a)
    cb, sb = np.cos(b), np.sin(b)
    cg, sg = np.cos(g), np.sin(g)
    return _out([
        ca * cb * cg + sa * sb * sg,
        ca * cb * sg - sa * sb * cg,
        ca * sb * cg + sa * cb * sg,
        sa * cb * cg - ca * sb * sg,
    ])


def quat_to_euler(q) -> np.ndarray:
    """Unit quaternions to Euler angles ``(A, B, C)`` [rad] (thesis eq. 4.5).

    Args:
        q: quaternions ``(..., 4)``, ``(w, x, y, z)``.

    Returns:
        Array ``(..., 3)`` of ``(alpha, beta, gamma)``; alpha and gamma in (-pi, pi],
        beta in [-pi/2, pi/2].
    """
    q = _as_quat(q, "q")
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    alpha = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    beta = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    gamma = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return _out([alpha, beta, gamma])


def make_continuous(q) -> np.ndarray:
    """Remove sign flips from a quaternion time series (thesis 4.1.2.3).

    ``q`` and ``-q`` are the same orientation. Converting Euler angles that wrap at +-180 deg
    gives a quaternion signal that jumps to its negative; the thesis finds those instants and
    multiplies by -1 from there on. The test used here is the robust form of the thesis's
    "adjacent values of opposite sign and large magnitude": a jump is where two consecutive
    quaternions have a negative dot product. The first sample keeps its sign.

    Args:
        q: quaternions, shape ``(N, 4)``.

    Returns:
        A new ``(N, 4)`` array with every consecutive dot product >= 0.
    """
    q = _as_quat(q, "q")
    if q.ndim != 2:
        raise DmpError(f"make_continuous needs shape (N, 4), got {q.shape!r}", value=q.shape)
    if len(q) < 2:
        return q.copy()
    c = [q[:, i] for i in range(4)]
    dots = c[0][1:] * c[0][:-1] + c[1][1:] * c[1][:-1] + c[2][1:] * c[2][:-1] \
        + c[3][1:] * c[3][:-1]
    signs = np.empty(len(q))
    signs[0] = 1.0
    np.cumprod(np.where(dots < 0.0, -1.0, 1.0), out=signs[1:])
    return _out([ci * signs for ci in c])


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product ``p * q`` (apply ``q`` first, then ``p``), shapes broadcast."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return _out([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_conjugate(q) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``; the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q) -> np.ndarray:
    """Scale quaternions to unit norm.

    Raises:
        DmpError: a quaternion has (near) zero norm or is not finite.
    """
    q = _as_quat(q, "q")
    n = np.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2 + q[..., 2] ** 2 + q[..., 3] ** 2)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-9):
        raise DmpError("quaternion with zero or non-finite norm", value=float(np.min(n)))
    return _out([q[..., i] / n for i in range(4)])


def quat_log(q) -> np.ndarray:
    """Logarithm of unit quaternions: the vector ``u`` with ``q = exp(u)``, shape ``(..., 3)``.

    ``|u|`` is half the rotation angle and ``2 u`` is the rotation vector [rad]. The shortest
    rotation is taken (``q`` and ``-q`` give the same result), so ``|u| <= pi/2``.
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    nv = np.sqrt(x * x + y * y + z * z)
    aw = np.abs(w)
    angle = np.arctan2(nv, aw)  # half angle in [0, pi/2]
    safe = nv > _SMALL
    factor = np.where(safe, angle / np.where(safe, nv, 1.0), 1.0 / np.maximum(aw, _SMALL))
    factor = np.where(w < 0.0, -factor, factor)  # -q: same rotation
    return _out([x * factor, y * factor, z * factor])


def quat_exp(u) -> np.ndarray:
    """Exponential of pure quaternions ``u`` (shape ``(..., 3)``): unit quaternions ``(..., 4)``."""
    u = np.asarray(u, dtype=float)
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    theta = np.sqrt(ux * ux + uy * uy + uz * uz)
    safe = theta > _SMALL
    sinc = np.where(safe, np.sin(theta) / np.where(safe, theta, 1.0), 1.0 - theta * theta / 6.0)
    return _out([np.cos(theta), ux * sinc, uy * sinc, uz * sinc])


def _as_quat(q, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise DmpError(f"{name} must have a last axis of 4 (w, x, y, z), got shape {q.shape!r}",
                       value=q.shape, allowed="(..., 4)")
    return q


# ---------------------------------------------------------------------- component-first helpers
# The learning pipeline keeps signals coordinate-major: a quaternion series is ``(4, N)``, one
# contiguous row per component. These helpers work in that layout (no transposes, no stacking).


def quat_matrix(q, *, side: str = "left") -> np.ndarray:
    """4x4 matrix of the product with a fixed quaternion ``q``.

    ``side="left"``: ``quat_multiply(q, p) == quat_matrix(q) @ p``; ``side="right"``:
    ``quat_multiply(p, q) == quat_matrix(q, side="right") @ p`` (``p`` as a column or ``(4, N)``).
    """
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=float).reshape(4))
    if side == "left":
        return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])
    if side == "right":
        return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])
    raise DmpError(f"side must be 'left' or 'right', got {side!r}", value=side,
                   allowed=("left", "right"))


def exp_rows(u: np.ndarray) -> np.ndarray:
    """:func:`quat_exp` for ``u`` of shape ``(3, N)``: returns ``(4, N)``."""
    th = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    out = np.empty((4, u.shape[1]))
    np.cos(th, out=out[0])
    sinc = np.sin(th)
    small = th <= _SMALL
    np.divide(sinc, th, out=sinc, where=~small)
    sinc[small] = 1.0
    np.multiply(u, sinc, out=out[1:])
    return out


def log_rows(q: np.ndarray) -> np.ndarray:
    """:func:`quat_log` for ``q`` of shape ``(4, N)``: returns ``(3, N)`` (shortest rotation)."""
    w = q[0]
    v = q[1:]
    nv = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    aw = np.abs(w)
    factor = np.arctan2(nv, aw)
    small = nv <= _SMALL
    np.divide(factor, nv, out=factor, where=~small)
    factor[small] = 1.0 / np.maximum(aw[small], _SMALL)
    np.copysign(factor, w, out=factor)  # -q is the same rotation as q
    return v * factor

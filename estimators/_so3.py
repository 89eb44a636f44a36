"""Small SO(3) helpers on Hamilton quaternions stored **w x y z**.

Every function accepts a single quaternion/vector or a stack (leading axes broadcast).
"""

from __future__ import annotations

import math

import numpy as np

Vec3 = np.ndarray
"""(3,) or (..., 3) float array."""
QuatWxyz = np.ndarray
"""(4,) or (..., 4) unit Hamilton quaternion, scalar first."""


def skew(v: Vec3) -> np.ndarray:
    """The (3, 3) cross-product matrix [v]× with [v]× u = v × u."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_mul(p: QuatWxyz, q: QuatWxyz) -> QuatWxyz:
    """Hamilton product p ⊗ q."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, dtype=float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conj(q: QuatWxyz) -> QuatWxyz:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: QuatWxyz) -> QuatWxyz:
    """Unit quaternion with non-negative w (the canonical sign)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_rot(q: QuatWxyz) -> np.ndarray:
    """Rotation matrix R (..., 3, 3) of a unit quaternion q (q_WB gives R_WB)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rot_to_quat(R: np.ndarray) -> QuatWxyz:
    """Unit quaternion (w ≥ 0) of a rotation matrix, numerically robust (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    cand = np.stack(
        [
            np.stack([1 + tr, d21, d02, d10], -1),
            np.stack([d21, 1 + m00 - m11 - m22, s01, s02], -1),
            np.stack([d02, s01, 1 - m00 + m11 - m22, s12], -1),
            np.stack([d10, s02, s12, 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4); candidate i has its i-th component largest when it is chosen
    best = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def quat_exp(phi: Vec3) -> QuatWxyz:
    """q = Exp(phi) for a rotation vector phi [rad]; exact, safe at phi → 0."""
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its Taylor series near 0
    small = angle < 1e-8
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def quat_log(q: QuatWxyz) -> Vec3:
    """Rotation vector phi [rad] with Exp(phi) = q, |phi| ≤ π."""
    q = quat_normalize(q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-10
    k = np.where(small, 2.0 / np.where(w == 0, 1.0, w), angle / np.where(small, 1.0, s))
    return k * v


def rotation_angle(q: QuatWxyz) -> np.ndarray:
    """Angle of a rotation [rad], in [0, π]."""
    return np.linalg.norm(quat_log(q), axis=-1)


def _hamilton(aw: float, ax: float, ay: float, az: float,
              bw: float, bx: float, by: float, bz: float) -> tuple[float, float, float, float]:
    """The Hamilton product a ⊗ b of two quaternions given as scalars (wxyz)."""
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_mul_exp_single(q: QuatWxyz, phi: Vec3) -> QuatWxyz:
    """normalize(q ⊗ Exp(phi)) for ONE quaternion, in scalar float math.

    The same as ``quat_mul(q, quat_exp(phi))`` divided by its norm (sign not canonicalized), about
    20× faster than the stacked versions on a single quaternion (the ESKF calls it at 200 Hz).
    """
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    angle = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(0.5 * angle) / angle
    w, i, j, kk = _hamilton(float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                            math.cos(0.5 * angle), k * x, k * y, k * z)
    n = math.sqrt(w * w + i * i + j * j + kk * kk)
    return np.array([w / n, i / n, j / n, kk / n])


def quat_log_between_single(q_from: QuatWxyz, q_to: QuatWxyz) -> np.ndarray:
    """Log(q_from⁻¹ ⊗ q_to) for ONE pair of unit quaternions, in scalar float math (as ``quat_log`` of
    ``quat_mul(quat_conj(q_from), q_to)``)."""
    w, x, y, z = _hamilton(float(q_from[0]), -float(q_from[1]), -float(q_from[2]), -float(q_from[3]),
                           float(q_to[0]), float(q_to[1]), float(q_to[2]), float(q_to[3]))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = -n if w < 0.0 else n  # the canonical sign (w ≥ 0), as quat_normalize
    w, x, y, z = min(max(w / n, -1.0), 1.0), x / n, y / n, z / n
    s = math.sqrt(x * x + y * y + z * z)
    k = (2.0 / (w if w != 0 else 1.0)) if s < 1e-10 else 2.0 * math.atan2(s, w) / s
    return np.array([k * x, k * y, k * z])


def quat_to_rot_single(q: QuatWxyz) -> np.ndarray:
    """(3, 3) rotation matrix of ONE unit quaternion, in scalar float math (see quat_to_rot)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])

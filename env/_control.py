"""Controllers: a geometric SE(3) tracking controller (Lee, Leok and McClamroch, CDC 2010).

Position and velocity errors give the desired force F = −k_p·e_p − k_v·e_v + m·(a_d − g_W); its
projection on the body z axis is the collective thrust, its direction and the desired yaw give R_d, and
the attitude error e_R = ½·vee(R_dᵀR − RᵀR_d) and rate error e_ω give the body torque
τ = −k_R·e_R − k_ω·e_ω + ω × Jω. The quadrotor's mixer turns (thrust, torque) into rotor thrusts.
It only ever sees the state it is given (the estimate, in closed loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from toa5g.estimators import G_W

G_X, G_Y, G_Z = (float(c) for c in G_W)


@dataclass(frozen=True, kw_only=True)
class GeometricGains:
    """Gains per unit mass (position) and per unit inertia (attitude).

    Args:
        kp, kv: position and velocity gains [1/s², 1/s] (times the mass).
        kr, kw: attitude and rate gains [1/s², 1/s] (times the inertia, per axis).
    """

    kp: float = 4.0
    kv: float = 3.0
    kr: float = 400.0
    kw: float = 40.0


class GeometricController:
    """Geometric SE(3) controller for a quadrotor of ``mass`` [kg] and diagonal ``inertia`` [kg·m²]."""

    def __init__(self, mass: float, inertia: np.ndarray, gains: GeometricGains | None = None) -> None:
        self.mass = float(mass)
        self.inertia = np.asarray(inertia, float)
        self._inertia = tuple(float(j) for j in self.inertia)
        self.gains = gains or GeometricGains()

    def __call__(self, p_WB: np.ndarray, v_WB: np.ndarray, q_WB: np.ndarray, w_WB_B: np.ndarray,
                 p_ref: np.ndarray, v_ref: np.ndarray | None = None, a_ref: np.ndarray | None = None,
                 yaw_ref: float = 0.0) -> tuple[float, np.ndarray]:
        """(collective thrust [N], body torque [N·m]) to track the reference."""
        thrust, torque = self.scalar(p_WB, v_WB, q_WB, w_WB_B, p_ref, (0.0, 0.0, 0.0) if v_ref is None else v_ref,
                                     (0.0, 0.0, 0.0) if a_ref is None else a_ref, yaw_ref)
        return thrust, np.array(torque)

    def scalar(self, p_WB, v_WB, q_WB, w_WB_B, p_ref, v_ref, a_ref,
               yaw_ref: float) -> tuple[float, tuple[float, float, float]]:
        """``__call__`` with every argument given and the torque as floats, in scalar float math (the env calls
        it at the control rate): 3-vectors of NumPy's size cost more in call overhead than in arithmetic.
        """
        g, m = self.gains, self.mass
        px, py, pz = floats(p_WB)
        vx, vy, vz = floats(v_WB)
        qw, qx, qy, qz = floats(q_WB)
        p_ref, v_ref, a_ref = floats(p_ref), floats(v_ref), floats(a_ref)
        n2 = qw * qw + qx * qx + qy * qy + qz * qz  # R of the normalized quaternion
        qw, qx, qy, qz = (c / math.sqrt(n2) for c in (qw, qx, qy, qz))
        r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
        r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
        r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        fx = m * (-g.kp * (px - p_ref[0]) - g.kv * (vx - v_ref[0]) + a_ref[0] - G_X)
        fy = m * (-g.kp * (py - p_ref[1]) - g.kv * (vy - v_ref[1]) + a_ref[1] - G_Y)
        fz = m * (-g.kp * (pz - p_ref[2]) - g.kv * (vz - v_ref[2]) + a_ref[2] - G_Z)
        thrust = float(fx * r02 + fy * r12 + fz * r22)
        nf = max(math.sqrt(fx * fx + fy * fy + fz * fz), 1e-9)
        b3x, b3y, b3z = fx / nf, fy / nf, fz / nf
        hx, hy = math.cos(yaw_ref), math.sin(yaw_ref)
        b2x, b2y, b2z = -b3z * hy, b3z * hx, b3x * hy - b3y * hx  # b3 × heading (heading z = 0)
        n2 = max(math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z), 1e-9)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        # e_R = ½ vee(R_dᵀR − RᵀR_d), with (R_dᵀR)_ij = (column i of R_d)·(column j of R)
        m01 = b1x * r01 + b1y * r11 + b1z * r21
        m10 = b2x * r00 + b2y * r10 + b2z * r20
        m02 = b1x * r02 + b1y * r12 + b1z * r22
        m20 = b3x * r00 + b3y * r10 + b3z * r20
        m12 = b2x * r02 + b2y * r12 + b2z * r22
        m21 = b3x * r01 + b3y * r11 + b3z * r21
        ex, ey, ez = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
        jx, jy, jz = self._inertia
        wx, wy, wz = floats(w_WB_B)
        hwx, hwy, hwz = jx * wx, jy * wy, jz * wz
        torque = (-g.kr * jx * ex - g.kw * hwx + (wy * hwz - wz * hwy),
                  -g.kr * jy * ey - g.kw * hwy + (wz * hwx - wx * hwz),
                  -g.kr * jz * ez - g.kw * hwz + (wx * hwy - wy * hwx))
        return max(thrust, 0.0), torque


def floats(v) -> list[float]:
    """Python floats of a short vector (arithmetic on NumPy scalars is several times slower)."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for two 3-vectors (np.cross costs ~15 µs of overhead per call at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

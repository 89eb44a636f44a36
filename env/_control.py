"""Controllers: a geometric SE(3) tracking controller (Lee, Leok and McClamroch, CDC 2010).

Position and velocity errors give the desired force F = −k_p·e_p − k_v·e_v + m·(a_d − g_W); its
projection on the body z axis is the collective thrust, its direction and the desired yaw give R_d, and
the attitude error e_R = ½·vee(R_dᵀR − RᵀR_d) and rate error e_ω give the body torque
τ = −k_R·e_R − k_ω·e_ω + ω × Jω. The quadrotor's mixer turns (thrust, torque) into rotor thrusts.
It only ever sees the state it is given (the estimate, in closed loop).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toa5g.estimators import G_W, quat_to_rot_single
from toa5g.estimators._kernels import geometric_thrusts

if TYPE_CHECKING:
    from ._dynamics import QuadrotorDynamics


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
        self.gains = gains or GeometricGains()
        g = self.gains
        self._params = np.array([self.mass, g.kp, g.kv, g.kr, g.kw, *self.inertia, G_W[2]], float)  # the kernel's

    def __call__(self, p_WB: np.ndarray, v_WB: np.ndarray, q_WB: np.ndarray, w_WB_B: np.ndarray,
                 p_ref: np.ndarray, v_ref: np.ndarray | None = None, a_ref: np.ndarray | None = None,
                 yaw_ref: float = 0.0) -> tuple[float, np.ndarray]:
        """(collective thrust [N], body torque [N·m]) to track the reference."""
        g = self.gains
        v_ref = np.zeros(3) if v_ref is None else v_ref
        a_ref = np.zeros(3) if a_ref is None else a_ref
        R = quat_to_rot_single(np.asarray(q_WB, float))
        force = self.mass * (-g.kp * (p_WB - p_ref) - g.kv * (v_WB - v_ref) + a_ref - G_W)
        thrust = float(force @ R[:, 2])
        b3 = force / max(np.linalg.norm(force), 1e-9)
        heading = np.array([np.cos(yaw_ref), np.sin(yaw_ref), 0.0])
        b2 = _cross(b3, heading)
        b2 /= max(np.linalg.norm(b2), 1e-9)
        R_d = np.column_stack([_cross(b2, b3), b2, b3])
        e_mat = 0.5 * (R_d.T @ R - R.T @ R_d)
        e_r = np.array([e_mat[2, 1], e_mat[0, 2], e_mat[1, 0]])
        J = self.inertia
        torque = -g.kr * J * e_r - g.kw * J * w_WB_B + _cross(w_WB_B, J * w_WB_B)
        return max(thrust, 0.0), torque

    def rotor_thrusts(self, dynamics: QuadrotorDynamics, p_WB: np.ndarray, v_WB: np.ndarray, q_WB: np.ndarray,
                      w_WB_B: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray,
                      yaw_ref: float) -> np.ndarray:
        """``dynamics.thrusts_for(*self(...))`` in one compiled call (``estimators/_kernels.c``): the (4,) rotor
        thrusts [N] of the law above through the mixer, clipped to the actuator range. All vectors are float64
        arrays."""
        out = np.empty(4)
        geometric_thrusts(out, p_WB, v_WB, q_WB, w_WB_B, p_ref, v_ref, a_ref, yaw_ref, self._params,
                          dynamics.unmix, dynamics.thrust_max_n)
        return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for two 3-vectors (np.cross costs ~15 µs of overhead per call at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

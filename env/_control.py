"""Controllers: a geometric SE(3) tracking controller (Lee, Leok and McClamroch, CDC 2010).

Position and velocity errors give the desired force F = −k_p·e_p − k_v·e_v + m·(a_d − g_W); its
projection on the body z axis is the collective thrust, its direction and the desired yaw give R_d, and
the attitude error e_R = ½·vee(R_dᵀR − RᵀR_d) and rate error e_ω give the body torque
τ = −k_R·e_R − k_ω·e_ω + ω × Jω. The quadrotor's mixer turns (thrust, torque) into rotor thrusts.
It only ever sees the state it is given (the estimate, in closed loop), so the commanded acceleration
a = −k_p·e_p − k_v·e_v + a_d is saturated, as flight stacks do: its vertical part to
[−max_descent_accel, max_climb_accel] and then its horizontal part so the tilt stays within max_tilt_deg. A jump of
the estimate then turns into a bounded manoeuvre instead of a flip. And the position the loop sees
(``EstimateFollower``) moves with the estimated velocity plus the estimate's jumps at no more than
max_jump_rate_mps, so a burst of bad range updates reaches the setpoint error slowly instead of at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from toa5g.estimators import G_W, quat_to_rot_single
from toa5g.estimators._kernels import geometric_thrusts
from toa5g.radio._schema import Spec, check_fields, positive

if TYPE_CHECKING:
    from ._dynamics import QuadrotorDynamics


@dataclass(frozen=True, kw_only=True)
class GeometricGains:
    """Gains per unit mass (position) and per unit inertia (attitude).

    Args:
        kp, kv: position and velocity gains [1/s², 1/s] (times the mass).
        kr, kw: attitude and rate gains [1/s², 1/s] (times the inertia, per axis).
        max_tilt_deg: the largest tilt the position loop may command [deg].
        max_climb_accel_mps2, max_descent_accel_mps2: limits of the commanded vertical acceleration [m/s²] (the
            descent one below free fall, so the thrust never drops to 0 on a bad estimate).
        max_jump_rate_mps: how fast the estimate's jumps (its position change beyond what its own velocity
            explains: the range updates) may reach the position loop [m/s]; None: at once. 1 m/s by default:
            on ``builtin:figure8``, industrial, 5 BS, quantized, 30 s, seeds 0-7, it cuts the crashes from 1 to 0
            (ESKF), 8 to 5 (graph) and 7 to 6 (EKF), for an RMS tracking error 3.5 % higher on mmMAGIC (ESKF,
            0.196 → 0.203 m), 17 % higher on the industrial flights that survived either way and 3-6 % higher
            on the 10-seed hovers; single flights elsewhere can go either way (see the README's closed-loop
            table). ``truth`` is not affected (its position moves with its velocity).
    """

    kp: float = 4.0
    kv: float = 3.0
    kr: float = 400.0
    kw: float = 40.0
    max_tilt_deg: float = 35.0
    max_climb_accel_mps2: float = 5.0
    max_descent_accel_mps2: float = 5.0
    max_jump_rate_mps: float | None = 1.0

    def __post_init__(self) -> None:
        check_fields(self, GAIN_OPTIONS)

    def command(self, a: np.ndarray) -> np.ndarray:
        """The commanded acceleration ``a`` (3,) [m/s²] within the limits: vertical first, then the tilt."""
        out = np.array(a, float)
        out[2] = min(max(out[2], -self.max_descent_accel_mps2), self.max_climb_accel_mps2)
        limit = math.tan(math.radians(self.max_tilt_deg)) * (out[2] - G_W[2])
        h = math.hypot(out[0], out[1])
        if h > limit:
            out[:2] *= limit / h
        return out


GAIN_OPTIONS: Mapping[str, Spec] = MappingProxyType({
    **{name: positive() for name in ("kp", "kv", "kr", "kw")},
    "max_tilt_deg": Spec(float, 0.0, 90.0, low_open=True, high_open=True, unit="deg"),
    "max_climb_accel_mps2": positive("m/s²"),
    "max_descent_accel_mps2": Spec(float, 0.0, -G_W[2], low_open=True, high_open=True, unit="m/s²"),
    "max_jump_rate_mps": positive("m/s", 1e3, optional=True)})
"""``GeometricGains``' ranges (the descent limit below free fall, so the thrust never drops to 0)."""


class EstimateFollower:
    """The position a controller flies on: it moves with the estimated velocity, and towards the estimated
    position at no more than ``max_rate_mps`` (None: it is the estimate). ``reset()`` starts it at the next
    estimate."""

    def __init__(self, max_rate_mps: float | None) -> None:
        self.max_rate_mps = max_rate_mps
        self._p: list[float] | None = None
        self._v: list[float] = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self._p = None

    def __call__(self, p_WB: np.ndarray, v_WB: np.ndarray, dt: float) -> np.ndarray:
        """The followed position (3,) for the estimate (p_WB, v_WB), ``dt`` [s] after the last call."""
        p, v = [float(x) for x in p_WB], [float(x) for x in v_WB]
        if not math.isfinite(sum(p) + sum(v)):  # a diverged estimate goes through (the env ends the episode)
            self._p = None
            return np.asarray(p_WB, float)
        if self.max_rate_mps is None or self._p is None:
            self._p, self._v = p, v
            return np.asarray(p_WB, float)
        pred = [a + 0.5 * (b + c) * dt for a, b, c in zip(self._p, self._v, v, strict=True)]
        jump = [a - b for a, b in zip(p, pred, strict=True)]
        size, step = math.sqrt(sum(j * j for j in jump)), self.max_rate_mps * dt
        scale = 1.0 if size <= step else step / size
        self._p, self._v = [a + scale * j for a, j in zip(pred, jump, strict=True)], v
        return np.array(self._p)


class GeometricController:
    """Geometric SE(3) controller for a quadrotor of ``mass`` [kg] and diagonal ``inertia`` [kg·m²]."""

    def __init__(self, mass: float, inertia: np.ndarray, gains: GeometricGains | None = None) -> None:
        self.mass = float(mass)
        self.inertia = np.asarray(inertia, float)
        self.gains = gains or GeometricGains()
        g = self.gains
        self._params = np.array([self.mass, g.kp, g.kv, g.kr, g.kw, *self.inertia, G_W[2],
                                 math.tan(math.radians(g.max_tilt_deg)), -g.max_descent_accel_mps2,
                                 g.max_climb_accel_mps2], float)  # the kernel's

    def __call__(self, p_WB: np.ndarray, v_WB: np.ndarray, q_WB: np.ndarray, w_WB_B: np.ndarray,
                 p_ref: np.ndarray, v_ref: np.ndarray | None = None, a_ref: np.ndarray | None = None,
                 yaw_ref: float = 0.0) -> tuple[float, np.ndarray]:
        """(collective thrust [N], body torque [N·m]) to track the reference."""
        g = self.gains
        v_ref = np.zeros(3) if v_ref is None else v_ref
        a_ref = np.zeros(3) if a_ref is None else a_ref
        R = quat_to_rot_single(np.asarray(q_WB, float))
        force = self.mass * (g.command(-g.kp * (p_WB - p_ref) - g.kv * (v_WB - v_ref) + a_ref) - G_W)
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

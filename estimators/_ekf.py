"""A direct-state extended Kalman filter on filterpy (the paper's EKF-versus-ESKF comparison: ``ekf``).

State x = [p_WB (3), v_WB (3), q_WB (4, wxyz), b_g (3), b_a (3)]: the quaternion is IN the state vector
(renormalized after each step), as in a textbook EKF, rather than a 3-dof error as in the ESKF. The
prediction is the same held-sample integration as the ESKF with its analytic 16x16 Jacobian; ranges are
scalar EKF updates through ``filterpy.kalman.ExtendedKalmanFilter``. filterpy is imported when a filter
is built (it takes about 2 s). With ``quantization_aware=True`` a quantized range is fused as the Gaussian
pseudo-range that moves its marginal to the cell posterior (as the ESKF); None (the default) is off here:
without the ESKF's EP window the cells lose on the coarse cells of the rougher scenarios (V2_02 industrial
5 BS, real IMU, seed 0: online ATE 1.70 → 3.69 m), though they win on mmMAGIC (0.26 → 0.18 m).
"""

from __future__ import annotations

import numpy as np

from toa5g.radio import RangeMeasurement

from ._eskf import G_W, EskfConfig
from ._messages import ImuSample, InitialState, Message, StateEstimate
from ._quantized import cell_blur_m, cell_posterior, implied_site
from ._registry import check_kind, check_time, checked_imu, usable_range
from ._so3 import quat_conj, quat_mul_exp_single, skew

PX, VX, QX, BGX, BAX = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)


def _left(q: np.ndarray) -> np.ndarray:
    """4x4 matrix L(q) with q ⊗ p = L(q) p."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _right(q: np.ndarray) -> np.ndarray:
    """4x4 matrix R(q) with p ⊗ q = R(q) p."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def _d_rotate_dq(q: np.ndarray, f: np.ndarray) -> np.ndarray:
    """3x4 derivative of R(q)·f = f + 2w(u×f) + 2u×(u×f) with respect to q = (w, u)."""
    w, u = q[0], q[1:]
    du = 2.0 * (-w * skew(f) + (u @ f) * np.eye(3) + np.outer(u, f) - 2.0 * np.outer(f, u))
    return np.column_stack([2.0 * np.cross(u, f), du])


def _d_exp(phi: np.ndarray) -> np.ndarray:
    """4x3 derivative of the quaternion Exp(φ) = [cos(θ/2), sin(θ/2)·φ/θ] with respect to φ."""
    theta = float(np.linalg.norm(phi))
    if theta < 1e-8:
        return np.vstack([-0.25 * phi[None, :], 0.5 * np.eye(3)])
    s, c = np.sin(0.5 * theta), np.cos(0.5 * theta)
    n = phi / theta
    top = -0.5 * s * n[None, :]
    vec = (s / theta) * (np.eye(3) - np.outer(n, n)) + 0.5 * c * np.outer(n, n)
    return np.vstack([top, vec])


def ekf_propagate(x: np.ndarray, w_m: np.ndarray, a_m: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(x⁺, ∂x⁺/∂x) of the held-sample integration of the 16-state x over ``dt``."""
    q = x[QX]
    f_b = a_m - x[BAX]
    w, u = q[0], q[1:]
    rot = np.eye(3) + 2.0 * w * skew(u) + 2.0 * skew(u) @ skew(u)  # R(q) for unit q, differentiated as is
    acc = rot @ f_b + G_W
    d_acc_dq = _d_rotate_dq(q, f_b)
    dq = quat_mul_exp_single(np.array([1.0, 0.0, 0.0, 0.0]), (w_m - x[BGX]) * dt)
    jac = np.eye(16)
    jac[PX, VX] = dt * np.eye(3)
    jac[PX, QX] = 0.5 * dt * dt * d_acc_dq
    jac[PX, BAX] = -0.5 * dt * dt * rot
    jac[VX, QX] = dt * d_acc_dq
    jac[VX, BAX] = -dt * rot
    jac[QX, QX] = _right(dq)
    jac[QX, BGX] = -dt * _left(q) @ _d_exp((w_m - x[BGX]) * dt)
    x_new = x.copy()
    x_new[PX] = x[PX] + x[VX] * dt + 0.5 * acc * dt * dt
    x_new[VX] = x[VX] + acc * dt
    x_new[QX] = _left(q) @ dq
    return x_new, jac


class DirectEkf:
    """Direct-state EKF for IMU + ranges built on filterpy (see the module docstring)."""

    def __init__(self, initial: InitialState, config: EskfConfig | None = None) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        self.config = config = config or EskfConfig()
        self._kf = ExtendedKalmanFilter(dim_x=16, dim_z=1)
        self._kf.x = np.concatenate([initial.p_WB, initial.v_WB, initial.q_WB, initial.b_g, initial.b_a])
        g = 0.5 * _left(initial.q_WB)[:, 1:]  # dq/dθ for a local attitude error
        cov = np.zeros((16, 16))
        cov[PX, PX] = config.sigma_p0_m ** 2 * np.eye(3)
        cov[VX, VX] = config.sigma_v0_mps ** 2 * np.eye(3)
        cov[QX, QX] = config.sigma_theta0_rad ** 2 * g @ g.T
        cov[BGX, BGX] = config.sigma_bg0_radps ** 2 * np.eye(3)
        cov[BAX, BAX] = config.sigma_ba0_mps2 ** 2 * np.eye(3)
        self._kf.P = cov
        self._t = float(initial.t)
        self._imu: tuple[np.ndarray, np.ndarray] | None = None
        self.n_rejected = 0
        self.nis: list[float] = []  # normalized innovation squared of each range (≈ 1 when consistent)
        self.n_cell_updates = 0  # ranges fused by their cell likelihood (``quantization_aware=True``)

    def process(self, message: Message) -> None:
        if isinstance(message, ImuSample):
            check_time(self._t, message.t, "IMU sample")
            w, a = checked_imu(message)
            self._predict_to(message.t)
            self._imu = (w, a)
        elif isinstance(message, RangeMeasurement):
            check_time(self._t, message.t, "range")
            check_kind("ekf", message, ("toa", "rtt"))  # no clock states
            if not usable_range(message):
                self.n_rejected += 1
                return
            self._predict_to(message.t)
            self._update(message)

    def estimate(self) -> StateEstimate:
        """The state with its covariance mapped to the ESKF's error order [δθ, δb_g, δv, δb_a, δp]."""
        x = self._kf.x
        q = x[QX] / np.linalg.norm(x[QX])
        t = np.zeros((15, 16))
        t[0:3, QX] = 2.0 * _left(quat_conj(q))[1:, :]  # δθ ≈ 2·vec(q̂⁻¹ ⊗ q)
        t[3:6, BGX] = np.eye(3)
        t[6:9, VX] = np.eye(3)
        t[9:12, BAX] = np.eye(3)
        t[12:15, PX] = np.eye(3)
        return StateEstimate(self._t, x[PX].copy(), q, x[VX].copy(), x[BGX].copy(), x[BAX].copy(),
                             t @ self._kf.P @ t.T)

    def _predict_to(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0 or self._imu is None:
            self._t = max(self._t, t)
            return
        w_m, a_m = self._imu
        q = self._kf.x[QX]
        x_new, jac = ekf_propagate(self._kf.x, w_m, a_m, dt)
        c = self.config
        g = 0.5 * _left(q)[:, 1:]
        noise = np.zeros((16, 16))
        noise[VX, VX] = c.accel_noise_density ** 2 * dt * np.eye(3)
        noise[QX, QX] = c.gyro_noise_density ** 2 * dt * g @ g.T
        noise[BGX, BGX] = c.gyro_random_walk ** 2 * dt * np.eye(3)
        noise[BAX, BAX] = c.accel_random_walk ** 2 * dt * np.eye(3)
        self._kf.x = x_new
        self._kf.P = jac @ self._kf.P @ jac.T + noise
        self._t = t

    def _update(self, z: RangeMeasurement) -> None:
        p_wa = np.asarray(z.p_WA, float)

        def h_jacobian(x: np.ndarray) -> np.ndarray:
            diff = x[PX] - p_wa
            jac = np.zeros((1, 16))
            jac[0, PX] = diff / np.linalg.norm(diff)
            return jac

        def h(x: np.ndarray) -> np.ndarray:
            return np.array([np.linalg.norm(x[PX] - p_wa)])

        value, var = z.range, z.sigma ** 2
        if self.config.quantization_aware and z.quantization_m > 0:  # the cell posterior, as the site giving it
            diff = self._kf.x[PX] - p_wa
            d = float(np.linalg.norm(diff))
            u = diff / max(d, 1e-9)
            prior_var = float(u @ self._kf.P[PX, PX] @ u)
            moments = cell_posterior(d, prior_var, z.range, z.quantization_m,
                                     cell_blur_m(z, self.config.quantization_noise_floor_m))
            if moments is not None:
                lam, nu = implied_site(d, prior_var, *moments, z.range)
                value, var = nu / lam, 1.0 / lam
                self.n_cell_updates += 1
        self._kf.update(np.array([value]), h_jacobian, h, R=np.array([[var]]))
        self.nis.append(float(self._kf.y @ np.linalg.solve(self._kf.S, self._kf.y)))
        self._kf.x[QX] /= np.linalg.norm(self._kf.x[QX])

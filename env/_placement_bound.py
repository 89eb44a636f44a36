"""The reference flight, the range sigmas and the reduced posterior bound that ``toa5g place`` scores sets with.

See ``env/_place.py`` for what is computed and why it equals ``position_bound``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from toa5g.estimators import G_W, EskfConfig, position_bound, quat_to_rot
from toa5g.estimators._eskf import P as _POS
from toa5g.estimators._eskf import prior_covariance, process_noise_diagonal
from toa5g.estimators._kernels import eskf_propagate_covariance
from toa5g.radio import (
    SPEED_OF_LIGHT,
    Deployment,
    RangeModel,
    SignalRadio,
    epoch_times,
    get_scenario,
)


# -- the flight and the range model --------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PlacementFlight:
    """The known flight the bound is computed on.

    Args:
        name: the sequence's name.
        t: (N,) IMU ticks [s]; p_WB, q_WB (wxyz), w_WB_B, f_WB_B: the true pose, angular velocity and specific
            force there (ideal, bias-free).
        t_epoch: (K,) ToA epochs [s]; p_epoch: (K, 3) the true position there (interpolated on the ticks, as
            ``position_bound`` does). rate_hz: the ToA rate [Hz].
    """

    name: str
    t: np.ndarray
    p_WB: np.ndarray
    q_WB: np.ndarray
    w_WB_B: np.ndarray
    f_WB_B: np.ndarray
    t_epoch: np.ndarray
    p_epoch: np.ndarray
    rate_hz: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])


def placement_flight(sequence: str, ground_truth: str | None = None, duration_s: float | None = None,
                     rate_hz: float = 5.0, imu_rate_hz: float = 200.0) -> PlacementFlight:
    """The reference flight of ``sequence`` (as ``load_motion`` reads it) on an ``imu_rate_hz`` grid, with ToA
    epochs at ``rate_hz`` from its first tick."""
    from ._replay import ReplayConfig, load_motion

    RangeModel(rate_hz=rate_hz)  # checks the rate
    if not (imu_rate_hz > 0 and math.isfinite(imu_rate_hz)):
        raise ValueError(f"imu_rate_hz must be a finite number > 0 Hz, got {imu_rate_hz!r}")
    motion, _, _, name = load_motion(ReplayConfig(sequence=sequence, ground_truth=ground_truth,
                                                  duration_s=duration_s))
    t = np.arange(motion.t_start, motion.t_end + 1e-9, 1.0 / imu_rate_hz)
    if len(t) < 2:
        raise ValueError(f"{sequence}: the flight is too short for a bound ({len(t)} IMU tick)")
    truth = motion.evaluate(t)
    f_WB_B = np.einsum("nji,nj->ni", truth.R_WB, truth.a_WB - G_W)  # R_WBᵀ(a − g)
    t_epoch = epoch_times(t[0], t[-1], rate_hz)
    p_epoch = np.column_stack([np.interp(t_epoch, t, truth.p_WB[:, i]) for i in range(3)])
    return PlacementFlight(name=name, t=t, p_WB=truth.p_WB, q_WB=truth.q_WB, w_WB_B=truth.w_WB_B, f_WB_B=f_WB_B,
                           t_epoch=t_epoch, p_epoch=p_epoch, rate_hz=float(rate_hz))


def los_range_sigma_m(deployment: Deployment, scenario: str | None = None) -> float:
    """The range sigma of a line-of-sight link of ``deployment``'s radio in ``scenario`` (default: the
    deployment's) [m]: what the radio tells its estimators."""
    radio = deployment.radio
    s = get_scenario(scenario or deployment.scenario)
    if radio.model == "signal":
        return float(SignalRadio(scenario=s, detector=radio.detector).range_sigma_m)
    return float(RangeModel(kind=radio.model, rate_hz=radio.rate_hz).sigma_m(s))


def nlos_range_sigma_m(deployment: Deployment, los_sigma_m: float | None = None) -> float:
    """The sigma given an obstructed link: hypot(LOS sigma, RMS of the NLOS excess range c·10^μ·exp((σ ln 10)²))
    of the deployment's ``nlos`` model [m] (see the module docstring for why)."""
    nlos = deployment.nlos
    los = los_range_sigma_m(deployment) if los_sigma_m is None else los_sigma_m
    rms = SPEED_OF_LIGHT * 10.0 ** nlos.lg_delay_mu * math.exp((nlos.lg_delay_sigma * math.log(10.0)) ** 2)
    return float(math.hypot(los, rms))


def link_sigmas(deployment: Deployment, flight: PlacementFlight, p_WA: np.ndarray, los_sigma: np.ndarray,
                 nlos_sigma_m: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(K, n) the sigma of every link at every epoch (inf: dropped) and (K, n) whether the obstacles block it."""
    los_sigma = np.broadcast_to(np.asarray(los_sigma, float), (len(p_WA),))
    sigma = np.broadcast_to(los_sigma, (len(flight.t_epoch), len(p_WA))).copy()
    blocked = np.zeros(sigma.shape, bool)
    if deployment.obstacles:
        blocked = deployment.loss_db(flight.p_epoch, p_WA) > 0
        if nlos_sigma_m is None:
            nlos = np.array([nlos_range_sigma_m(deployment, s) for s in los_sigma])
        else:
            nlos = np.full(len(p_WA), float(nlos_sigma_m))
        sigma = np.where(blocked, nlos[None, :], sigma)
    return sigma, blocked


def flight_bound(flight: PlacementFlight, p_WA: np.ndarray, sigma: np.ndarray, config: EskfConfig | None) -> float:
    """``position_bound(...).filter_rms_m()`` of the BS ``p_WA`` (n, 3) with link sigmas (K, n) (inf: dropped)."""
    k, n = sigma.shape
    t_range = np.repeat(flight.t_epoch, n)
    p_range = np.tile(np.asarray(p_WA, float), (k, 1))
    s = sigma.ravel()
    keep = np.isfinite(s)
    return position_bound(flight.t, flight.p_WB, flight.q_WB, flight.w_WB_B, flight.f_WB_B, t_range[keep],
                          p_range[keep], s[keep], config).filter_rms_m()


# -- the reduced bound ---------------------------------------------------------------------------
class ReducedBound:
    """The filtering bound's mean square reduced to the ToA epochs (see the module docstring).

    It follows ``position_bound``'s event order exactly: each tick's bound is read after propagating to it and
    before the ranges at that tick; a step is split at a range epoch and uses the tick's state at its start.
    """

    def __init__(self, flight: PlacementFlight, config: EskfConfig | None = None) -> None:
        config = config or EskfConfig()
        t = flight.t
        R = np.ascontiguousarray(quat_to_rot(np.asarray(flight.q_WB, float)))
        w = np.ascontiguousarray(flight.w_WB_B, float)
        f = np.ascontiguousarray(flight.f_WB_B, float)
        qc = process_noise_diagonal(config)
        epochs = flight.t_epoch
        self.prior = prior_covariance(config)
        self.n_ticks = len(t)
        phis, qs = [], []
        weights, consts = [np.zeros((15, 15))], [0.0]
        phi, q = np.eye(15), np.zeros((15, 15))  # the map from the last anchor (start or epoch update) on
        t_now, j = t[0], 0
        for i in range(len(t)):
            dt = t[i] - t_now
            if dt > 0:
                k = max(i - 1, 0)
                eskf_propagate_covariance(q, phi, R[k], w[k], f[k], dt, qc)
                t_now = t[i]
            rows = phi[_POS]
            weights[-1] += rows.T @ rows  # trace P_pos = ⟨P_anchor, Φ_posᵀΦ_pos⟩ + trace Q_pos
            consts[-1] += float(np.trace(q[_POS, _POS]))
            t_next = t[i + 1] if i + 1 < len(t) else np.inf
            while j < len(epochs) and epochs[j] < t_next:
                dt = epochs[j] - t_now
                if dt > 0:
                    eskf_propagate_covariance(q, phi, R[i], w[i], f[i], dt, qc)
                    t_now = epochs[j]
                phis.append(phi)
                qs.append(q)
                phi, q = np.eye(15), np.zeros((15, 15))
                weights.append(np.zeros((15, 15)))
                consts.append(0.0)
                j += 1
        self.phis, self.qs = np.array(phis), np.array(qs)
        self.weights, self.consts = np.array(weights), np.array(consts)

    def rms(self, info: np.ndarray) -> np.ndarray:
        """(B,) filter RMS bound [m] of B range sets given their position information (K, B, 3, 3) per epoch."""
        n_sets = info.shape[1]
        cov = np.empty((15, n_sets, 15))  # cov[i, b, j] = P_b[i, j]: Φ·P·Φᵀ of every set as two plain products
        cov[:] = self.prior[:, None, :]
        columns, rows = cov.reshape(15, -1), cov.reshape(-1, 15)
        left = np.empty((15, n_sets * 15))
        left_rows = left.reshape(-1, 15)
        delta = np.empty((n_sets, 15, 15))
        total = np.full(n_sets, float(np.sum(self.prior * self.weights[0]) + self.consts[0]))
        eye3 = np.eye(3)
        for k in range(len(self.phis)):
            phi = self.phis[k]
            np.matmul(phi, columns, out=left)
            np.matmul(left_rows, phi.T, out=rows)
            cov += self.qs[k][:, None, :]
            a = cov[:, :, _POS].transpose(1, 0, 2)  # (B, 15, 3) = P⁻[:, pos]
            m = info[k]
            gain = _inv3(eye3 + m @ a[:, _POS, :]) @ m  # M(I + BM)⁻¹ = (I + MB)⁻¹M
            np.matmul(a @ gain, a.transpose(0, 2, 1), out=delta)
            cov -= delta.transpose(1, 0, 2)
            if k % 16 == 0:  # the products keep P symmetric to rounding; removing the drift now and then is enough
                cov[:] = 0.5 * (cov + cov.transpose(2, 1, 0))
            total += np.einsum("ibj,ij->b", cov, self.weights[k + 1]) + self.consts[k + 1]
        return np.sqrt(np.maximum(total, 0.0) / self.n_ticks)


def _inv3(m: np.ndarray) -> np.ndarray:
    """The inverses of a stack of 3 × 3 matrices (..., 3, 3) by cofactors (faster than a batched LAPACK call)."""
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    g, h, i = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    out = np.empty_like(m)
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = e * i - f * h, c * h - b * i, b * f - c * e
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = f * g - d * i, a * i - c * g, c * d - a * f
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * out[..., 0, 0] + b * out[..., 1, 0] + c * out[..., 2, 0]
    return out / det[..., None, None]


def link_information(flight: PlacementFlight, p_WA: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(K, n, 3, 3) u·uᵀ/σ² of each BS at each epoch (0 for a dropped link)."""
    diff = flight.p_epoch[:, None, :] - np.asarray(p_WA, float)[None, :, :]
    u = diff / np.linalg.norm(diff, axis=2, keepdims=True)
    return u[..., :, None] * u[..., None, :] / (sigma ** 2)[..., None, None]

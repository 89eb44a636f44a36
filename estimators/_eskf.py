"""The paper's 15-state error-state Kalman filter (ESKF) for IMU + ToA ranges.

Nominal state [q_WB, b_g, v_WB, b_a, p_WB]; error state δx = [δθ, δb_g, δv, δb_a, δp] in the
paper's order (its Eq. "err-state"). Attitude error is local: R_WB = R̂_WB·Exp(δθ), so the paper's
F and G are used with R̂ meaning R_WB (its R̂ᵀ multiplies body vectors into W):

    δθ̇ = −[ω̂]×δθ − δb_g − n_g            ω̂ = ω_m − b_g
    δv̇ = −R̂[â]×δθ − R̂ δb_a − R̂ n_a      â = a_m − b_a
    δṗ = δv,  δḃ_g = n_wg,  δḃ_a = n_wa

Propagation is discrete: Φ = I + FΔt + ½(FΔt)², Q_d = G Q_c Gᵀ Δt with the continuous densities²
(the estimation reference, §3: as accurate as the paper's RK4-Lyapunov and faster). Each IMU
sample is held over the interval that follows it; a range is applied at its exact time (the held
sample propagates the filter up to it). Range update: h = ‖p − p_WA‖, H = [0₁ₓ₁₂, (p̂ − p_WA)ᵀ/d],
one scalar update per range (sequential, relinearized), with the symmetric covariance form.
Earth rotation is neglected (as in the paper).

Offline, ``smoothed_trajectory()`` runs an error-state Rauch–Tung–Striebel pass over the range epochs
(the filter records, per epoch, the predicted and updated state and covariance and the transition
Φ since the previous epoch); the smoothed corrections between two epochs are blended linearly over
the IMU ticks. Quantized ranges can instead be smoothed by expectation propagation (EP) on the same
records, over the whole run (``ep_passes``) or, for the online estimate, over a causal window
(``ep_window_s``). ``EskfPaper`` keeps the paper's form (all ranges of an epoch in one vector update,
P ← (I − KH)P, no gating) for comparison.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from toa5g.radio import OSCILLATORS, SPEED_OF_LIGHT, ClockModel, RangeMeasurement
from toa5g.radio._schema import OptionError, Spec, check_fields, nonnegative, positive

from ._kernels import (
    all_finite,
    eskf_inject,
    eskf_propagate,
    eskf_propagate_covariance,
    eskf_range_cell,
    eskf_range_fuse,
    eskf_range_geometry,
    stacked_update,
)
from ._kernels import ep_smooth as ep_smooth_kernel
from ._messages import GroundTruth, ImuSample, InitialState, Message, StateEstimate
from ._quantized import MIN_CELL_MASS, QuantizedSites, cell_blur_m, cell_posterior, range_marginals
from ._registry import UnsupportedMeasurement, check_kind, check_time, checked_imu, usable_range
from ._so3 import quat_exp, quat_log_between_single, quat_mul, quat_mul_exp_single, quat_to_rot_single, skew
from ._stationary import SENSOR_NOISE_DENSITIES, RestDetector

G_W = np.array([0.0, 0.0, -9.81])
"""Gravity in W [m/s²]."""
_G_Z = float(G_W[2])

_CHI2_3DOF_99 = 11.34  # 99 % point of χ² with 3 degrees of freedom

CELL_MIN_RANGES = 4
"""``EskfConfig.quantization_aware=None``: an epoch fuses its quantized ranges by their cells when the epoch before
it fused at least this many ranges (a 3-D position fix and one more), else as Gaussians."""

CELL_QUIET_S = 10.0
"""``quantization_aware=None`` also needs the NLOS test to have refused no range in the last this many seconds: the
cell likelihood assumes every fused range's error lies in its cell, and where ranges are being refused, NLOS ranges
that slip under the test are about."""

RANGE_NOISE_RATE = 0.1
"""``EskfConfig.robust_ranges``: each fused range without cells moves its link's running excess variance (squared
innovation less the prior's share, r² − HPHᵀ, which a range of honest σ averages to σ²) this fraction of the way
(about 10 epochs: 2 s at 5 Hz)."""
RANGE_NOISE_EXCESS = 2.0
"""A link's ranges are fused with that running variance instead of σ² once it exceeds σ² by this factor: an honest σ
stays (its 10-sample average rarely doubles), an overconfident one (a detector's resolution where multipath rules)
is replaced by what the link shows."""
RANGE_NOISE_CAP = 25.0
"""One range adds at most this many times its link's running variance (or σ², the larger; a 5 σ error) to it:
outliers do not make it."""

RANGE_HUBER_K = 1.5
"""``robust_ranges``: a range without cells whose innovation exceeds this many σ pulls as Huber's loss says (its
variance grown in proportion to the excess, so its pull stays at k σ's), not as a Gaussian's ever-stronger one."""

TH, BG, V, BA, P = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
POSITION_COLUMNS = np.arange(12.0, 15.0)  # δp in the error state (float64 indices, as the kernel reads them)
_CLOCKED_COLUMNS = np.arange(12.0, 16.0)  # δp and the UE clock offset in [error state, c·b, c·ḃ]
MAX_STATES = 64  # the compiled stacked update's limit: the 15 error states, the UE clock and the gNBs' biases
_NOMINAL = ((0, 4), (4, 7), (7, 10), (10, 13), (13, 16))  # q, b_g, v, b_a, p in ``Eskf._x``
_ESKF_KINDS = ("toa", "rtt", "pseudorange", "tdoa")  # the measurement kinds the ESKF models


def transition(R_WB: np.ndarray, w: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
    """Φ = I + FΔt + ½(FΔt)² of the error state for attitude R_WB, ω̂ = ``w`` and â = ``a`` (both in B)."""
    F = np.zeros((15, 15))
    F[TH, TH] = -skew(w)
    F[TH, BG] = -np.eye(3)
    F[V, TH] = -R_WB @ skew(a)
    F[V, BA] = -R_WB
    F[P, V] = np.eye(3)
    Fdt = F * dt
    return np.eye(15) + Fdt + 0.5 * (Fdt @ Fdt)


def range_rows(p: np.ndarray, p_WA: np.ndarray, p_ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(h (m,), ∂h/∂p (m, 3)) of ranges from ``p`` to the antennas ``p_WA`` (m, 3): h = ‖p − p_WA,k‖, less
    ‖p − p_ref‖ for range differences to ``p_ref``; the rows of the ESKF's and the bound's stacked updates."""
    diff = np.asarray(p, float) - np.asarray(p_WA, float)
    d = np.linalg.norm(diff, axis=1)
    J = diff / d[:, None]
    if p_ref is None:
        return d, J
    diff_ref = np.asarray(p, float) - np.asarray(p_ref, float)
    d_ref = float(np.linalg.norm(diff_ref))
    return d - d_ref, J - diff_ref / d_ref


def clock_fix(cov: np.ndarray, p: np.ndarray, p_WA: np.ndarray, z: np.ndarray, sigma: np.ndarray,
              drift_sigma_mps: float) -> tuple[float, np.ndarray, np.ndarray]:
    """A UE clock started from one epoch's pseudoranges ``z`` at the position ``p`` of error covariance ``cov``:
    (c·b [m] = the precision-weighted mean of z_k − ‖p − p_WA,k‖, P_xc (15, 2), P_cc (2, 2)), with the covariance
    that estimate has (its ranges' noise and the position's error along the mean line of sight ū: δb = n̄ − ūᵀδp)
    and the drift's prior spread ``drift_sigma_mps`` (c·ḃ, uncorrelated)."""
    diff = np.asarray(p, float) - p_WA
    d = np.linalg.norm(diff, axis=1)
    w = 1.0 / np.asarray(sigma, float) ** 2
    noise, w = 1.0 / w.sum(), w / w.sum()
    u_bar = (w[:, None] * diff / d[:, None]).sum(axis=0)
    P_xc = np.zeros((15, 2))
    P_xc[:, 0] = -cov[:, P] @ u_bar
    return (float(w @ (np.asarray(z, float) - d)), P_xc,
            np.diag([noise + float(u_bar @ cov[P, P] @ u_bar), drift_sigma_mps ** 2]))


def sync_spread(config: EskfConfig) -> tuple[float, float]:
    """(prior σ [m], random walk [m/√s]) of each gNB's sync bias, from ``sync_sigma_ns`` and ``sync_wander_ns``."""
    return config.sync_sigma_ns * 1e-9 * SPEED_OF_LIGHT, config.sync_wander_ns * 1e-9 * SPEED_OF_LIGHT


class ClockStates:
    """The states an unsynchronized network adds after the ESKF's 15 error states, shared by the ESKF and the
    posterior bound.

    First the UE clock [c·b, c·ḃ] [m, m/s] of pseudoranges (with a ``clock`` model; none for TDoA, where it
    cancels), then, with ``sync_sigma_m`` > 0, one synchronization bias β_i = −c·δ_i [m] per gNB as its ranges come
    in (prior N(0, ``sync_sigma_m``²), a random walk of ``sync_wander`` [m/√s]): a pseudorange is
    ‖p − p_WA,i‖ + c·b + β_i, a difference ‖p − p_WA,i‖ − ‖p − p_ref‖ + β_i − β_ref. Holds the block's estimate
    ``x``, covariance ``P_cc`` and cross-covariance ``P_xc`` (15, n) with the error state, at time ``t``.
    """

    def __init__(self, clock: ClockModel | None, sync_sigma_m: float = 0.0, sync_wander: float = 0.0) -> None:
        self.clock = clock
        self.ue = 0 if clock is None else 2
        self.x = np.zeros(self.ue)
        self.P_cc = np.zeros((self.ue, self.ue))
        self.P_xc = np.zeros((15, self.ue))
        self.sync_sigma_m, self.sync_wander = sync_sigma_m, sync_wander
        self.bias: dict[int, int] = {}  # bs_id -> its β's index in the block
        self.t = 0.0
        self._joint = np.zeros((0, 0))
        self._transition: tuple = ((None, None), None, None)  # ((dt, n), F, Q) of the last ``predict``

    def add_biases(self, ids: list[int]) -> None:
        """Bias states for the gNBs of ``ids`` not met before (none without ``sync_sigma_m``)."""
        new = [i for i in dict.fromkeys(ids) if i not in self.bias] if self.sync_sigma_m > 0 else []
        if not new:
            return
        n, m = len(self.x), len(new)
        if 15 + n + m > MAX_STATES:
            raise OptionError(f"sync_sigma_ns: one bias state per gNB needs {15 + n + m} states, at most "
                              f"{MAX_STATES} are supported; use fewer gNBs or sync_sigma_ns=0")
        self.bias.update({i: n + k for k, i in enumerate(new)})
        P_cc = np.zeros((n + m, n + m))
        P_cc[:n, :n] = self.P_cc
        P_cc[n:, n:] = np.eye(m) * self.sync_sigma_m ** 2
        self.x, self.P_cc = np.concatenate([self.x, np.zeros(m)]), P_cc
        self.P_xc = np.hstack([self.P_xc, np.zeros((15, m))])

    def predict(self, phi: np.ndarray, t: float) -> np.ndarray:
        """Advance the block to ``t`` with the error state's Φ since ``self.t``; returns the block's F."""
        dt, n = t - self.t, len(self.x)
        if self._transition[0] != (dt, n):  # (epochs come at a steady rate: the last one's F and Q)
            F, Q = np.eye(n), np.zeros((n, n))
            if self.ue:
                F[:2, :2], Q_ue = self.clock.transition(dt)
                Q[:2, :2] = Q_ue * SPEED_OF_LIGHT ** 2
            if n > self.ue and self.sync_wander > 0:
                Q[self.ue:, self.ue:] = np.eye(n - self.ue) * (self.sync_wander ** 2 * dt)
            self._transition = ((dt, n), F, Q)
        _, F, Q = self._transition
        self.x = F @ self.x
        self.P_xc = phi @ self.P_xc @ F.T
        self.P_cc = F @ self.P_cc @ F.T + Q
        self.t = t
        return F

    def start(self, cov: np.ndarray, p: np.ndarray, p_WA: np.ndarray, z: np.ndarray, sigma: np.ndarray,
              ids: list[int], drift_sigma_mps: float) -> None:
        """Start the UE clock from one epoch's pseudoranges ``z`` from the gNBs ``ids`` at ``p_WA`` at the predicted
        position ``p`` (``clock_fix``), their biases first: the fix then also carries their spread (its offset is
        c·b + Σ w_k β_k)."""
        self.add_biases(ids)
        offset, P_xc, P_cc = clock_fix(cov, p, p_WA, z, sigma, drift_sigma_mps)
        self.x[0] = offset
        self.P_xc[:, :2], self.P_cc[:2, :2] = P_xc, P_cc
        if self.bias:
            w = sigma ** -2.0 / np.sum(sigma ** -2.0)
            idx = [self.bias[i] for i in ids]
            self.P_cc[0, 0] += self.sync_sigma_m ** 2 * float(w @ w)
            self.P_cc[0, idx] = self.P_cc[idx, 0] = -w * self.sync_sigma_m ** 2

    def joint(self, P: np.ndarray) -> np.ndarray:
        """The joint covariance [error state, block] with the error state's ``P`` (a scratch buffer: copy to keep)."""
        n = 15 + len(self.x)
        if self._joint.shape[0] != n:
            self._joint = np.zeros((n, n))
        joint = self._joint
        joint[:15, :15], joint[:15, 15:], joint[15:, :15], joint[15:, 15:] = P, self.P_xc, self.P_xc.T, self.P_cc
        return joint

    def take(self, joint: np.ndarray) -> np.ndarray:
        """Keep the block's part of an updated ``joint``; returns its error-state part."""
        self.P_xc, self.P_cc = joint[:15, 15:].copy(), joint[15:, 15:].copy()
        return joint[:15, :15].copy()

    def rows(self, ids: list[int], ref_ids: list[int] | None, J: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                    np.ndarray]:
        """(cols, H, h) of one stacked update of rows from the gNBs ``ids`` (pseudoranges; differences to
        ``ref_ids``) whose position Jacobian is ``J`` (m, 3): the joint covariance's columns it touches (float64
        indices), H in them, and what the block adds to each row's prediction (a difference leaves the UE clock
        out: it cancels)."""
        ue = bool(self.ue) and ref_ids is None
        if self.sync_sigma_m <= 0 and ue:  # the UE clock alone (the default): [δp, c·b]
            H = np.empty((len(ids), 4))
            H[:, :3], H[:, 3] = J, 1.0
            return _CLOCKED_COLUMNS, H, np.full(len(ids), self.x[0])
        self.add_biases(ids + (ref_ids or []))
        met = [i for i in dict.fromkeys(ids + (ref_ids or [])) if i in self.bias]
        block = ([0] if ue else []) + [self.bias[i] for i in met]
        H = np.zeros((len(ids), 3 + len(block)))
        H[:, :3] = J
        if ue:
            H[:, 3] = 1.0
        at = {i: 3 + len(block) - len(met) + k for k, i in enumerate(met)}
        for r, i in enumerate(ids):
            if i in at:
                H[r, at[i]] += 1.0
            if ref_ids is not None and ref_ids[r] in at:
                H[r, at[ref_ids[r]]] -= 1.0
        return (np.concatenate([POSITION_COLUMNS, 15.0 + np.array(block, float)]), H,
                H[:, 3:] @ self.x[block])


def stacked_update_reference(P: np.ndarray, cols: np.ndarray, H: np.ndarray, R: np.ndarray,
                             r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(δx, P⁺, NIS) of one vector update in the Joseph form, H nonzero only in the columns ``cols`` (H: those
    columns): the NumPy reference of the compiled ``stacked_update``."""
    cols = np.asarray(cols, int)
    PHt = P[:, cols] @ H.T
    S = H @ PHt[cols] + R
    X = np.linalg.solve(S, np.column_stack([PHt.T, r]))  # S⁻¹ [H P | r]
    K = X[:, :len(P)].T
    A = np.eye(len(P))
    A[:, cols] -= K @ H
    out = A @ P @ A.T + K @ R @ K.T
    return K @ r, 0.5 * (out + out.T), float(r @ X[:, len(P)])


def process_noise_diagonal(config: EskfConfig) -> np.ndarray:
    """(15,) continuous white-noise densities² per error component (isotropic: G Q_c Gᵀ needs no R)."""
    qc = np.zeros(15)
    qc[TH] = config.gyro_noise_density ** 2
    qc[BG] = config.gyro_random_walk ** 2
    qc[V] = config.accel_noise_density ** 2
    qc[BA] = config.accel_random_walk ** 2
    return qc


def prior_covariance(config: EskfConfig) -> np.ndarray:
    """(15, 15) diagonal prior covariance from the config's 1-sigma values."""
    sig = np.repeat([config.sigma_theta0_rad, config.sigma_bg0_radps, config.sigma_v0_mps, config.sigma_ba0_mps2,
                     config.sigma_p0_m], 3)
    return np.diag(sig ** 2)


@dataclass(frozen=True, kw_only=True)
class EskfConfig:
    """Noise densities and the prior's spread.

    The default densities are inflated over the ADIS16448 datasheet to cover the rotor vibration
    of real in-flight IMU data (about 1 m/s² and 0.04 rad/s at 200 Hz, see the EuRoC reference).
    That vibration sits above 10 Hz and mostly averages out in the double integral: the real
    accelerometer residual below 10 Hz is 0.002-0.045 m/s²/√Hz on V1_03/V2_02, and
    ``accel_noise_density=0.03`` smooths 19 of the 24 real-IMU rows of the paper's grid (graph, quantized,
    seed 0) better, but loses V1_01 with 2-3 BS badly (2 BS: 4.4 vs 1.4 m), so it is not the default.
    With the default zero-velocity updates it gives the best 5-BS results on real EuRoC data (see the README).

    Args:
        gyro_noise_density: [rad/s/√Hz]. gyro_random_walk: [rad/s²/√Hz].
        accel_noise_density: [m/s²/√Hz]. accel_random_walk: [m/s³/√Hz].
        sigma_p0_m, sigma_v0_mps, sigma_theta0_rad, sigma_bg0_radps, sigma_ba0_mps2: 1-sigma of the
            prior on position, velocity, attitude, gyro bias and accelerometer bias.
        gate_chi2: reject a range whose normalized squared innovation exceeds this (None: keep all; 25 is
            a 5-sigma gate). Off by default: with a range sigma smaller than the real errors (the nominal
            sigma of the refined detector on industrial channels) a gate rejects everything once the
            filter drifts, and it never recovers (measured: V1_03 industrial, 433 m).
        nlos_gate_sigma: refuse a range LONGER than predicted by more than this many innovation sigmas (None:
            off): a blocked direct path only ever adds delay, so the test is one-sided; a range shorter than
            predicted is refused only beyond 3× that (a detector's false early peak), so a filter that drifted
            while refusing gets its shorter ranges back as its covariance grows (``gate_chi2`` can lock out). A
            refused link stays refused until its innovation has been within 1 σ for 3 epochs in a row
            (``NlosScreen``; the ``graph`` applies it against its IMU prediction, ``ekf`` does not). 5 by
            default: on the paper's (all line-of-sight) grid it refuses nothing, so every result there is
            unchanged (36 ESKF runs bit-identical), while in the ``factory`` hall (60 % NLOS links, excess 5-150 m)
            the online ATE (Gaussian update) drops from 14.5 to 3.7 m on ``factory-aisle`` and 11.6 to 3.0 m on
            ``factory-loop`` (fusing only the LOS ranges, as an oracle, gives 3.5 / 3.3 m: the LOS geometry itself
            is weak there).
            3 σ does better in the factory (4.0 / 2.1 m) but refuses 1-3 % of the LOS ranges on the paper's grid
            and loses up to 49 % there (V1_03 3GPP 5 BS).
        robust_ranges: fuse ranges robustly: each link's noise variance is learned from its own innovations
            (``RANGE_NOISE_RATE``) and replaces the declared σ² once it exceeds it ``RANGE_NOISE_EXCESS``-fold, and
            a range beyond ``RANGE_HUBER_K`` σ pulls with Huber's bounded influence instead of being refused or
            fused at full weight. None (the default): for the ranges whose σ is a detector's resolution floor
            (``ToaDiagnostics.sigma_floor``: the ``signal`` radio's interpolating detectors, ``refined``,
            ``robust``, ``tapered``, which declare 0.05-0.08 sample, 0.12 m on ``industrial``, where multipath
            scatters their ranges by 0.2-0.5 m with metre tails); True: every range without cells; False: none.
            Quantized ranges (cells) are never touched, so neither is any result of the paper's grid. Measured on
            ``industrial`` with the ``robust`` detector (``toa5g track --reference builtin:figure8 --scenario
            industrial --radio signal --detector robust``, seeds 0-9): off, 7 of 10 flights crash within 35 s;
            on, 2 do. On the ``paper`` detector, whose σ is its whole integer-sample error, it loses (V1_03 and
            V2_02 replays, seeds 1-3: online up to 1.5×), and on the ideal ``gaussian`` radio it costs 4 % of the
            hover error: there it stays off unless asked for.
        joseph: use the Joseph form P ← (I − KH)P(I − KH)ᵀ + KRKᵀ for the range update.
        relinearize: linearize each range of an epoch at the state updated by the ranges before it
            (iterated); False linearizes every range of the epoch at the predicted state, which is
            exactly the batch (vector) Kalman update done sequentially.
        smoother: record the epochs needed by ``smoothed_trajectory()`` (a few kB per second).
        quantization_aware: for a range with ``quantization_m`` > 0, use its real likelihood (the true
            range lies in the cell range ± quantization_m/2, blurred by the remaining noise) instead of a
            Gaussian of ``sigma``: the posterior moments of the range are matched exactly and applied as a
            linear-Gaussian update. True: always; False: never; None (the default): an epoch uses the cells when
            the epoch before it fused at least ``CELL_MIN_RANGES`` (4) ranges, else Gaussians. The rule comes from
            the real-IMU grid of the paper (seed 0, with the 2 s window): the cells lower the online ATE on all 18
            rows with 4-5 BS (0.39-0.77×, smoothed at most 1.003×) but are mixed with 3 BS (online 0.27-1.16×,
            smoothed up to 3.8×) and lose on all rows with 2 BS: with fewer ranges than a position fix needs, the
            prior along the weak direction is wide, and each cell-edge crossing becomes a mm-level measurement
            that the IMU model cannot carry. And only after ``CELL_QUIET_S`` (10 s) without an NLOS refusal: in the
            ``factory`` (5 seeds, 60 s) the cells alone were worse than Gaussians (factory-aisle 5.29 vs 3.94 m,
            factory-loop 3.99 vs 3.26 m online), as NLOS ranges that slip under the test meet the cells' hard
            edges; the quiet period gives the Gaussian numbers back there (refusing the cells only to the refused
            links did not: 5.09 / 3.77 m), at the price of the lab file's gain (lissajous / circle online 0.29 /
            0.23 m with the cells, 0.53 / 0.41 m without). The EKF and the ``graph`` use the cells only with True
            (see ``GraphConfig.imu``). Pseudoranges from a radio that samples on the UE's clock keep their cells
            (``MeasurementMaker``): they are fused row by row on the joint state with the clock block, by the same
            rule (V1_01 / V2_02, real IMU, mmMAGIC, seed 0, online ATE with / without the cells: 5 BS 0.208 /
            0.264 and 0.231 / 0.264 m (see docs/guides/timing.md), 4 BS 0.286 / 0.359 and 0.280 / 0.337 m; 3 BS,
            where the clock leaves no fix, 14.6 / 19.6 and 10.8 / 9.9 m). TDoA rows, differences of two cells,
            are Gaussians.
        quantization_noise_floor_m: lower bound on that remaining noise (the receiver's thermal/multipath
            jitter inside the cell) [m].
        ep_passes: expectation-propagation passes of ``smoothed_trajectory()`` over the ranges that declare
            ``quantization_m`` (0: the plain RTS). Each pass replaces every such range by a Gaussian "site"
            chosen so that the smoothed marginal of that range matches its posterior under the cell
            likelihood, given all other data, and smooths again on the filter's recorded linearization
            (about 0.05 s per pass for 145 s of flight). Offline only: the online estimate is not touched;
            nothing to do with ``smoother=False``.
        ep_damping: fraction of the new site taken per pass (natural parameters), in (0, 1].
        ep_window_s: causal EP for the ONLINE estimate (0: off; None, the default: 2 s, or 0 with
            ``smoother=False``). After a range epoch that fused a range by its cell is complete (at the next
            message of a later time), ``ep_window_passes`` EP passes run over the epochs of the last
            ``ep_window_s`` seconds, starting from the sites the filter's own updates implied (kept from one
            window to the next; ranges fused as Gaussians stay Gaussian), and the newest epoch takes the window's
            state and covariance. A range fused when the prior was wide gets its cell re-read under the later,
            sharper data, and that reaches the newest state through the IMU. Uses only past data. With the
            cells on real EuRoC (mmMAGIC, 5 BS, 5 seeds) 2 s lowers the online ATE from 0.219 / 0.174 / 0.168 to
            0.195 / 0.158 / 0.157 m (V1_01 / V1_03 / V2_02); longer windows gave no more. Compiled
            (``ep_smooth``): about 0.7 ms per epoch with 5 BS (``benchmarks/bench_estimators.py``). Needs
            ``smoother=True`` (it solves on the smoother's records).
        ep_window_passes: EP passes per window (0: only re-solve the filter's updates), an int >= 0.
        zupt: zero-velocity updates on the pad: at a range epoch where the IMU has been quiet for
            ``zupt_window_s`` (see ``RestDetector``: its spreads below ``zupt_accel_std_mps2`` and
            ``zupt_gyro_std_radps``, by default 12× the white-noise spread of ``sensor_accel_noise_density`` and
            ``sensor_gyro_noise_density`` at the stream's rate: rotors idle or off) and the estimated speed is below
            ``zupt_max_speed_mps``, the velocity is updated with 0 ± ``zupt_sigma_mps`` per axis before the ranges
            (the ESKF also skips it when its velocity is more than 3.4σ from 0: a χ² test at 99 %). Used by
            ``eskf`` and by ``graph`` with its ``epochs`` policy (a velocity prior on the node, speed test only);
            not by the paper's formulations. None (the default) is on: the rest test arms itself only on an IMU
            that shows rotor vibration (``RestDetector``), so a vibration-free synthetic IMU, which looks as quiet
            in smooth flight as on the pad, gets no update (forced on, the datasheet-noise Lissajous flight of the
            tests ends 5.9 m off), nor does the vibrating simulated IMU of the replay and the envs (never quiet);
            the replay and the envs also pass False for a vibration-free simulated IMU. On real EuRoC data it fires
            on the pad (5 seeds, mmMAGIC 5 BS, ESKF smoothed ATE: V1_01 0.090 → 0.083, V1_03 0.083 → 0.074,
            V2_02 0.070 → 0.065 m; online 0.201 → 0.195, 0.183 → 0.172, 0.164 → 0.154 m), as in VIO tools that
            enable zero-velocity updates for EuRoC.
        sensor_accel_noise_density, sensor_gyro_noise_density: the IMU's own white-noise densities [m/s²/√Hz,
            rad/s/√Hz] (datasheet or sensor.yaml; the replay passes the ones measured at rest when it finds rest),
            only for the rest test's floor; the filter's process noise is ``accel_noise_density`` /
            ``gyro_noise_density``. Defaults: the EuRoC ADIS16448's.
        cov_block_s: propagate the covariance in blocks of this length [s] (one Φ per block, from the block's
            first attitude and its mean ω̂ and â; flushed before every range update) instead of at every IMU
            sample (0). The nominal state is still integrated per sample. ``estimate().cov`` is then the
            covariance at the last block boundary or update (at most ``cov_block_s`` old). Since the per-sample
            propagation is compiled it is also the faster one (``benchmarks/bench_estimators.py``): blocks only
            approximate it.
        clock_oscillator, clock_drift0_sigma_ppb: the UE clock model of ``pseudorange`` ranges (the oscillator
            class of ``toa5g.radio.OSCILLATORS`` and the prior spread of its drift [ppb]); the clock's offset is
            initialized from the first epoch's pseudoranges.
        sync_sigma_ns, sync_wander_ns: the gNBs' synchronization errors of ``pseudorange`` and ``tdoa`` ranges: the
            prior σ of each gNB's constant error [ns] and its random walk [ns/√s]. With ``sync_sigma_ns`` > 0 each
            gNB gets a bias state (``ClockStates``), observable only as the vehicle moves through the geometry; 0:
            the gNBs are taken as synchronized. The replay and the envs pass the deployment's ``[clock]``
            (``ClockModel.bs_sync_sigma_ns`` and its wander) where the option is not set.
    """

    gyro_noise_density: float = 4.0e-3
    gyro_random_walk: float = 1.0e-4
    accel_noise_density: float = 8.0e-2
    accel_random_walk: float = 3.0e-3
    sigma_p0_m: float = 0.2
    sigma_v0_mps: float = 0.2
    sigma_theta0_rad: float = 0.05
    sigma_bg0_radps: float = 0.05
    sigma_ba0_mps2: float = 0.2
    gate_chi2: float | None = None
    nlos_gate_sigma: float | None = 5.0
    joseph: bool = True
    relinearize: bool = True
    smoother: bool = True
    quantization_aware: bool | None = None
    quantization_noise_floor_m: float = 0.005
    ep_passes: int = 6
    ep_damping: float = 0.5
    ep_window_s: float | None = None
    ep_window_passes: int = 2
    cov_block_s: float = 0.0
    zupt: bool | None = None
    zupt_window_s: float = 0.5
    zupt_accel_std_mps2: float | None = None
    zupt_gyro_std_radps: float | None = None
    sensor_accel_noise_density: float = SENSOR_NOISE_DENSITIES[0]
    sensor_gyro_noise_density: float = SENSOR_NOISE_DENSITIES[1]
    zupt_sigma_mps: float = 0.01
    zupt_max_speed_mps: float = 0.3
    clock_oscillator: str = "tcxo"
    clock_drift0_sigma_ppb: float = 100.0
    sync_sigma_ns: float = 0.0
    sync_wander_ns: float = 0.0
    robust_ranges: bool | None = None

    def __post_init__(self) -> None:
        check_fields(self, ESKF_OPTIONS)
        if self.ep_window_s is not None and self.ep_window_s > 0 and not self.smoother:
            raise OptionError("EskfConfig.ep_window_s > 0 needs smoother=True: the window is solved on the "
                              "smoother's records")

    @property
    def window_s(self) -> float:
        """The causal EP window in force [s]: ``ep_window_s``; by default 2 s with the smoother records, 0 without."""
        if self.ep_window_s is not None:
            return self.ep_window_s
        return 2.0 if self.smoother else 0.0


ESKF_OPTIONS: Mapping[str, Spec] = MappingProxyType({
    "gyro_noise_density": positive("rad/s/√Hz", 10.0), "gyro_random_walk": positive("rad/s²/√Hz", 1.0),
    "accel_noise_density": positive("m/s²/√Hz", 100.0), "accel_random_walk": positive("m/s³/√Hz", 10.0),
    "sigma_p0_m": positive("m", 1e4), "sigma_v0_mps": positive("m/s", 100.0), "sigma_theta0_rad": positive("rad", 10.0),
    "sigma_bg0_radps": positive("rad/s", 10.0), "sigma_ba0_mps2": positive("m/s²", 100.0),
    "gate_chi2": positive(high=1e6, optional=True), "nlos_gate_sigma": positive(high=1e3, optional=True),
    **{name: Spec(bool) for name in ("joseph", "relinearize", "smoother")},
    **{name: Spec(bool, optional=True) for name in ("quantization_aware", "zupt", "robust_ranges")},
    "quantization_noise_floor_m": positive("m", 10.0),
    "ep_passes": nonnegative(high=1000, kind=int), "ep_damping": Spec(float, 0.0, 1.0, low_open=True),
    "ep_window_s": Spec(float, 0.0, 60.0, unit="s", optional=True), "ep_window_passes": nonnegative(high=100, kind=int),
    "cov_block_s": nonnegative("s", 10.0),
    "zupt_window_s": positive("s", 60.0), "zupt_accel_std_mps2": positive("m/s²", 100.0, optional=True),
    "zupt_gyro_std_radps": positive("rad/s", 10.0, optional=True), "zupt_sigma_mps": positive("m/s", 10.0),
    "zupt_max_speed_mps": positive("m/s", 100.0),
    "sensor_accel_noise_density": positive("m/s²/√Hz", 10.0), "sensor_gyro_noise_density": positive("rad/s/√Hz", 1.0),
    "clock_oscillator": Spec(str, choices=tuple(OSCILLATORS)), "clock_drift0_sigma_ppb": positive("ppb", 1e6),
    "sync_sigma_ns": nonnegative("ns", 1e6), "sync_wander_ns": nonnegative("ns/√s", 1e6),
})
"""Every ``EskfConfig`` field's type and range: bounds far outside any IMU, and caps on the work (passes, windows)."""


class NlosScreen:
    """The one-sided NLOS test of ranges (``EskfConfig.nlos_gate_sigma``), shared by the ESKF and the graph.

    A range LONGER than predicted by more than ``gate_sigma`` innovation σ is a blocked direct path (NLOS only ever
    adds delay); one SHORTER than predicted is fused unless it is ``GROSS_FACTOR`` times further off (a detector's
    false early peak), so a filter that drifted while refusing gets its shorter ranges back as its covariance grows
    and cannot lock itself out. A refused link stays refused until its innovation has been within 1 σ for
    ``CLEAR_EPOCHS`` epochs in a row: blockage persists over metres, and a small NLOS excess that slips under the
    gate would otherwise move a weakly observed axis by metres.
    """

    CLEAR_EPOCHS = 3
    GROSS_FACTOR = 3.0

    def __init__(self, gate_sigma: float) -> None:
        self.gate_sigma = gate_sigma
        self._links: dict[int, int] = {}  # bs_id -> epochs in a row within 1 σ since it was refused

    def cannot_refuse(self, r: np.ndarray, sigma: np.ndarray) -> bool:
        """Whether ``against_shortest`` would refuse none of the rows of innovations ``r`` up to a common term and
        noise σ ``sigma``, for certain: no link is waiting to be cleared and no two rows differ by more than the
        gate times √2·σ_min, the least σ a difference can have (the cheap test that spares the covariance)."""
        return not self._links and float(np.ptp(r)) <= self.gate_sigma * math.sqrt(2.0) * float(np.min(sigma))

    def against_shortest(self, ids: list[int], r: np.ndarray, S: np.ndarray) -> tuple[list[bool], int]:
        """(refused per row, the shortest row) of one epoch's one-way rows from the links ``ids`` with innovations
        ``r`` (m,) of covariance ``S`` (m, m) that share an unknown common term (a clock): each row is tested
        (``refuses``) by its difference to the row that came shortest in its own σ, r_k − r_ref in the σ of that
        difference, which the common term leaves out (an NLOS delay only lengthens a row). The reference is the
        shortest among the links not waiting to be cleared, so it is kept (unless every link is waiting)."""
        normalized = r / np.sqrt(np.diag(S))
        clear = [k for k, i in enumerate(ids) if i not in self._links] or list(range(len(ids)))
        ref = min(clear, key=lambda k: normalized[k])  # the shortest of the links not refused before
        var = np.maximum(np.diag(S) + S[ref, ref] - 2.0 * S[:, ref], 1e-12)
        return [self.refuses(i, 0.0 if k == ref else float((r[k] - r[ref]) / math.sqrt(var[k])))
                for k, i in enumerate(ids)], ref

    def refuses(self, link: int, normalized: float) -> bool:
        """Whether to refuse link ``link``'s range whose innovation is ``normalized`` σ (measured − predicted)."""
        if link not in self._links and -self.GROSS_FACTOR * self.gate_sigma <= normalized <= self.gate_sigma:
            return False  # (the common case first: a link in good standing, a range within the gates)
        if normalized > self.gate_sigma:
            self._links[link] = 0
            return True
        if normalized < -self.GROSS_FACTOR * self.gate_sigma:
            return True
        if link not in self._links:
            return False
        if normalized < -self.gate_sigma:
            del self._links[link]  # far shorter than predicted: the estimate, not the link, is off
            return False
        clear = self._links[link] + 1 if abs(normalized) < 1.0 else 0
        if clear >= self.CLEAR_EPOCHS:
            del self._links[link]
            return False
        self._links[link] = clear
        return True


def screen_tdoa_group(group: list[RangeMeasurement], refusals) -> tuple[list[RangeMeasurement],
                                                                         list[RangeMeasurement]]:
    """(kept rows, refused rows) of one TDoA group (one reference) by the one-sided NLOS test: ``refusals(ids,
    p_WA, z, sigma)`` -> (refused, shortest) tests the group as one-way rows, its reference's row measured 0 and
    the others at their differences (``NlosScreen.against_shortest``). When the reference is refused, the rows kept
    are differenced again against the shortest row the test keeps (none: no row is kept)."""
    first = group[0]
    refused, short = refusals(
        [first.ref_id] + [z.bs_id for z in group], np.array([first.p_WA_ref] + [z.p_WA for z in group], float),
        np.array([0.0] + [z.range for z in group]), np.array([first.sigma_ref] + [z.sigma for z in group]))
    if not any(refused):
        return group, []
    out = [z for z, no in zip(group, refused[1:], strict=True) if no]
    if not refused[0]:
        return [z for z, no in zip(group, refused[1:], strict=True) if not no], out
    if refused[short]:  # every link waits to be cleared: no reference to difference against
        return [], out
    rows = [replace(first, bs_id=first.ref_id, p_WA=first.p_WA_ref, range=0.0, sigma=first.sigma_ref), *group]
    new = rows[short]
    return [replace(z, range=z.range - new.range, ref_id=new.bs_id, p_WA_ref=new.p_WA, sigma_ref=new.sigma)
            for k, (z, no) in enumerate(zip(rows, refused, strict=True)) if k not in (0, short) and not no], out


class Eskf:
    """Error-state Kalman filter fusing IMU samples and ToA ranges (the paper's ESKF)."""

    def __init__(self, initial: InitialState, config: EskfConfig | None = None) -> None:
        self.config = config = config or EskfConfig()
        self._t = float(initial.t)
        # the nominal state in one buffer (the compiled propagation writes it in place); the names are views
        self._x = np.concatenate([initial.q_WB, initial.b_g, initial.v_WB, initial.b_a, initial.p_WB])
        self._q, self._b_g, self._v, self._b_a, self._p = (self._x[i:j] for i, j in _NOMINAL)
        self._R = quat_to_rot_single(self._q)
        self._P = prior_covariance(config)
        self._geometry = np.zeros(20)  # the compiled range update's scratch: [d, uᵀP_pp u, u, P Hᵀ]
        self._qc = process_noise_diagonal(config)
        self._imu: tuple[np.ndarray, np.ndarray] | None = None
        self.n_rejected = 0
        self.refused: set[tuple[float, int]] = set()  # (t, bs_id) of each pseudorange/TDoA row refused (deferred)
        self._nlos = NlosScreen(self.config.nlos_gate_sigma) if self.config.nlos_gate_sigma is not None else None
        self.n_updates = 0
        self.nis: list[float] = []  # normalized innovation squared of each range (≈ 1 when consistent)
        # smoother records: per epoch (t, x⁻, P⁻, x⁺, P⁺, Φ from the previous epoch) and per IMU tick (t, x)
        self._phi_acc = np.eye(15)
        self._epochs: list[list] = []
        self._ticks_t: list[float] = []
        self._ticks_x: list[np.ndarray] = []
        self._ticks_epoch: list[int] = []
        self.keeps_ticks = True  # False in the batched vector env (``BatchedEskf``): no per-tick smoother records
        self._epoch_t, self._epoch_p = float("nan"), self._p.copy()  # linearization point of the epoch
        # per fused range (smoother): [p_WA, range, cell, blur, by its cell], its smoother epoch, and its EP site
        # (precision, precision·range), first the one its own filter update implied
        self._range_rows, self._range_epoch = _Rows((7,)), _Rows(())
        self._site_lam, self._site_nu = _Rows(()), _Rows(())
        # per final smoother epoch (one no update can change any more), as arrays for the EP solves: P⁻, P⁺, Φ,
        # d = x⁺ ⊖ x⁻, p⁻, v⁻, p⁺ (the newest epoch's row is written after them at each solve)
        self._final = _Tables(((15, 15), (15, 15), (15, 15), (15,), (3,), (3,), (3,)))
        self._window_due = False  # an epoch used cells and its window (``ep_window_s``) is not solved yet
        self._post_due = False  # the newest epoch's updated record (x⁺, P⁺) is not taken yet
        self._cells = self.config.quantization_aware is True  # this epoch fuses quantized ranges by their cells
        self._epoch_fused = 0  # ranges fused in this epoch (the cell rule reads the previous epoch's count)
        self.n_cell_updates = 0  # ranges fused by their cell likelihood (``quantization_aware``)
        self._refused_t = -math.inf  # when the NLOS test last refused a range
        self._noise: dict[int, float] = {}  # per link: the running excess variance of its ranges (robust_ranges)
        self._block: list | None = None  # covariance block being accumulated: [R at its start, Σω̂Δt, ΣâΔt, ΣΔt]
        self._rest = rest_detector(config)
        self.n_zupt = 0  # zero-velocity updates applied
        self._epoch_zupt = _Rows(())  # per smoother epoch: 1.0 if it began with a zero-velocity update, else 0.0
        self._differences: list[RangeMeasurement] = []  # this epoch's pseudorange/tdoa rows, fused together
        self._clock: list[tuple[float, float, float]] = []  # per pseudorange epoch: (t, UE offset [s], drift [s/s])
        # the UE clock of pseudoranges and the gNBs' sync biases (``ClockStates``); None until the first epoch that
        # needs them (pseudoranges; differences with ``sync_sigma_ns``)
        self._cs: ClockStates | None = None

    # -- protocol -----------------------------------------------------------------------------
    def process(self, message: Message) -> None:
        """Propagate with an IMU sample or update with a range; other messages are ignored."""
        if self._differences or self._post_due or self._window_due:
            self._settle(message.t)
        if isinstance(message, ImuSample):
            if message.t < self._t:
                check_time(self._t, message.t, "IMU sample")
            w, a = checked_imu(message)
            self._propagate_to(message.t)
            self._imu = (w, a)
            if self._rest is not None:
                self._rest.add(message.t, w, a)
            if self.config.smoother:
                self._ticks_t.append(self._t)
                self._ticks_x.append(self._x.copy())  # laid out as ``_x``: turned into records when smoothing
                self._ticks_epoch.append(len(self._epochs))
        elif isinstance(message, RangeMeasurement):
            if message.t < self._t - 1e-9:
                check_time(self._t, message.t, "range")
            if message.kind not in _ESKF_KINDS:
                check_kind("eskf", message, _ESKF_KINDS)
            if not usable_range(message) or (message.kind == "tdoa" and not _usable_reference(message)):
                self.n_rejected += 1  # a NaN/inf range or a non-positive sigma carries no information
                return
            if message.kind in ("pseudorange", "tdoa"):  # fused as one stacked update when the epoch is complete
                self._differences.append(message)
                return
            if message.t != self._t:
                self._propagate_to(message.t)
            if self._block is not None:
                self._flush_covariance()
            if self._epoch_t != self._t:  # the first range of a new epoch
                self._begin_epoch()
            cell = message.quantization_m
            blur = cell_blur_m(message, self.config.quantization_noise_floor_m) if cell > 0 else 0.0
            site = self._update_range(message, blur)
            self._epoch_fused += site is not None
            self._post_due = self.config.smoother  # the epoch's updated record is taken when it is complete
            if self.config.smoother and site is not None:  # a fused range (not gated)
                lam, nu, by_cell = site
                self._range_epoch.append(len(self._epochs) - 1)
                p_wa = message.p_WA
                self._range_rows.append((*(p_wa.tolist() if type(p_wa) is np.ndarray else map(float, p_wa)),
                                         message.range, cell, blur, by_cell))
                self._site_lam.append(lam)
                self._site_nu.append(nu)
                self._window_due = self._window_due or (by_cell and self.config.window_s > 0)

    def _settle(self, t: float) -> None:
        """Before a message at ``t``: fuse the pseudorange/TDoA rows of an earlier epoch, and close a complete epoch
        (its updated record, its EP window)."""
        if self._differences and t > self._differences[0].t:
            self._fuse_differences()
        if t > self._epoch_t and (self._post_due or self._window_due):  # the epoch is complete
            self._close_epoch()
            if self._window_due:
                self._window_due = False
                self._solve_window()

    @property
    def settled(self) -> bool:
        """Whether ``_settle`` has nothing to do for the next IMU sample (the batched ESKF skips it then)."""
        return not (self._differences or self._post_due or self._window_due)

    def _begin_epoch(self) -> None:
        """The first range of a new epoch: its linearization point, the cell rule, the smoother's predicted
        record, and a zero-velocity update when one is due."""
        self._epoch_t, self._epoch_p = self._t, self._p.copy()
        if self.config.quantization_aware is None:
            self._cells = self._epoch_fused >= CELL_MIN_RANGES
        self._epoch_fused = 0
        if self.config.smoother:  # the predicted state, before any update of the epoch
            self._epochs.append([self._t, self._nominal(), self._P.copy(), None, None, self._phi_acc])
        if self._cs is not None:  # the clock block and its cross-covariance to now: Φ since the last epoch
            self._cs.predict(self._phi_acc, self._t)
        if self.config.smoother or self._cs is not None:
            self._phi_acc = _EYE15.copy()
        zupt = zupt_applies(self._rest, self._v, self.config) and self._update_zero_velocity()
        if self.config.smoother:
            self._epoch_zupt.append(float(zupt))

    def _fuse_differences(self) -> None:
        """Fuse the epoch's pseudoranges or TDoA rows (``_differences``) in one stacked update per group.

        Pseudoranges update the error state and the UE clock [c·b, c·ḃ] together (``_update_pseudoranges``; the
        clock follows the two-state oscillator model of ``clock_oscillator`` between epochs, its cross-covariance
        with the error state carried by the epochs' Φ); the first epoch starts the clock (``_start_clock``). TDoA
        rows are fused per reference BS with their shared-reference covariance diag(σ_i²) + σ_ref²·11ᵀ. Both go
        through the NLOS test first, each row against the epoch's shortest (``_nlos_refusals``); quantized
        pseudoranges are then fused by their cells (``_update_pseudorange_cell``), TDoA rows as Gaussians. The χ²
        gate, when set, refuses a whole stacked group whose NIS per row exceeds it. The smoother's RTS pass runs
        on the error state alone (the clock's cross-covariance is not smoothed).
        """
        rows, self._differences = self._differences, []
        self._propagate_to(rows[0].t)
        self._flush_covariance()
        if self._epoch_t != self._t:
            self._begin_epoch()
        fused = 0
        pseudo = [z for z in rows if z.kind == "pseudorange"]
        if pseudo and self._cs is not None and not self._cs.ue:
            raise UnsupportedMeasurement(f"eskf: pseudoranges at t={pseudo[0].t:.6f} s after range differences with "
                                         "sync_sigma_ns > 0 (a clock block without the UE clock); give one run one "
                                         "unsynchronized kind")
        if pseudo and self._cs is None:
            self._start_clock(pseudo)
        elif pseudo:
            fused += self._update_pseudoranges(pseudo)
        if pseudo:
            self._clock.append((self._t, self._cs.x[0] / SPEED_OF_LIGHT, self._cs.x[1] / SPEED_OF_LIGHT))
        tdoa = [z for z in rows if z.kind == "tdoa"]
        if tdoa and self._cs is None and self.config.sync_sigma_ns > 0:
            self._cs = ClockStates(None, *sync_spread(self.config))
            self._cs.t = self._t
        for ref_id in dict.fromkeys(z.ref_id for z in tdoa):
            group = [z for z in tdoa if z.ref_id == ref_id]
            if self._nlos is not None:
                group = self._screened_differences(group)
            if group:
                fused += self._update_differences(group, np.asarray(group[0].p_WA_ref, float),
                                                  np.array([z.range for z in group]), group[0].sigma_ref)
        self._epoch_fused = fused
        self._post_due = self.config.smoother

    def _start_clock(self, rows: list[RangeMeasurement]) -> None:
        """The UE clock from the first pseudorange epoch (``ClockStates.start``); those ranges are spent on it (not
        fused again), the drift starts from its prior."""
        self._cs = ClockStates(ClockModel(oscillator=self.config.clock_oscillator), *sync_spread(self.config))
        self._cs.start(self._P, self._p, np.array([z.p_WA for z in rows], float), np.array([z.range for z in rows]),
                       np.array([z.sigma for z in rows]), [z.bs_id for z in rows],
                       self.config.clock_drift0_sigma_ppb * 1e-9 * SPEED_OF_LIGHT)
        self._cs.t = self._t

    def _nlos_refusals(self, ids: list[int], p_WA: np.ndarray, z: np.ndarray, sigma: np.ndarray, t: float,
                       geometry: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[list[bool], int]:
        """(refused per row, the shortest row) of one epoch's one-way rows from the gNBs ``ids`` at ``p_WA``
        measuring ``z`` (pseudoranges; a TDoA group as its reference's row at 0 and the others at their
        differences): the one-sided NLOS test (``NlosScreen``) of each row against the row that came shortest in
        its innovation σ. An NLOS delay only lengthens a row, and the difference cancels the clock, whose estimate
        all of the rows' own innovations share (and an NLOS epoch would pull). ``geometry``: ``range_rows`` of the
        rows at the current position, when the caller has them."""
        if geometry is None:
            with np.errstate(divide="ignore", invalid="ignore"):
                geometry = range_rows(self._p, p_WA)
        d, J = geometry
        if not all_finite(J):
            return [False] * len(ids), 0
        if (self._cs is None or not self._cs.bias) and self._nlos.cannot_refuse(z - d, sigma):  # (a common clock)
            return [False] * len(ids), 0
        if self._cs is None:
            idx, H, h, P = np.arange(12, 15), J, d, self._P
        else:
            cols, H, h_block = self._cs.rows(ids, None, J)
            idx, h, P = cols.astype(int), d + h_block, self._cs.joint(self._P)
        refused, ref = self._nlos.against_shortest(ids, z - h, H @ P[np.ix_(idx, idx)] @ H.T + np.diag(sigma ** 2))
        if any(refused):
            self.n_rejected += sum(refused)
            self._refused_t = t
        return refused, ref

    def _screened_differences(self, group: list[RangeMeasurement]) -> list[RangeMeasurement]:
        """A TDoA group less the rows the NLOS test refuses (``screen_tdoa_group`` with ``_nlos_refusals``)."""
        kept, refused = screen_tdoa_group(group, lambda *rows: self._nlos_refusals(*rows, group[0].t))
        self.refused.update((z.t, z.bs_id) for z in refused)
        return kept

    def _update_pseudoranges(self, rows: list[RangeMeasurement]) -> int:
        """One stacked update of the error state and the clock block with the epoch's pseudoranges:
        h = ‖p − p_WA,k‖ + c·b (+ β_k), H = [0, …, u_kᵀ | 1, 0 (, e_k)], R = diag(σ_k²), on the joint covariance,
        after the NLOS test (``_nlos_refusals``). Returns the rows fused."""
        p_WA, z, sigma = (np.array([z.p_WA for z in rows], float), np.array([z.range for z in rows]),
                          np.array([z.sigma for z in rows]))
        with np.errstate(divide="ignore", invalid="ignore"):
            d, J = range_rows(self._p, p_WA)
        if self._nlos is not None and len(rows) > 1:
            refused, _ = self._nlos_refusals([z.bs_id for z in rows], p_WA, z, sigma, rows[0].t, (d, J))
            if any(refused):
                self.refused.update((z.t, z.bs_id) for z, no in zip(rows, refused, strict=True) if no)
                keep = ~np.array(refused)
                rows, d, J, z, sigma = [r for r, k in zip(rows, keep, strict=True) if k], d[keep], J[keep], z[keep], \
                    sigma[keep]
                if not rows:
                    return 0
        if self._cells and all(z.quantization_m > 0 for z in rows) and rows[0].t - self._refused_t > CELL_QUIET_S:
            return sum(self._update_pseudorange_cell(z) for z in rows)
        if not all_finite(J):
            return 0  # the UE on an antenna: no direction
        return self._update_joint(rows, J, np.diag(sigma ** 2), z, d)

    def _update_pseudorange_cell(self, z: RangeMeasurement) -> int:
        """One pseudorange by its cell (the radio sampled on the UE's clock, so d + c·b (+ β) lies in it): the
        prior N(μ, s) of h = ‖p − p_WA‖ + c·b (+ β) on the joint state, the cell posterior's moments (mean, var)
        (``cell_posterior``), fused as the scalar Gaussian update that gives them (noise s·var/(s − var)).
        Sequential and relinearized, as the ToA ranges' cells. Returns 1 when fused."""
        cs = self._cs
        with np.errstate(divide="ignore", invalid="ignore"):
            d, J = range_rows(self._p, np.asarray(z.p_WA, float)[None, :])
        if not all_finite(J):
            return 0
        cols, H, h_block = cs.rows([z.bs_id], None, J)
        joint = cs.joint(self._P)
        idx = cols.astype(int)
        mu, s = float(d[0] + h_block[0]), float(H[0] @ joint[np.ix_(idx, idx)] @ H[0])
        if not (math.isfinite(mu) and math.isfinite(s) and s >= 0):
            raise FloatingPointError(f"ESKF diverged before the pseudorange at t={z.t:.6f} s (prior variance {s!r}); "
                                     "check the IMU data and the noise settings")
        nis = (z.range - mu) ** 2 / (s + z.sigma ** 2)
        self.nis.append(nis)
        if self.config.gate_chi2 is not None and nis > self.config.gate_chi2:
            self.n_rejected += 1
            self.refused.add((z.t, z.bs_id))
            return 0
        blur = cell_blur_m(z, self.config.quantization_noise_floor_m)
        moments = cell_posterior(mu, s, z.range, z.quantization_m, blur)
        if moments is None or moments[1] >= s:  # the cell is implausible under the prior: the plain Gaussian row
            y, noise = z.range, z.sigma ** 2
        else:
            mean, var = moments
            noise = s * var / (s - var)
            y = mu + (mean - mu) * (s + noise) / s
            self.n_cell_updates += 1
        dx = np.zeros(len(joint))
        if not math.isfinite(stacked_update(joint, dx, H, cols, np.array([[noise]]), np.array([y - mu]), -1.0)):
            raise FloatingPointError(f"ESKF diverged at the pseudorange at t={z.t:.6f} s (innovation variance not "
                                     "positive); check the IMU data and the noise settings")
        self.n_updates += 1
        self._take_joint(dx, joint)
        return 1

    def _take_joint(self, dx: np.ndarray, joint: np.ndarray) -> None:
        """Keep an update of the joint [error state, clock block] state: its covariance and ``dx`` injected."""
        self._P = self._cs.take(joint)
        self._cs.x = self._cs.x + dx[15:]
        self._inject(dx[:15])

    def _update_joint(self, rows: list[RangeMeasurement], J: np.ndarray, R: np.ndarray, z: np.ndarray,
                      h: np.ndarray) -> int:
        """One stacked update of the error state and the clock block (``ClockStates.rows``): measured ``z``, ``h``
        predicted by the position alone. Returns the rows fused."""
        cs = self._cs
        refs = [z.ref_id for z in rows] if rows[0].kind == "tdoa" else None
        cols, H, h_block = cs.rows([z.bs_id for z in rows], refs, J)
        update = self._stacked_update(cs.joint(self._P), cols, H, R, z - (h + h_block), rows[0].t)
        if update is None:
            return 0
        self._take_joint(*update)
        return len(rows)

    def _update_differences(self, rows: list[RangeMeasurement], p_ref: np.ndarray, z: np.ndarray,
                            sigma_ref: float) -> int:
        """One stacked update with the range differences ``z`` (m,) of ``rows`` to the reference antenna
        ``p_ref``: h = ‖p − p_WA,k‖ − ‖p − p_ref‖ (+ β_k − β_ref), H = [0, …, (u_k − u_ref)ᵀ (| e_k − e_ref)],
        R = diag(σ_k²) + σ_ref²·11ᵀ. Returns the rows fused (0 when refused or degenerate)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            h, J = range_rows(self._p, np.array([r.p_WA for r in rows], float), p_ref)
        if not all_finite(J):
            return 0  # the UE on an antenna: no direction
        R = np.diag([r.sigma ** 2 for r in rows]) + sigma_ref ** 2
        if self._cs is not None:
            return self._update_joint(rows, J, R, z, h)
        update = self._stacked_update(self._P, POSITION_COLUMNS, J, R, z - h, rows[0].t)
        if update is None:
            return 0
        dx, self._P = update
        self._inject(dx)
        return len(rows)

    def _stacked_update(self, P: np.ndarray, cols: np.ndarray, H: np.ndarray, R: np.ndarray, r: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(δx, P⁺) of one vector update whose H is nonzero only in the columns ``cols`` (H: those columns),
        Joseph form, P updated in place; None when the χ² gate (``gate_chi2``, on the NIS per row) refuses it.
        Counts and NIS. Compiled (``stacked_update``; ``stacked_update_reference`` is its NumPy reference)."""
        m, dx = len(r), np.zeros(len(P))
        gate = -1.0 if self.config.gate_chi2 is None else float(self.config.gate_chi2)
        nis = stacked_update(P, dx, H, cols, R, r, gate)
        if not (math.isfinite(nis) and math.isfinite(sum(self._p.tolist()))):
            raise FloatingPointError(f"ESKF diverged before the stacked update at t={t:.6f} s (NIS {nis!r}); check "
                                     "the IMU data and the noise settings")
        self.nis.append(nis / m)
        if gate >= 0 and nis / m > gate:
            self.n_rejected += m
            return None
        self.n_updates += m
        return dx, P

    def clock_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (n,), UE clock offset [s] (n,), drift [s/s] (n,)) after each pseudorange epoch's update (online)."""
        arr = np.array(self._clock, float).reshape(-1, 3)
        return arr[:, 0], arr[:, 1], arr[:, 2]

    def _close_epoch(self) -> None:
        """Record the newest epoch's updated state and covariance (after its last range)."""
        if self._post_due:
            self._epochs[-1][3:5] = [self._nominal(), self._P.copy()]
            self._post_due = False

    def estimate(self) -> StateEstimate:
        """The current state and its error covariance (copies)."""
        x = self._x.copy()  # one copy; the fields are views into it
        return StateEstimate(self._t, x[13:16], x[0:4], x[7:10], x[4:7], x[10:13], self._P.copy())

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, p_WB, q_WB) at every IMU tick after the RTS backward pass over the range epochs.

        With ``ep_passes`` and quantized ranges, the RTS of the expectation-propagation result instead.
        """
        if not self.config.smoother:
            raise RuntimeError("this ESKF was built with smoother=False: nothing recorded to smooth")
        if not self.keeps_ticks:
            raise RuntimeError("this ESKF ran in the batched vector env, which keeps no per-IMU-tick records: "
                               "nothing to smooth (the online estimate is complete); run it alone to smooth")
        if not self._ticks_t:
            raise RuntimeError("no IMU samples processed yet: nothing to smooth")
        if self._differences:
            self._fuse_differences()
        self._close_epoch()
        n = len(self._epochs)
        if self.config.ep_passes and bool((self._range_rows.rows[:, 4] > 0).any()):
            to_post, to_pred = self._expectation_propagation()
        else:
            to_post, to_pred = self._rts()
        t = np.array(self._ticks_t)
        x = np.array(self._ticks_x)  # (N, 16): [q, b_g, v, b_a, p]
        k = np.array(self._ticks_epoch)
        corr = np.zeros((len(t), 15))
        if n:  # before the first range epoch: its predicted correction; after the last: none (the filter's own)
            corr[k == 0] = to_pred[0]
            inner = (k > 0) & (k < n)  # between epoch k-1 (after its update) and epoch k (before its update)
            t_epoch = np.array([e[0] for e in self._epochs])
            post, pred = np.array(to_post), np.array(to_pred)
            ki = k[inner]
            alpha = ((t[inner] - t_epoch[ki - 1]) / (t_epoch[ki] - t_epoch[ki - 1]))[:, None]
            corr[inner] = (1.0 - alpha) * post[ki - 1] + alpha * pred[ki]
        q = quat_mul(x[:, 0:4], quat_exp(corr[:, TH]))  # x ⊕ corr, as ``_boxplus`` on each tick
        return t, x[:, 13:16] + corr[:, P], q / np.linalg.norm(q, axis=1, keepdims=True)

    def _rts(self) -> tuple[list, list]:
        """Per epoch: x_s ⊖ x⁺ and x_s ⊖ x⁻ of the RTS-smoothed nominal state."""
        n = len(self._epochs)
        to_post = [np.zeros(15)] * n
        to_pred = [np.zeros(15)] * n
        if n:
            to_pred[-1] = _boxminus(self._epochs[-1][3], self._epochs[-1][1])
        for k in range(n - 2, -1, -1):
            _, _, _, x_post, p_post, _ = self._epochs[k]
            _, _, p_pred1, _, _, phi1 = self._epochs[k + 1]
            gain = np.linalg.solve(p_pred1, phi1 @ p_post).T  # C = P⁺ Φᵀ (P⁻)⁻¹ (P⁻ symmetric)
            to_post[k] = gain @ to_pred[k + 1]
            to_pred[k] = _boxminus(_boxplus(x_post, to_post[k]), self._epochs[k][1])
        return to_post, to_pred

    def _expectation_propagation(self) -> tuple[list, list]:
        """EP over the quantized ranges (``EskfConfig.ep_passes``) of the whole run; returns
        (x_s ⊖ x⁺, x_s ⊖ x⁻) per epoch, as ``_rts``. The sites start from those of the filter's updates."""
        smooth, _, update = self._ep_solve(0, self.config.ep_passes, keep_sites=False)
        return [s - d for s, d in zip(smooth, update, strict=True)], smooth

    def _solve_window(self) -> None:
        """The causal window of ``EskfConfig.ep_window_s``: EP over the epochs of the last ``ep_window_s``
        (their sites kept from window to window), then the newest epoch takes the window's state and
        covariance, so the online estimate is the filtered marginal of the refined window."""
        k0 = len(self._epochs) - 1
        t_from = self._epochs[-1][0] - self.config.window_s
        while k0 > 0 and self._epochs[k0 - 1][0] >= t_from:
            k0 -= 1
        smooth, cov, _ = self._ep_solve(k0, self.config.ep_window_passes, keep_sites=True, newest_only=True,
                                        fused_cells_only=True)
        x = _boxplus(self._epochs[-1][1], smooth[-1])
        self._b_g[:], self._v[:], self._b_a[:], self._p[:], self._q[:] = x[BG], x[V], x[BA], x[P], x[15:19]
        self._R[:] = quat_to_rot_single(self._q)
        self._P = 0.5 * (cov + cov.T)
        self._epochs[-1][3:5] = [self._nominal(), self._P.copy()]

    def _ep_solve(self, k0: int, passes: int, keep_sites: bool, newest_only: bool = False,
                  fused_cells_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """EP over the quantized ranges of epochs k0… on the filter's own linearization, from the predicted
        state and covariance of epoch k0 (the recorded filter: nothing after it is used before it).

        The recorded epochs give the error-state model between them: δ⁻ₖ = Φₖ(δ⁺ₖ₋₁ − dₖ₋₁) + wₖ, with δ
        relative to the filter's predicted state x⁻ₖ, dₖ = x⁺ₖ ⊖ x⁻ₖ its own update and Qₖ = P⁻ₖ − ΦₖP⁺ₖ₋₁Φₖᵀ.
        Each pass runs a linear Kalman filter (ranges relinearized at the last pass's smoothed positions)
        and the RTS on it with the current sites, then moves the sites (stored with ``keep_sites``); the IMU is not
        integrated again. Returns per epoch from k0: the smoothed δ (n, 15), the newest epoch's covariance and
        dₖ (n, 15). ``newest_only`` skips the last pass's RTS: then only the newest δ is the smoothed one.
        ``fused_cells_only``: only the ranges the filter fused by their cells get cell sites (the online window).
        Compiled (``ep_smooth``; ``ep_smooth_reference`` is its NumPy reference).
        """
        final, newest, tables = len(self._epochs) - 1, self._epochs[-1], self._final
        while tables.n < final:  # the records of the epochs no update can change any more
            e = self._epochs[tables.n]
            tables.put(tables.n, _epoch_arrays(e, _boxminus(e[3], e[1])))
            tables.n += 1
        d_newest = _ZEROS15 if newest_only else _boxminus(newest[3], newest[1])  # no later epoch uses it
        tables.put(final, _epoch_arrays(newest, d_newest))
        P_pred, P_post, phi, d, p_pred, v_pred, p_post = tables.view(k0, final + 1)
        b0 = int(np.searchsorted(self._range_epoch.rows, k0))
        rows = self._range_rows.rows[b0:]  # [p_WA, range, cell, blur, by cell] per range
        cell = rows[:, 4] * rows[:, 6] if fused_cells_only else rows[:, 4]  # a range fused as a Gaussian stays one
        lam, nu = self._site_lam.rows[b0:], self._site_nu.rows[b0:]  # the sites move in place (keep_sites)
        if not keep_sites:
            lam, nu = lam.copy(), nu.copy()
        records = (P_pred, P_post, phi, d, p_pred, v_pred, p_post, rows[:, 0:3], self._range_epoch.rows[b0:] - k0,
                   self._epoch_zupt.rows[k0:], rows[:, 3], cell, rows[:, 5])
        smooth, cov = ep_smooth(records, lam, nu, self.config.zupt_sigma_mps ** 2, passes, self.config.ep_damping,
                                newest_only)
        return smooth, cov, d.copy()

    # -- internals ----------------------------------------------------------------------------
    def _nominal(self) -> np.ndarray:
        """(19,) [δθ placeholder (3), b_g, v, b_a, p, q] laid out like the error state plus q."""
        return _record(self._x)

    def _propagate_to(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0.0 or self._imu is None:
            self._t = max(self._t, t)
            return
        w_m, a_m = self._imu
        if self.config.cov_block_s > 0:
            if self._block is None:
                self._block = [self._R.copy(), np.zeros(3), np.zeros(3), 0.0]
            block = self._block
            block[1], block[2], block[3] = block[1] + (w_m - self._b_g) * dt, block[2] + (a_m - self._b_a) * dt, \
                block[3] + dt
            if block[3] >= self.config.cov_block_s - 1e-12:
                self._flush_covariance()
            cov = phi = None
        else:
            cov, phi = self._P, self._phi_acc if self.config.smoother or self._cs is not None else None
        # Φ and P ← ΦPΦᵀ + Q_d (unless blocked), then the nominal state, exact for constant ω and a over the
        # interval in the body frame: compiled (``estimators/_kernels.c``; ``transition`` is its NumPy reference).
        eskf_propagate(self._x, self._R, cov, phi, w_m, a_m, dt, self._qc, _G_Z)
        self._t = t

    def _propagate_covariance(self, R: np.ndarray, w: np.ndarray, a: np.ndarray, dt: float) -> None:
        """P ← ΦPΦᵀ + Q_d (and Φ_acc ← ΦΦ_acc for the smoother) for one covariance block (compiled)."""
        eskf_propagate_covariance(self._P, self._phi_acc if self.config.smoother or self._cs is not None else None, R,
                                  w, a, dt, self._qc)

    def _flush_covariance(self) -> None:
        """Apply the covariance block accumulated so far (``cov_block_s``), if any."""
        block, self._block = self._block, None
        if block is not None and block[3] > 0:
            self._propagate_covariance(block[0], block[1] / block[3], block[2] / block[3], block[3])

    def _update_range(self, z: RangeMeasurement, blur: float) -> tuple[float, float, bool] | None:
        """Fuse one range (``blur``: the noise within its cell, ``cell_blur_m``; 0 for a range without cells);
        returns the EP site its update amounts to, (precision, precision·range) in range space, and whether it was
        fused by its cell; None when it was not fused (gated, or the UE on the antenna).

        Compiled in two calls (``estimators/_kernels.c``): the linearization h(x⁻) + H(x − x⁻) with P Hᵀ, then the
        gain, the covariance update (Joseph form, plain, or to the cell posterior's moments: ``eskf_range_cell``,
        ``cell_posterior`` in C) and x ⊕ K·r.
        """
        geo, p_lin = self._geometry, self._p if self.config.relinearize else self._epoch_p
        try:
            d, prior_var = eskf_range_geometry(self._x, self._P, p_lin, z.p_WA, geo)
        except TypeError:  # an antenna position that is not a float64 array (a tuple, say)
            d, prior_var = eskf_range_geometry(self._x, self._P, p_lin, np.ascontiguousarray(z.p_WA, float), geo)
        var = z.sigma ** 2
        S = prior_var + var
        if d != d:  # the UE on the antenna (no direction, no information), or a non-finite position: a diverged
            return None  # filter, whose estimate its caller sees (the envs end the episode)
        if not (S > 0 and S < math.inf):  # (NaN fails both)
            raise FloatingPointError(f"ESKF diverged before the range at t={z.t:.6f} s (innovation variance {S!r}, "
                                     f"position {self._p}); check the IMU data and the noise settings")
        robust = z.quantization_m == 0 and self._robust(z)
        if robust and (noise := self._noise.get(z.bs_id)) is not None and noise > RANGE_NOISE_EXCESS * var:
            var = noise  # the link's ranges scatter far beyond their σ
            S = prior_var + var
        r = z.range - d
        self.nis.append(r * r / S)
        if self.config.gate_chi2 is not None and r * r / S > self.config.gate_chi2:
            self.n_rejected += 1
            return None
        if self._nlos is not None and self._nlos.refuses(z.bs_id, r / math.sqrt(S)):
            self.n_rejected += 1
            self._refused_t = z.t
            return None
        if robust:  # after its own use: causal, per link
            last = self._noise.get(z.bs_id, z.sigma ** 2)
            excess = min(max(r * r - prior_var, 0.0), RANGE_NOISE_CAP * max(last, z.sigma ** 2))
            self._noise[z.bs_id] = last + RANGE_NOISE_RATE * (excess - last)
            if r * r > RANGE_HUBER_K * RANGE_HUBER_K * S:  # Huber: beyond k σ the pull grows no more
                S *= abs(r) / (RANGE_HUBER_K * math.sqrt(S))
                var = S - prior_var
        self.n_updates += 1
        if self._cells and z.quantization_m > 0 and z.t - self._refused_t > CELL_QUIET_S:
            # x | r Gaussian: the range's marginal becomes its posterior given the cell (None: implausible cell)
            site = eskf_range_cell(self._x, self._R, self._P, geo, z.range, z.quantization_m, blur, MIN_CELL_MASS)
            if site is not None:
                self.n_cell_updates += 1
                return (*site, True)
        eskf_range_fuse(self._x, self._R, self._P, geo, S, r, var, 0 if self.config.joseph else 1)
        return 1.0 / var, z.range / var, False

    def _robust(self, z: RangeMeasurement) -> bool:
        """Whether ``robust_ranges`` applies to ``z``, a range without cells (quantized ranges: never): by default
        (None) when its σ is a detector's resolution floor (``ToaDiagnostics.sigma_floor``)."""
        if (robust := self.config.robust_ranges) is not None:
            return robust
        return z.diagnostics is not None and z.diagnostics.sigma_floor

    def _update_zero_velocity(self) -> bool:
        """Update with v = 0 ± ``zupt_sigma_mps`` per axis (Joseph form), unless the filter's own velocity
        rules rest out (χ² of v̂ above its 99 % point: moving, with a quiet IMU). Returns whether it updated."""
        var = self.config.zupt_sigma_mps ** 2
        S = self._P[V, V] + var * np.eye(3)
        if float(self._v @ np.linalg.solve(S, self._v)) > _CHI2_3DOF_99:
            return False
        K = np.linalg.solve(S, self._P[V, :]).T  # P Hᵀ S⁻¹ with H = [0 0 I 0 0]
        if (cs := self._cs) is not None:  # the clock block moves with the velocity it is correlated with
            P_cv = cs.P_xc[V, :].T
            K_c = np.linalg.solve(S, P_cv.T).T
            cs.x = cs.x + K_c @ -self._v
            cs.P_cc = cs.P_cc - K_c @ P_cv.T
            cs.P_xc = cs.P_xc - K @ P_cv.T
        A = self._P - K @ self._P[V, :]  # (I − KH)P
        self._P = A - A[:, V] @ K.T + var * (K @ K.T)
        self._P = 0.5 * (self._P + self._P.T)
        self.n_zupt += 1
        self._inject(K @ -self._v)
        return True

    def _inject(self, dx: np.ndarray) -> None:
        """x ← x ⊕ δx (compiled; ``_boxplus`` is the same on records)."""
        eskf_inject(self._x, self._R, np.ascontiguousarray(dx, float))


class _Rows:
    """Values of one shape appended one by one, read as a growing array: ``rows`` is a view of those so far (the
    appends since the last read are converted then, together)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self._a = np.empty((16, *shape))
        self._n = 0
        self._pending: list = []
        self.append = self._pending.append  # (a bound list method: the appends cost what a list's do)

    def __len__(self) -> int:
        return self._n + len(self._pending)

    def _room(self, n: int) -> None:
        if n > len(self._a):
            grown = np.empty((2 * n, *self._a.shape[1:]))
            grown[: self._n] = self._a[: self._n]
            self._a = grown

    def _flush(self) -> None:
        """Move the pending appends into the array (its callers call it only with some pending)."""
        k = len(self._pending)
        self._room(self._n + k)
        self._a[self._n : self._n + k] = self._pending
        self._n += k
        self._pending.clear()

    @property
    def rows(self) -> np.ndarray:
        if self._pending:
            self._flush()
        return self._a[: self._n]


class _Tables:
    """Arrays of the given row shapes that grow together (``Eskf._final``): ``put(k, values)`` writes row k of
    each, ``n`` counts the rows that are final, ``view(k0, k1)`` gives rows k0…k1−1 of each."""

    def __init__(self, shapes: tuple[tuple[int, ...], ...]) -> None:
        self._a = [np.empty((16, *shape)) for shape in shapes]
        self.n = 0

    def put(self, k: int, values: tuple) -> None:
        if k >= len(self._a[0]):
            self._a = [np.concatenate([a, np.empty((k + 1, *a.shape[1:]))]) for a in self._a]
        for a, value in zip(self._a, values, strict=True):
            a[k] = value

    def view(self, k0: int, k1: int) -> list[np.ndarray]:
        return [a[k0:k1] for a in self._a]


def _epoch_arrays(epoch: list, d: np.ndarray) -> tuple:
    """An epoch record's arrays for the EP solves (``Eskf._final``): P⁻, P⁺, Φ, d, p⁻, v⁻, p⁺."""
    return epoch[2], epoch[4], epoch[5], d, epoch[1][12:15], epoch[1][V], epoch[3][12:15]


def ep_smooth(records: tuple, lam: np.ndarray, nu: np.ndarray, zupt_var: float, passes: int, damping: float,
              newest_only: bool, kernel: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """EP over recorded epochs (``Eskf._ep_solve``): (smoothed δ (n, 15), newest covariance (15, 15)); the sites
    ``lam``/``nu`` are moved in place. ``records``: P⁻ (n, 15, 15), P⁺, Φ, d (n, 15), p⁻ (n, 3), v⁻, the positions
    to linearize at, p_WA (m, 3), each range's epoch index, each epoch's zero-velocity flag, range, cell, blur
    (m,). ``kernel=False``: the NumPy reference (``ep_smooth_reference``)."""
    if not kernel:
        return ep_smooth_reference(records, lam, nu, zupt_var, passes, damping, newest_only)
    n, m = len(records[3]), len(records[10])
    smooth, cov = np.empty((n, 15)), np.empty((15, 15))
    arrays = [np.ascontiguousarray(a, float) for a in records]
    arrays[6] = arrays[6].copy()  # the linearization points are overwritten
    ep_smooth_kernel(n, m, *arrays, lam, nu, smooth, cov, zupt_var, passes, damping, MIN_CELL_MASS, newest_only)
    return smooth, cov


def ep_smooth_reference(records: tuple, lam: np.ndarray, nu: np.ndarray, zupt_var: float, passes: int,
                        damping: float, newest_only: bool) -> tuple[np.ndarray, np.ndarray]:
    """``ep_smooth`` in NumPy (the compiled kernel's reference; a test holds the two equal)."""
    p_prior, p_post, phi, d, p_pred, v_pred, p_lin, p_wa, of_range, zupt, z, cell, blur = records
    n = len(d)
    of_range = np.asarray(of_range, int)
    bounds = np.searchsorted(of_range, np.arange(n + 1))  # the ranges of epoch k: bounds[k]:bounds[k + 1]
    sites = QuantizedSites.from_arrays(z, cell, blur, lam, nu, damping)
    q = [None] + [p_prior[k] - phi[k] @ p_post[k - 1] @ phi[k].T for k in range(1, n)]
    for it in range(passes + 1):
        z_site, s_site = sites.measurements()
        prior, prior_cov, post, post_cov = [], [], [], []
        for k in range(n):
            if k == 0:
                dm, pm = np.zeros(15), p_prior[0]
            else:
                dm = phi[k] @ (post[-1] - d[k - 1])
                pm = phi[k] @ post_cov[-1] @ phi[k].T + q[k]
            sel = slice(bounds[k], bounds[k + 1])
            diff = p_lin[k] - p_wa[sel]
            dist = np.linalg.norm(diff, axis=1)
            u = diff / dist[:, None]
            H = np.zeros((len(dist), 15))
            H[:, P] = u
            innovation = z_site[sel] - dist - u @ (p_pred[k] + dm[P] - p_lin[k])
            r_var = s_site[sel] ** 2
            if zupt[k]:  # the zero-velocity rows: 0 − (v⁻ + δv)
                H = np.vstack([H, np.eye(15)[V]])
                innovation = np.r_[innovation, -(v_pred[k] + dm[V])]
                r_var = np.r_[r_var, np.full(3, zupt_var)]
            if len(r_var):
                r_cov = np.diag(r_var)
                gain = np.linalg.solve(H @ pm @ H.T + r_cov, H @ pm).T
                a = np.eye(15) - gain @ H
                dp, pp = dm + gain @ innovation, a @ pm @ a.T + gain @ r_cov @ gain.T
            else:  # every range of the epoch was gated
                dp, pp = dm, pm
            prior.append(dm), prior_cov.append(pm), post.append(dp), post_cov.append(pp)
        if newest_only and it == passes:
            return np.array(post), post_cov[-1]
        smooth, smooth_cov = [None] * n, [None] * n
        smooth[-1], smooth_cov[-1] = post[-1], post_cov[-1]
        for k in range(n - 2, -1, -1):
            c = np.linalg.solve(prior_cov[k + 1], phi[k + 1] @ post_cov[k]).T
            smooth[k] = post[k] + c @ (smooth[k + 1] - prior[k + 1])
            smooth_cov[k] = post_cov[k] + c @ (smooth_cov[k + 1] - prior_cov[k + 1]) @ c.T
        p_lin = p_pred + np.array(smooth)[:, P]
        if it < passes:
            sites.update(*range_marginals(p_lin[of_range], np.array(smooth_cov)[of_range][:, P, P], p_wa))
    return np.array(smooth), smooth_cov[-1]


def rest_detector(config: EskfConfig) -> RestDetector | None:
    """The quiet-IMU detector of ``config`` (None when ``zupt`` is False)."""
    if config.zupt is False:
        return None
    return RestDetector(config.zupt_window_s, config.zupt_accel_std_mps2, config.zupt_gyro_std_radps,
                        accel_noise_density=config.sensor_accel_noise_density,
                        gyro_noise_density=config.sensor_gyro_noise_density)


def zupt_applies(detector: RestDetector | None, v_W: np.ndarray, config: EskfConfig) -> bool:
    """Whether a zero-velocity update is due now: a quiet IMU and an estimated speed below the limit."""
    return (detector is not None and detector.at_rest()  # first: the detector arms itself there
            and float(np.linalg.norm(v_W)) < config.zupt_max_speed_mps)


def _record(x: np.ndarray) -> np.ndarray:
    """The (19,) nominal record [δθ placeholder (3), b_g, v, b_a, p, q] of a (16,) state [q, b_g, v, b_a, p]."""
    return np.concatenate([_ZEROS3, x[4:16], x[0:4]])


_ZEROS3, _ZEROS15, _EYE15 = np.zeros(3), np.zeros(15), np.eye(15)


def _boxminus(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x ⊖ y in error coordinates [δθ (local), δb_g, δv, δb_a, δp] for (19,) nominal records."""
    d = x[:15] - y[:15]
    d[TH] = quat_log_between_single(y[15:19], x[15:19])
    return d


def _boxplus(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """x ⊕ d: inject an error-state vector into a (19,) nominal record."""
    y = x.copy()
    y[3:15] += d[3:15]
    y[15:19] = quat_mul_exp_single(x[15:19], d[TH])
    return y


class EskfPaper(Eskf):
    """The paper's ESKF update: all ranges of one epoch in one vector update, P ← (I − KH)P, no gating.

    Ranges of the same epoch are buffered and applied together when the next message (of a later time)
    arrives, so ``estimate()`` stays free of side effects.
    """

    smoothed_trajectory = None  # the paper's filter has no smoother
    PAPER_FIELDS: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {"joseph": False, "gate_chi2": None, "nlos_gate_sigma": None, "smoother": False, "zupt": False})
    """The ``EskfConfig`` fields of the paper's form (its default config; the registry's ``eskf-paper`` too)."""

    def __init__(self, initial: InitialState, config: EskfConfig | None = None) -> None:
        super().__init__(initial, config or EskfConfig(**self.PAPER_FIELDS))
        if self.config.gate_chi2 is not None:
            raise ValueError("the paper's ESKF has no gating; use gate_chi2=None (or the 'eskf' estimator)")
        self._pending: list[RangeMeasurement] = []

    def process(self, message: Message) -> None:
        if self._pending and message.t > self._pending[0].t:
            self._batch_update()
        if isinstance(message, RangeMeasurement):
            check_time(self._t, message.t, "range")
            check_kind("eskf-paper", message, ("toa", "rtt"))  # the paper's filter knows the clock
            if not usable_range(message):
                self.n_rejected += 1
                return
            self._pending.append(message)
            return
        super().process(message)

    def _batch_update(self) -> None:
        zs, self._pending = self._pending, []
        self._propagate_to(zs[0].t)
        self._flush_covariance()
        p_wa = np.array([z.p_WA for z in zs])
        diff = self._p - p_wa
        d = np.linalg.norm(diff, axis=1)
        H = np.zeros((len(zs), 15))
        H[:, P] = diff / d[:, None]
        S = H @ self._P @ H.T + np.diag([z.sigma ** 2 for z in zs])
        K = np.linalg.solve(S, H @ self._P).T
        self._P = (np.eye(15) - K @ H) @ self._P
        self._P = 0.5 * (self._P + self._P.T)
        self.n_updates += len(zs)
        r = np.array([z.range for z in zs]) - d
        self.nis.append(float(r @ np.linalg.solve(S, r)) / len(zs))  # per range: ≈ 1 when consistent
        self._inject(K @ r)


class DeadReckoning(Eskf):
    """IMU-only integration from the prior (the ``imu`` baseline): ranges are ignored."""

    def process(self, message: Message) -> None:
        if isinstance(message, RangeMeasurement):
            check_time(self._t, message.t, "range")
            return
        super().process(message)


class TruthEstimator:
    """Reports the latest GroundTruth message (the ``truth`` baseline, an upper bound), with the IMU's true biases
    where the message carries them (the envs' simulated IMU)."""

    uses_ground_truth = True  # the env sends GroundTruth messages only to estimators that declare this

    def __init__(self, initial: InitialState) -> None:
        self._t = float(initial.t)
        self._state = StateEstimate(initial.t, initial.p_WB, initial.q_WB, initial.v_WB,
                                    initial.b_g, initial.b_a, None)

    def process(self, message: Message) -> None:
        check_time(self._t, message.t, type(message).__name__)
        self._t = float(message.t)
        if isinstance(message, GroundTruth):
            s = self._state
            b_g = s.b_g if message.b_g is None else np.array(message.b_g, float)
            b_a = s.b_a if message.b_a is None else np.array(message.b_a, float)
            self._state = StateEstimate(message.t, np.array(message.p_WB, float),
                                        np.array(message.q_WB, float), np.array(message.v_WB, float), b_g, b_a, None)

    def estimate(self) -> StateEstimate:
        return self._state



def _usable_reference(z: RangeMeasurement) -> bool:
    """A TDoA row's reference: a finite antenna position and a positive σ."""
    return (z.p_WA_ref is not None and z.sigma_ref > 0
            and bool(np.all(np.isfinite(np.asarray(z.p_WA_ref, float)))))

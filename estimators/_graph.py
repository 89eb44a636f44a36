"""GTSAM factor-graph fusion of IMU and ToA ranges (iSAM2 or an incremental fixed-lag smoother).

Nodes hold (pose X, velocity V, IMU bias B). Consecutive nodes are joined by a ``CombinedImuFactor``
(Forster preintegration with continuous-time densities; the bias random walk lives inside it).
Node policies:

* ``epochs`` (default): a node AT each range epoch (the IMU interval is split at the exact time), and
  each range is a unary C++ factor: ``PseudorangeFactorArm`` on the node's pose with a per-node clock
  variable pinned to 0 by a tight prior, so the graph stays banded and iSAM2's cost flat in time.
* ``paper``: nodes at a fixed interval, each range attached to the temporally nearest node with a
  ``RangeFactor3D`` to a BS landmark variable held by a tight prior (the paper's graph).

``RangeMeasurement.kind`` (``epochs`` policy, BSs as fixed points): ``toa`` and ``rtt`` are the unary factors
above; a ``pseudorange`` node frees its clock C(i) [s] and adds a drift D(i) [s/s], joined node to node by the
two-state clock process (``clock_process_factor``, its exact Gaussian); a ``tdoa`` epoch is the pseudoranges it
differences, sharing a free clock E(k) [s] of the epoch (``tdoa_factors``): every factor is C++. With
``imu.sync_sigma_ns`` each gNB's sync bias is a variable S(bs) in each of its rows' clocks; both kinds go through the
ESKF's NLOS test against the epoch's shortest row first.

``estimate_bs=True`` makes the BS positions landmark variables with loose priors (the paper's future
work) in either policy. ``lag_s`` switches iSAM2 to ``IncrementalFixedLagSmoother``: bounded cost,
and ``smoothed_trajectory()`` then returns each node as it was when it left the window (delayed by the
lag). Robust range noise (Huber/Tukey) is an option. GTSAM is imported when a graph is built.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from toa5g.radio import MEASUREMENT_KINDS, SPEED_OF_LIGHT, ClockModel, RangeMeasurement
from toa5g.radio._schema import OptionError, Spec, check_fields, nonnegative, positive

from ._eskf import G_W, EskfConfig, NlosScreen, range_rows, rest_detector, screen_tdoa_group, zupt_applies
from ._messages import ImuSample, InitialState, Message, StateEstimate
from ._quantized import QuantizedSites, cell_blur_m, cell_posterior, implied_site, range_marginals
from ._registry import UnsupportedMeasurement, check_kind, check_time, checked_imu, usable_range
from ._so3 import quat_mul_exp_single, quat_to_rot_single, rot_to_quat

_CLOCK_SIGMA_S = 1e-12  # the per-node clock of the unary range factor is pinned to 0 (0.3 mm)
_SUM_SIGMA_S = 1e-11  # row clock = epoch clock + gNB bias, to 3 mm (x c); 0.3 mm makes iSAM2's elimination singular
_UNKNOWN_VAR = 1e6
_KNOWN_CLOCK = ("toa", "rtt")  # kinds without a clock term: the unary range factor with the pinned clock
_FIRST_FIX_FLOOR_M = 3.0  # least 1-sigma (x c) of the clock prior a first fix sets [m]


@dataclass(frozen=True, kw_only=True)
class GraphConfig:
    """Settings of the factor graph.

    Args:
        policy: ``epochs`` or ``paper`` (see the module docstring).
        node_interval_s: node spacing of the ``paper`` policy [s].
        lag_s: fixed-lag window [s] (None: full iSAM2 over the whole run).
        robust: None, ``huber``, ``tukey``, ``cauchy`` or ``dcs`` (dynamic covariance scaling) range noise;
            robust_k: its threshold [sigmas] (None: ``ROBUST_K``'s usual one). On top of the default NLOS test, in
            the ``factory`` (60 s, simulated IMU, quantized, seed 0; online / smoothed ATE [m]): none 4.34 / 5.00
            (factory-aisle) and 5.54 / 4.79 (factory-loop); huber 3.28 / 2.79 and 3.45 / 3.09; cauchy 3.32 / 2.79
            and 3.61 / 3.01; tukey 3.91 / 3.55 and 5.64 / 3.01; dcs diverges (628 and 1216 m online). Off by
            default: not measured on the paper's line-of-sight grid, where a quantized range's honest error
            reaches 1.7 σ (half a cell) and a 1.345 σ Huber threshold would down-weight it. Pseudoranges take it
            too; a TDoA epoch does not (one kernel on its correlated vector would down-weight every clean epoch).
        estimate_bs: BS positions as variables with priors of ``bs_prior_sigma_m``.
        bs_prior_sigma_m: landmark prior sigma [m] (the paper's tight prior when not estimating).
        integration_sigma: preintegration integration-noise sigma (its square ≥ 1e-7 keeps the solves determinate).
        relinearize_threshold, relinearize_skip: iSAM2 parameters.
        wildfire_threshold: iSAM2's Gauss–Newton wildfire threshold: after an update, the solution of an older clique
            is recomputed only where its parent's moved by more than this (tangent units). The newest nodes, at the
            root, are always exact, and ``smoothed_trajectory`` back-substitutes the whole tree (exact), so this
            bounds only how far back in time each online read-out reaches: GTSAM's 0.001 walks back over most of the
            flight at every epoch (the read-out cost grows with it), 0.01 stops within a few epochs.
        covariance: compute the newest node's marginal covariance after each update (for NEES).
        ep_passes: expectation-propagation passes of ``smoothed_trajectory()`` over the ranges that declare
            ``quantization_m`` (see ``toa5g.estimators.QuantizedSites``); each pass is a batch
            Levenberg–Marquardt solve of the whole graph with Gaussian sites in place of those ranges plus
            its ``Marginals``. 0: the iSAM2 solution. Not applied with ``lag_s`` (the smoothed output is
            then the delayed one) or ``estimate_bs``.
        ep_damping: fraction of each new site taken per pass, in (0, 1].
        imu: noise densities and prior spread, shared with the ESKF (its ``quantization_noise_floor_m``
            is the blur inside a cell; its ``zupt`` settings put a zero-velocity prior on an ``epochs`` node
            where the IMU shows the vehicle at rest). Its ``quantization_aware`` fuses each quantized range
            online with its cell likelihood, as the ESKF does: the node is first solved without its quantized
            ranges, then each of them, in turn, becomes the Gaussian site that moves the node's position
            marginal to its posterior under the cell (moment matching), and the sites are added as range
            factors (two iSAM2 updates and one marginal covariance per epoch). Only with True: None (the
            default) is off here, because the ESKF's automatic rule, without the ESKF's EP window, loses on the
            coarse cells of the rougher scenarios (paper grid, V1_01, 5 BS: industrial's 2.44 m cells, smoothed
            ATE 0.50 → 2.29 m, online 1.88 → 2.79 m; 3GPP online 0.74 → 1.26 m), though it wins on mmMAGIC
            (online 0.33 → 0.21 m, smoothed equal).
        clock: the UE clock's process model (``ClockModel.transition``) and drift spread (``ue_drift0_sigma_ppb``,
            the first clock node's drift prior) for ``pseudorange`` ranges; None: the one of ``imu``'s
            ``clock_oscillator`` and ``clock_drift0_sigma_ppb``. With ``imu.sync_sigma_ns`` > 0 each gNB gets a
            sync-bias variable S(bs) [s] (its prior that σ, constant: ``imu.sync_wander_ns`` is the ESKF's only),
            added to every pseudorange or TDoA row's clock.
    """

    policy: str = "epochs"
    node_interval_s: float = 0.2
    lag_s: float | None = None
    robust: str | None = None
    robust_k: float | None = None
    estimate_bs: bool = False
    bs_prior_sigma_m: float = 1e-3
    integration_sigma: float = 1e-3
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 10
    wildfire_threshold: float = 0.01
    covariance: bool = True
    ep_passes: int = 6
    ep_damping: float = 0.5
    imu: EskfConfig = field(default_factory=EskfConfig)
    clock: ClockModel | None = None

    def __post_init__(self) -> None:
        check_fields(self, GRAPH_OPTIONS)
        if not isinstance(self.imu, EskfConfig):
            raise OptionError(f"GraphConfig.imu: expected an EskfConfig, got {self.imu!r}")
        if self.clock is not None and not isinstance(self.clock, ClockModel):
            raise OptionError(f"GraphConfig.clock: expected a ClockModel (or none), got {self.clock!r}")
        if self.imu.quantization_aware and (self.policy != "epochs" or self.estimate_bs):
            raise OptionError("imu.quantization_aware needs the unary range factors of policy='epochs' with "
                             f"estimate_bs=False, got policy={self.policy!r}, estimate_bs={self.estimate_bs!r}")


ROBUST_K: Mapping[str, float] = MappingProxyType({"huber": 1.345, "tukey": 4.685, "cauchy": 2.3849, "dcs": 1.0})
"""``GraphConfig.robust`` kernels and their usual thresholds (95 % efficiency on Gaussian noise; DCS's Φ = 1)."""
_MESTIMATORS = {"huber": "Huber", "tukey": "Tukey", "cauchy": "Cauchy", "dcs": "DCS"}

GRAPH_OPTIONS: Mapping[str, Spec] = MappingProxyType({
    "policy": Spec(str, choices=("epochs", "paper")), "node_interval_s": positive("s", 60.0),
    "lag_s": positive("s", 86_400.0, optional=True),
    "robust": Spec(str, choices=tuple(ROBUST_K), optional=True), "robust_k": positive(high=100.0, optional=True),
    "estimate_bs": Spec(bool), "bs_prior_sigma_m": positive("m", 1e4), "integration_sigma": positive(high=1.0),
    "relinearize_threshold": positive(high=1e3), "relinearize_skip": Spec(int, 1, 10_000),
    "wildfire_threshold": nonnegative(high=1e3), "covariance": Spec(bool),
    "ep_passes": nonnegative(high=100, kind=int), "ep_damping": Spec(float, 0.0, 1.0, low_open=True),
    "clock": Spec(object, optional=True),
})
"""``GraphConfig``'s own fields (its ``imu`` takes ``ESKF_OPTIONS``; ``clock`` a ``ClockModel``, checked by the
config); each EP pass is a batch solve, so at most 100."""


class FactorGraph:
    """IMU + range factor graph solved incrementally (the ``graph`` estimator)."""

    def __init__(self, initial: InitialState, config: GraphConfig | None = None) -> None:
        import gtsam  # heavy: only when a graph is built

        self._gtsam = gtsam
        self.config = config = config or GraphConfig()
        imu = config.imu
        params = gtsam.PreintegrationCombinedParams.MakeSharedU(-G_W[2])
        params.setGyroscopeCovariance(imu.gyro_noise_density ** 2 * np.eye(3))
        params.setAccelerometerCovariance(imu.accel_noise_density ** 2 * np.eye(3))
        params.setBiasOmegaCovariance(imu.gyro_random_walk ** 2 * np.eye(3))
        params.setBiasAccCovariance(imu.accel_random_walk ** 2 * np.eye(3))
        params.setIntegrationCovariance(config.integration_sigma ** 2 * np.eye(3))
        self._params = params
        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(config.relinearize_threshold)
        isam_params.relinearizeSkip = config.relinearize_skip
        isam_params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(config.wildfire_threshold))
        if config.lag_s is None:
            self._solver = gtsam.ISAM2(isam_params)
        else:
            isam_params.findUnusedFactorSlots = True  # reuse the slots of marginalized factors: flat cost
            self._solver = gtsam.IncrementalFixedLagSmoother(config.lag_s, isam_params)
        self._t = float(initial.t)
        bias = gtsam.imuBias.ConstantBias(initial.b_a, initial.b_g)
        self._pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        self._imu: tuple[np.ndarray, np.ndarray] | None = None
        self._t_integrated = self._t
        self._samples: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._node_t: list[float] = []
        self._node_est: list[tuple] = []  # (pose, velocity, bias) per node: newest solve that saw it
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._stamps: dict[int, float] = {}
        self._waiting: list[RangeMeasurement] = []  # paper policy: ranges whose nearest node is not built yet
        self._landmarks: dict[tuple[float, float, float], int] = {}
        self._clocks: set[int] = set()
        self._node_sample: list[int] = []  # len(self._samples) when each node was created
        self._newest_cov: np.ndarray | None = None
        nlos = self.config.imu.nlos_gate_sigma
        screened = self.config.policy == "epochs" and not self.config.estimate_bs and self.config.covariance
        self._nlos = NlosScreen(nlos) if nlos is not None and screened else None
        self._growth = np.zeros((3, 3))  # position covariance the IMU added since the newest solved node (W) [m²]
        # expectation propagation: every factor but the ranges, and each range with its node
        self._ep = bool(config.ep_passes) and config.lag_s is None and not config.estimate_bs
        self._static = gtsam.NonlinearFactorGraph()
        self._ranges: list[tuple[int, RangeMeasurement]] = []
        self._cells: list[tuple[int, RangeMeasurement]] = []  # quantized ranges of the open epoch (online sites)
        self.n_cell_updates = 0  # ranges fused by their cell likelihood
        self._ep_nodes: tuple[int, list[tuple]] | None = None
        self.n_rejected = 0
        self.refused: set[tuple[float, int]] = set()  # (t, bs_id) of each pseudorange/TDoA row refused
        self._rest = rest_detector(imu) if config.policy == "epochs" else None
        self.n_zupt = 0  # nodes given a zero-velocity prior
        self._clock_model = config.clock or ClockModel(oscillator=config.imu.clock_oscillator,
                                                       ue_drift0_sigma_ppb=config.imu.clock_drift0_sigma_ppb)
        self._open: list[tuple[int, RangeMeasurement]] = []  # pseudorange/TDoA rows of the newest node's epoch
        self._clock_nodes: list[int] = []  # nodes with a free clock C(i) and drift D(i) (pseudoranges)
        self._clock_est: list[tuple[float, float, float]] = []  # (t, offset, drift) of each after its first solve
        self._n_tdoa = 0  # TDoA epochs added: the index of the next one's free clock E(k)
        # the gNBs' sync biases S(bs) [s] (``imu.sync_sigma_ns`` > 0): each row's clock is an auxiliary A(n) = its
        # epoch's clock + S(bs), joined to both by a linear factor (``clock_sum_factor``)
        self._sync_sigma_s = config.imu.sync_sigma_ns * 1e-9
        self._sync_est: dict[int, float] = {}  # bs_id -> its bias as last solved [s]
        self._n_aux = 0
        self.update_s: list[float] = []
        self._add_first_node(initial, bias)

    # -- protocol -----------------------------------------------------------------------------
    def process(self, message: Message) -> None:
        """Integrate an IMU sample, or attach a range; solves when a later message closes an epoch."""
        check_time(self._t, message.t, type(message).__name__)
        if message.t > self._node_t[-1]:
            self._close_epoch()
            if self._graph.size():
                self._solve()
        if isinstance(message, ImuSample):
            w, a = checked_imu(message)
            self._advance(message.t)
            self._imu = (w, a)
            self._samples.append((float(message.t), w, a))
            if self._rest is not None:
                self._rest.add(message.t, w, a)
        elif isinstance(message, RangeMeasurement):
            check_kind("graph", message, MEASUREMENT_KINDS)
            if not usable_range(message) or not _usable_reference(message):
                self.n_rejected += 1
                return
            self._advance(message.t)
            self._attach(message)
        self._t = float(message.t)

    def estimate(self) -> StateEstimate:
        """The newest node's solution predicted to the current time with the IMU since."""
        pose, vel, bias = self._node_est[-1]
        nav = self._pim.predict(self._gtsam.NavState(pose, vel), bias)
        return StateEstimate(self._t_integrated, np.array(nav.position()), rot_to_quat(nav.attitude().matrix()),
                             np.array(nav.velocity()), np.array(bias.gyroscope()), np.array(bias.accelerometer()),
                             None if self._newest_cov is None else self._newest_cov.copy())

    def delayed_estimate(self) -> StateEstimate:
        """The oldest node still in the fixed-lag window (smoothed over ``lag_s``); without a lag, the newest."""
        if self.config.lag_s is None:
            return self.estimate()
        t_cut = self._node_t[-1] - self.config.lag_s
        i = next(k for k, t in enumerate(self._node_t) if t >= t_cut)
        pose, vel, bias = self._node_est[i]
        return StateEstimate(self._node_t[i], np.array(pose.translation()), rot_to_quat(pose.rotation().matrix()),
                             np.array(vel), np.array(bias.gyroscope()), np.array(bias.accelerometer()), None)

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, p_WB, q_WB) at every IMU sample: the smoothed nodes, the IMU integrated from each."""
        self._close_epoch()
        if self._graph.size():
            self._solve()
        if self.config.lag_s is None:  # every node from the whole tree's back-substitution (exact at any wildfire)
            best = self._solver.calculateBestEstimate()
            from gtsam.symbol_shorthand import B, V, X

            self._node_est = [(best.atPose3(X(i)), np.array(best.atVector(V(i))), best.atConstantBias(B(i)))
                              for i in range(len(self._node_t))]
        nodes = self._node_est
        if self._ep and any(z.quantization_m > 0 for _, z in self._ranges):
            if self._ep_nodes is None or self._ep_nodes[0] != len(self._ranges):
                self._ep_nodes = (len(self._ranges), self._expectation_propagation())
            nodes = self._ep_nodes[1]
        t_nodes = np.array(self._node_t)
        out_t, out_p, out_q = [], [], []
        k_cur, state = -1, None
        for i, (t, _, _) in enumerate(self._samples):
            k = int(np.searchsorted(t_nodes, t, side="right")) - 1
            if k != k_cur:  # restart from the node at or before this sample
                pose, vel, bias = nodes[k]
                state = [t_nodes[k], np.array(pose.translation()), np.array(vel),
                         rot_to_quat(pose.rotation().matrix()), np.array(bias.gyroscope()),
                         np.array(bias.accelerometer())]
                k_cur = k
            if i > 0:  # the previous sample is held from the node (or the previous sample) up to this one
                _hold(state, self._samples[i - 1][1], self._samples[i - 1][2], t)
            else:  # nothing is integrated before the first sample (as in the filter)
                state[0] = t
            out_t.append(t)
            out_p.append(state[1].copy())
            out_q.append(state[3].copy())
        return np.array(out_t), np.array(out_p), np.array(out_q)

    def clock_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (n,), UE clock offset [s] (n,), drift [s/s] (n,)) at each node with pseudoranges, each as solved
        online: the values right after the solve that first held the node (causal, like ``estimate()``; later
        solves are not read back). Empty without pseudoranges. Closes and solves an open epoch first."""
        self._close_epoch()
        if self._graph.size():
            self._solve()
        arr = np.array(self._clock_est, float).reshape(-1, 3)
        return arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy()

    def bs_positions(self) -> dict[tuple[float, float, float], np.ndarray]:
        """Estimated BS positions (landmark policies), keyed by the position the ranges carried."""
        from gtsam.symbol_shorthand import L

        if self._graph.size():
            self._solve()
        return {p: np.array(self._solver.calculateEstimatePoint3(L(k))) for p, k in self._landmarks.items()}

    # -- internals ----------------------------------------------------------------------------
    def _add_first_node(self, initial: InitialState, bias) -> None:
        g, imu = self._gtsam, self.config.imu
        from gtsam.symbol_shorthand import B, V, X

        pose = g.Pose3(g.Rot3(quat_to_rot_single(initial.q_WB)), initial.p_WB)
        sig_pose = np.r_[np.full(3, imu.sigma_theta0_rad), np.full(3, imu.sigma_p0_m)]
        self._add(g.PriorFactorPose3(X(0), pose, g.noiseModel.Diagonal.Sigmas(sig_pose)))
        self._add(g.PriorFactorVector(V(0), initial.v_WB, g.noiseModel.Isotropic.Sigma(3, imu.sigma_v0_mps)))
        sig_bias = np.r_[np.full(3, imu.sigma_ba0_mps2), np.full(3, imu.sigma_bg0_radps)]
        self._add(g.PriorFactorConstantBias(B(0), bias, g.noiseModel.Diagonal.Sigmas(sig_bias)))
        self._values.insert(X(0), pose)
        self._values.insert(V(0), initial.v_WB)
        self._values.insert(B(0), bias)
        for key in (X(0), V(0), B(0)):
            self._stamps[key] = self._t
        self._node_t.append(self._t)
        self._node_sample.append(0)
        self._node_est.append((pose, initial.v_WB.copy(), bias))

    def _integrate_to(self, t: float) -> None:
        dt = t - self._t_integrated
        if dt > 0 and self._imu is not None:
            w, a = self._imu
            self._pim.integrateMeasurement(a, w, dt)  # accelerometer first
        self._t_integrated = max(self._t_integrated, t)

    def _advance(self, t: float) -> None:
        """Integrate the held IMU sample up to ``t``, creating paper-policy nodes on the way."""
        if self.config.policy == "paper":
            step = self.config.node_interval_s
            while self._node_t[-1] + step <= t + 1e-12:
                t_node = self._node_t[-1] + step
                self._integrate_to(t_node)
                self._add_node(t_node)
                self._attach_waiting()
        self._integrate_to(t)

    def _add_node(self, t: float) -> None:
        g = self._gtsam
        from gtsam.symbol_shorthand import B, V, X

        i = len(self._node_t)
        pose, vel, bias = self._node_est[-1]
        nav = self._pim.predict(g.NavState(pose, vel), bias)
        if self._nlos is not None:  # the preintegrated position covariance (in the previous node's frame) to W
            rot = pose.rotation().matrix()
            self._growth = self._growth + rot @ np.asarray(self._pim.preintMeasCov())[3:6, 3:6] @ rot.T
        self._add(g.CombinedImuFactor(X(i - 1), V(i - 1), X(i), V(i), B(i - 1), B(i), self._pim))
        self._values.insert(X(i), nav.pose())
        self._values.insert(V(i), nav.velocity())
        self._values.insert(B(i), bias)
        for key in (X(i), V(i), B(i)):
            self._stamps[key] = t
        self._node_t.append(t)
        self._node_sample.append(len(self._samples))
        self._node_est.append((nav.pose(), np.array(nav.velocity()), bias))
        self._pim.resetIntegrationAndSetBias(bias)
        if zupt_applies(self._rest, np.asarray(nav.velocity()), self.config.imu):
            rest = g.noiseModel.Isotropic.Sigma(3, self.config.imu.zupt_sigma_mps)
            self._add(g.PriorFactorVector(V(i), np.zeros(3), rest))
            self.n_zupt += 1

    def _noise(self, sigma: float):
        g = self._gtsam
        base = g.noiseModel.Isotropic.Sigma(1, sigma)
        if self.config.robust is None:
            return base
        kernel = getattr(g.noiseModel.mEstimator, _MESTIMATORS[self.config.robust])
        k = ROBUST_K[self.config.robust] if self.config.robust_k is None else self.config.robust_k
        return g.noiseModel.Robust.Create(kernel.Create(k), base)

    def _attach(self, z: RangeMeasurement) -> None:
        if z.kind not in _KNOWN_CLOCK:
            self._open_row(z)
            return
        if self.config.policy == "epochs":
            if z.t > self._node_t[-1]:
                self._add_node(z.t)
            i = len(self._node_t) - 1
            if any(r.kind == "pseudorange" for _, r in self._open) or self._clock_nodes[-1:] == [i]:
                raise self._mixed_clocks(z)
            self._add_range(i, z)
            return
        nearest_is_last = z.t - self._node_t[-1] <= 0.5 * self.config.node_interval_s
        if nearest_is_last:
            self._add_range(len(self._node_t) - 1, z)
        else:
            self._waiting.append(z)

    def _attach_waiting(self) -> None:
        waiting, self._waiting = self._waiting, []
        for z in waiting:
            self._add_range(len(self._node_t) - 1, z)

    def _open_row(self, z: RangeMeasurement) -> None:
        """Hold a pseudorange or TDoA row for its node's ``_close_epoch`` (the node is made by the epoch's first
        row, as for a ToA range)."""
        if self.config.policy != "epochs" or self.config.estimate_bs:
            raise UnsupportedMeasurement(
                f"graph takes {z.kind} ranges only with policy='epochs' and estimate_bs=False (fixed BS points), got "
                f"policy={self.config.policy!r}, estimate_bs={self.config.estimate_bs!r} (t={z.t:.6f} s, BS "
                f"{z.bs_id}); toa and rtt ranges work with either")
        if z.t > self._node_t[-1]:
            self._add_node(z.t)
        i = len(self._node_t) - 1
        if z.kind == "pseudorange" and i in self._clocks:
            raise self._mixed_clocks(z)
        self._open.append((i, z))

    def _mixed_clocks(self, z: RangeMeasurement) -> UnsupportedMeasurement:
        return UnsupportedMeasurement(
            f"graph: the epoch at t={z.t:.6f} s mixes pseudoranges (a free UE clock) with toa/rtt ranges (a known "
            f"clock, pinned to 0) on one node (BS {z.bs_id}, {z.kind!r}); give them different epochs")

    def _close_epoch(self) -> None:
        """Add the open epoch's pseudorange and TDoA factors. Deferred to here (the next later message, or before
        a solve) because a first clock fix and the TDoA rows' shared reference need all of the epoch's rows."""
        if not self._open:
            return
        g = self._gtsam
        from gtsam.symbol_shorthand import C, X

        rows, self._open = self._open, []
        i = rows[0][0]
        pseudo = [z for _, z in rows if z.kind == "pseudorange"]
        if self._nlos is not None and self._newest_cov is not None and len(pseudo) > 1:
            refused, _ = self._refusals(i, [z.bs_id for z in pseudo], np.array([z.p_WA for z in pseudo], float),
                                        np.array([z.range for z in pseudo]), np.array([z.sigma for z in pseudo]))
            self.refused.update((z.t, z.bs_id) for z, no in zip(pseudo, refused, strict=True) if no)
            pseudo = [z for z, no in zip(pseudo, refused, strict=True) if not no]
        if pseudo and self._clock_nodes[-1:] != [i]:  # (a node already solved mid-epoch keeps its clock)
            self._add_clock_node(i, pseudo)
        for z in pseudo:  # Gaussian rows: the graph's cells are the unary ToA factors'
            self._add(g.PseudorangeFactorArm(X(i), self._row_clock(C(i), z.bs_id, self._node_t[i]), z.range,
                                             np.asarray(z.p_WA, float), np.zeros(3), 0.0, self._noise(z.sigma)))
        by_ref: dict[int, list[RangeMeasurement]] = {}
        for _, z in rows:
            if z.kind == "tdoa":
                by_ref.setdefault(z.ref_id, []).append(z)
        for zs in by_ref.values():  # one reference per epoch in practice; several are taken as independent
            if self._nlos is not None and self._newest_cov is not None:
                zs, refused = screen_tdoa_group(zs, lambda *group: self._refusals(i, *group))
                self.refused.update((z.t, z.bs_id) for z in refused)
            if zs:
                self._add_tdoa_epoch(i, zs)

    def _refusals(self, i: int, ids: list[int], p_WA: np.ndarray, z: np.ndarray,
                  sigma: np.ndarray) -> tuple[list[bool], int]:
        """The ESKF's NLOS test of one-way rows with a common clock (``NlosScreen.against_shortest``) at node
        ``i``'s IMU prediction, whose position covariance is the newest solved node's plus what the preintegration
        added since; the gNBs' biases as last solved."""
        with np.errstate(divide="ignore", invalid="ignore"):
            d, J = range_rows(np.asarray(self._node_est[i][0].translation(), float), p_WA)
        if not np.all(np.isfinite(J)):
            return [False] * len(ids), 0
        r = z - d - SPEED_OF_LIGHT * np.array([self._sync_est.get(b, 0.0) for b in ids])
        if self._nlos.cannot_refuse(r, sigma):
            return [False] * len(ids), 0
        cov = self._newest_cov[12:15, 12:15] + self._growth
        refused, ref = self._nlos.against_shortest(ids, r, J @ cov @ J.T + np.diag(sigma ** 2))
        self.n_rejected += sum(refused)
        return refused, ref

    def _add_tdoa_epoch(self, i: int, zs: list[RangeMeasurement]) -> None:
        """The TDoA rows ``zs`` of one reference at node ``i`` (``tdoa_factors``) with their free clock E(k), started
        where the reference's row is 0 and stamped with the node, so that it leaves the fixed-lag window with it."""
        from gtsam.symbol_shorthand import E, X

        key = E(self._n_tdoa)
        self._n_tdoa += 1
        p = np.asarray(self._node_est[i][0].translation(), float)
        self._values.insert(key, -float(np.linalg.norm(p - np.asarray(zs[0].p_WA_ref, float))) / SPEED_OF_LIGHT)
        self._stamps[key] = t = self._node_t[i]
        rows = [self._row_clock(key, bs, t) for bs in [zs[0].ref_id] + [z.bs_id for z in zs]]
        for factor in tdoa_factors(X(i), rows, zs):
            self._add(factor)

    def _row_clock(self, clock: int, bs_id: int, t: float) -> int:
        """The clock key of a row from gNB ``bs_id`` at time ``t`` whose epoch's clock is ``clock``: that key with
        synchronized gNBs; else an auxiliary A(n) = clock + S(bs_id) (``clock_sum_factor``), S(bs_id) starting
        with its prior N(0, ``imu.sync_sigma_ns``²) the first time the gNB is met."""
        if self._sync_sigma_s <= 0:
            return clock
        g = self._gtsam
        from gtsam.symbol_shorthand import A, S

        bias = S(bs_id)
        if bs_id not in self._sync_est:
            self._add(g.PriorFactorDouble(bias, 0.0, g.noiseModel.Isotropic.Sigma(1, self._sync_sigma_s)))
            self._values.insert(bias, 0.0)
            self._sync_est[bs_id] = 0.0
        key = A(self._n_aux)
        self._n_aux += 1
        at = (self._values.atDouble(clock) if self._values.exists(clock)
              else self._solver.calculateEstimateDouble(clock), self._sync_est[bs_id])
        self._values.insert(key, at[0] + at[1])
        self._stamps[key] = t
        self._add(clock_sum_factor(key, clock, bias, at))
        return key

    def _add_clock_node(self, i: int, pseudo: list[RangeMeasurement]) -> None:
        """Free clock C(i) [s] and drift D(i) [s/s] at node ``i``: joined to the previous clock node by the clock
        process and started at its prediction, or, for the first, at the epoch's fix with honest priors."""
        g = self._gtsam
        from gtsam.symbol_shorthand import C, D

        t = self._node_t[i]
        if self._clock_nodes:
            j = self._clock_nodes[-1]
            F, Q = self._clock_model.transition(t - self._node_t[j])
            x_prev = np.array(self._clock_est[-1][1:])  # the previous node as solved
            x0 = F @ x_prev  # predicted
            self._add(clock_process_factor((C(j), D(j), C(i), D(i)), F, Q, x_prev, x0))
        else:
            offset, sigma = self._first_fix(i, pseudo)
            x0 = np.array([offset, 0.0])
            drift_sigma = max(self._clock_model.ue_drift0_sigma_ppb * 1e-9, 1e-15)  # 0 ppb: a known drift
            self._add(g.PriorFactorDouble(C(i), offset, g.noiseModel.Isotropic.Sigma(1, sigma)))
            self._add(g.PriorFactorDouble(D(i), 0.0, g.noiseModel.Isotropic.Sigma(1, drift_sigma)))
        self._values.insert(C(i), float(x0[0]))
        self._values.insert(D(i), float(x0[1]))
        self._stamps[C(i)] = self._stamps[D(i)] = t
        self._clock_nodes.append(i)

    def _first_fix(self, i: int, pseudo: list[RangeMeasurement]) -> tuple[float, float]:
        """(offset [s], its 1-sigma [s]) from the epoch's pseudoranges at node ``i``'s predicted position: the mean
        residual, with a sigma from the residuals' spread, the position's and the ranges' (at least
        ``_FIRST_FIX_FLOOR_M``); the clock model's 1.5 µs start spread (450 m) would be no prior at all."""
        p = np.asarray(self._node_est[i][0].translation(), float)
        res = np.array([z.range - np.linalg.norm(p - np.asarray(z.p_WA, float)) for z in pseudo])
        sigma_p = (self.config.imu.sigma_p0_m if self._newest_cov is None
                   else math.sqrt(float(np.linalg.eigvalsh(self._newest_cov[12:15, 12:15])[-1])))
        sigma_r = math.sqrt(float(np.mean([z.sigma ** 2 for z in pseudo])))
        sigma_m = max(_FIRST_FIX_FLOOR_M, math.hypot(float(np.std(res)), sigma_p, sigma_r))
        return float(np.mean(res)) / SPEED_OF_LIGHT, sigma_m / SPEED_OF_LIGHT

    def _add_range(self, i: int, z: RangeMeasurement) -> None:
        g = self._gtsam
        from gtsam.symbol_shorthand import C, L

        p_wa = np.asarray(z.p_WA, float)
        if self._nlos is not None and self._newest_cov is not None and self._refused_as_nlos(i, z, p_wa):
            self.n_rejected += 1
            return
        if self.config.policy == "paper" or self.config.estimate_bs:
            if tuple(p_wa) not in self._landmarks:  # a new BS: its variable and prior
                key = self._landmarks[tuple(p_wa)] = len(self._landmarks)
                self._add(g.PriorFactorPoint3(L(key), p_wa,
                                              g.noiseModel.Isotropic.Sigma(3, self.config.bs_prior_sigma_m)))
                self._values.insert(L(key), p_wa)
            self._stamps[L(self._landmarks[tuple(p_wa)])] = z.t  # landmarks stay in the fixed-lag window
        elif i not in self._clocks:
            self._add(g.PriorFactorDouble(C(i), 0.0, g.noiseModel.Isotropic.Sigma(1, _CLOCK_SIGMA_S)))
            self._values.insert(C(i), 0.0)
            self._stamps[C(i)] = self._node_t[i]
            self._clocks.add(i)
        if self._ep:
            self._ranges.append((i, z))
        if z.quantization_m > 0 and self.config.imu.quantization_aware:  # None (the default) is off here
            self._cells.append((i, z))  # fused at the solve, as a site
            self.n_cell_updates += 1
            return
        self._graph.add(self._range_factor(i, z, z.range, self._noise(z.sigma)))

    def _refused_as_nlos(self, i: int, z: RangeMeasurement, p_wa: np.ndarray) -> bool:
        """The ESKF's one-sided NLOS test (``NlosScreen``) against node ``i``'s IMU prediction, whose position
        covariance is the newest solved node's plus what the preintegration added since."""
        diff = np.asarray(self._node_est[i][0].translation(), float) - p_wa
        d = float(np.linalg.norm(diff))
        if d < 1e-6:
            return False
        u = diff / d
        cov = self._newest_cov[12:15, 12:15] + self._growth
        return self._nlos.refuses(z.bs_id, (z.range - d) / math.sqrt(float(u @ cov @ u) + z.sigma ** 2))

    def _range_factor(self, i: int, z: RangeMeasurement, value: float, noise):
        """The factor of range ``value`` from node ``i`` to the BS of ``z`` (a landmark or a fixed point)."""
        g = self._gtsam
        from gtsam.symbol_shorthand import C, L, X

        if self.config.policy == "paper" or self.config.estimate_bs:
            return g.RangeFactor3D(X(i), L(self._landmarks[tuple(np.asarray(z.p_WA, float))]), value, noise)
        return g.PseudorangeFactorArm(X(i), C(i), value, np.asarray(z.p_WA, float), np.zeros(3), 0.0, noise)

    def _add(self, factor) -> None:
        """Add a factor that is not a range (kept for the expectation-propagation solves)."""
        self._graph.add(factor)
        if self._ep:
            self._static.add(factor)

    def _expectation_propagation(self) -> list[tuple]:
        """EP passes over the quantized ranges (see ``GraphConfig.ep_passes``): the nodes of the final solve."""
        g = self._gtsam
        from gtsam.symbol_shorthand import B, V, X

        zs = [z for _, z in self._ranges]
        sites = QuantizedSites(zs, self.config.imu.quantization_noise_floor_m, self.config.ep_damping)
        p_wa = np.array([z.p_WA for z in zs])
        nodes = [i for i, _ in self._ranges]

        def solve(values):
            graph = g.NonlinearFactorGraph()
            graph.push_back(self._static)
            for (i, z), value, sigma in zip(self._ranges, *sites.measurements(), strict=True):
                noise = self._noise(sigma) if z.quantization_m == 0 else g.noiseModel.Isotropic.Sigma(1, sigma)
                graph.add(self._range_factor(i, z, float(value), noise))
            return graph, g.LevenbergMarquardtOptimizer(graph, values, g.LevenbergMarquardtParams()).optimize()

        graph, values = solve(self._solver.calculateEstimate())
        for _ in range(self.config.ep_passes):
            marginals = g.Marginals(graph, values)
            position, cov_p = {}, {}
            for i in set(nodes):
                pose = values.atPose3(X(i))
                rot = pose.rotation().matrix()
                position[i] = np.array(pose.translation())
                cov_p[i] = rot @ marginals.marginalCovariance(X(i))[3:, 3:] @ rot.T  # δp_W = R δt_B
            sites.update(*range_marginals(np.array([position[i] for i in nodes]), np.array([cov_p[i] for i in nodes]),
                                          p_wa))
            graph, values = solve(values)
        return [(values.atPose3(X(i)), np.array(values.atVector(V(i))), values.atConstantBias(B(i)))
                for i in range(len(self._node_t))]

    def _solve(self) -> None:
        from gtsam.symbol_shorthand import C, D, X

        start = time.perf_counter()
        self._update_solver(self._stamps)
        if self._cells:  # the sites: new factors on existing keys, no new stamps
            self._graph = self._cell_sites()
            self._update_solver({})
        for i in self._clock_nodes[len(self._clock_est):]:  # new clock nodes, as first solved
            self._clock_est.append((self._node_t[i], self._solver.calculateEstimateDouble(C(i)),
                                    self._solver.calculateEstimateDouble(D(i))))
        t_newest = self._node_t[-1]
        lag = self.config.lag_s
        if lag is None:
            self._refresh_nodes([len(self._node_t) - 1])
        else:
            self._refresh_nodes([i for i, t in enumerate(self._node_t) if t >= t_newest - lag])
        self._stamps = {key: t for key, t in self._stamps.items() if lag is not None and t >= t_newest - lag}
        for key in list(self._landmark_keys()):
            self._stamps[key] = t_newest
        if self._sync_est:  # the gNBs' biases stay in the window, and start each new row from their solution
            from gtsam.symbol_shorthand import S

            for bs_id in self._sync_est:
                self._stamps[S(bs_id)] = t_newest
                self._sync_est[bs_id] = self._solver.calculateEstimateDouble(S(bs_id))
        for i in self._clock_nodes[-1:]:  # the newest clock stays in the window: the next one is joined to it
            self._stamps[C(i)] = self._stamps[D(i)] = t_newest
        newest = len(self._node_t) - 1
        self._pim.resetIntegrationAndSetBias(self._node_est[newest][2])
        self._reintegrate_since(newest)
        if self.config.covariance:
            cov_pose = self._solver.marginalCovariance(X(newest))  # tangent [δθ (B), δt (B)]
            rot = self._node_est[newest][0].rotation().matrix()
            cov = np.diag(np.full(15, _UNKNOWN_VAR))
            jac = np.zeros((6, 6))
            jac[:3, :3] = np.eye(3)
            jac[3:, 3:] = rot  # δp_W = R δt_B
            block = jac @ cov_pose @ jac.T
            idx = np.r_[0:3, 12:15]
            cov[np.ix_(idx, idx)] = block
            self._newest_cov = cov
            self._growth = np.zeros((3, 3))
        self.update_s.append(time.perf_counter() - start)  # the whole solve, the read-outs (back-substitution) too

    def _update_solver(self, key_times: dict[int, float]) -> None:
        """Hand the pending factors and values to iSAM2 (or the fixed-lag smoother, with ``key_times``)
        and clear them."""
        g = self._gtsam
        try:
            if self.config.lag_s is None:
                self._solver.update(self._graph, self._values)
            else:
                stamps = g.FixedLagSmootherKeyTimestampMap()
                for key, t in key_times.items():
                    stamps.insert((key, t))
                self._solver.update(self._graph, self._values, stamps)
        except RuntimeError as err:
            if "Indetermin" not in str(err):  # (GTSAM before 4.3: "Indeterminant")
                raise
            near = str(err).split("(Symbol: ")[-1].split(")")[0] if "(Symbol: " in str(err) else "?"
            raise FloatingPointError(
                f"graph diverged at t={self._node_t[-1]:.6f} s: iSAM2 found the system indeterminate near {near} "
                "(ranges that disagree with the model by far, e.g. unmodelled NLOS delays or gNB sync errors); "
                "try robust=huber, the deployment's [clock] for sync errors, or the eskf") from None
        self._graph = g.NonlinearFactorGraph()
        self._values = g.Values()

    def _cell_sites(self):
        """Range factors for the open epoch's quantized ranges: sequential moment matching on the position
        marginal of their node as solved without them (``imu.quantization_aware``)."""
        from gtsam.symbol_shorthand import X

        cells, self._cells = self._cells, []
        i = cells[0][0]
        pose = self._solver.calculateEstimatePose3(X(i))
        rot = pose.rotation().matrix()
        p = np.array(pose.translation())
        cov = rot @ self._solver.marginalCovariance(X(i))[3:, 3:] @ rot.T  # δp_W = R δt_B
        floor = self.config.imu.quantization_noise_floor_m
        graph = self._gtsam.NonlinearFactorGraph()
        for _, z in cells:
            diff = p - z.p_WA
            d = float(np.linalg.norm(diff))
            u = diff / max(d, 1e-9)
            prior_var = float(u @ cov @ u)
            moments = cell_posterior(d, prior_var, z.range, z.quantization_m, cell_blur_m(z, floor))
            if moments is None:  # the cell is implausible under the prior: the plain Gaussian range
                lam, value = 1.0 / z.sigma ** 2, z.range
            else:
                lam, nu = implied_site(d, prior_var, *moments, z.range)
                value = nu / lam
            graph.add(self._range_factor(i, z, value, self._noise(1.0 / math.sqrt(lam))))
            gain = cov @ u / (prior_var + 1.0 / lam)  # the position marginal after this site
            p = p + gain * (value - d)
            cov = cov - np.outer(gain, u @ cov)
        return graph

    def _landmark_keys(self):
        from gtsam.symbol_shorthand import L

        return (L(k) for k in self._landmarks.values())

    def _refresh_nodes(self, nodes) -> None:
        from gtsam.symbol_shorthand import B, V, X

        s = self._solver
        for i in nodes:
            self._node_est[i] = (s.calculateEstimatePose3(X(i)), np.array(s.calculateEstimateVector(V(i))),
                                 s.calculateEstimateConstantBias(B(i)))

    def _reintegrate_since(self, node: int) -> None:
        """Rebuild the preintegration from node ``node`` to now with its new bias estimate."""
        t_end, t_now = self._t_integrated, self._node_t[node]
        first = self._node_sample[node]
        held = self._samples[first - 1][1:] if first > 0 else None  # the sample held over the node's time
        for t, w, a in self._samples[first:]:
            if held is not None and t > t_now:
                self._pim.integrateMeasurement(held[1], held[0], t - t_now)
            t_now, held = max(t_now, t), (w, a)
        if held is not None and t_end > t_now:
            self._pim.integrateMeasurement(held[1], held[0], t_end - t_now)
        self._t_integrated = t_end


def _hold(state: list, w_m: np.ndarray, a_m: np.ndarray, t: float) -> None:
    """Integrate the nominal state [t, p, v, q, b_g, b_a] with a held IMU sample up to ``t``."""
    dt = t - state[0]
    if dt <= 0:
        return
    rot = quat_to_rot_single(state[3])
    acc = rot @ (a_m - state[5]) + G_W
    state[1] = state[1] + state[2] * dt + 0.5 * acc * dt * dt
    state[2] = state[2] + acc * dt
    state[3] = quat_mul_exp_single(state[3], (w_m - state[4]) * dt)
    state[0] = t


def _usable_reference(z: RangeMeasurement) -> bool:
    """A ``tdoa`` row's reference is finite with a positive σ (other kinds have none; its row in the graph needs
    a weight, as the ESKF's); a row without a reference is malformed."""
    if z.kind != "tdoa":
        return True
    if z.p_WA_ref is None or z.ref_id is None:
        raise ValueError(f"tdoa range at t={z.t:.6f} s (BS {z.bs_id}) has no reference BS (ref_id, p_WA_ref)")
    return math.isfinite(z.sigma_ref) and z.sigma_ref > 0 and bool(np.all(np.isfinite(z.p_WA_ref)))


def clock_process_factor(keys: tuple[int, int, int, int], F: np.ndarray, Q: np.ndarray, x_i: np.ndarray,
                         x_j: np.ndarray):
    """The two-state clock process from clock node i to j (``keys``: C(i), D(i), C(j), D(j)): error
    r = x_j − F x_i, x = [offset [s], drift [s/s]], whitened by the process noise's full 2×2 covariance ``Q``.

    r is linear (Jacobian J = [−F | I]), so its Gaussian, information JᵀQ⁻¹J, is exact at any point: a
    ``LinearContainerFactor`` holds it, linearized at (``x_i``, ``x_j``), where the solver starts (small deltas:
    no cancellation on 1 ms offsets), and shifts its linear and constant terms exactly to wherever GTSAM
    linearizes it (iSAM2, the fixed-lag smoother's marginalization, a batch solve). The offsets stay plain
    doubles, as ``PseudorangeFactorArm`` needs. The bindings build Gaussian factors of at most 3 keys and GTSAM
    finds no square root of this rank-2 information, so it is a ``HessianFactor`` summed from 3-key pieces (each
    block once: exact). Q enters as its inverse: ``noiseModel.Gaussian.Covariance`` would make this Q diagonal
    (its test drops off-diagonals under 1e-9 absolute), as it did in the Python ``CustomFactor`` this replaces.
    """
    import gtsam

    jac = np.hstack([-np.asarray(F, float), np.eye(2)])
    info = np.linalg.inv(np.asarray(Q, float))
    r0 = np.asarray(x_j, float) - np.asarray(F, float) @ np.asarray(x_i, float)
    G, g, f = jac.T @ info @ jac, -jac.T @ info @ r0, float(r0 @ info @ r0)  # E(δ) = ½(δᵀGδ − 2δᵀg + f)
    k0, k1, k2, k3 = keys
    z, z0 = np.zeros((1, 1)), np.zeros(1)

    def b(r: int, c: int) -> np.ndarray:
        return G[r:r + 1, c:c + 1]

    pieces = gtsam.GaussianFactorGraph()  # (C(i), D(i), C(j)); D(j) with the first two; D(j) with C(j)
    pieces.add(gtsam.HessianFactor(k0, k1, k2, b(0, 0), b(0, 1), b(0, 2), g[:1], b(1, 1), b(1, 2), g[1:2], b(2, 2),
                                   g[2:3], f))
    pieces.add(gtsam.HessianFactor(k0, k1, k3, z, z, b(0, 3), z0, z, b(1, 3), z0, b(3, 3), g[3:], 0.0))
    pieces.add(gtsam.HessianFactor(k2, k3, z, b(2, 3), z0, z, z0, 0.0))
    point = gtsam.Values()
    for key, value in zip(keys, (*x_i, *x_j), strict=True):
        point.insert(key, float(value))
    return gtsam.LinearContainerFactor(gtsam.HessianFactor(pieces), point)


def tdoa_factors(pose_key: int, clock_key: int | list[int], zs: list[RangeMeasurement]) -> list:
    """One TDoA epoch (the rows ``zs``, one reference) on pose ``pose_key`` as the pseudoranges it differences,
    with a free clock ``clock_key`` [s] of its own (no prior): ``PseudorangeFactorArm`` rows, the reference's
    measured 0 with σ_ref and row j's measured z_j with σ_j. A list of keys gives each row its own (the
    reference's first): the epoch's clock plus the row's gNB bias (``FactorGraph._row_clock``).

    The clock enters every row linearly with the same coefficient c, so eliminating it leaves exactly the
    differences z_j = ρ_j − ρ_ref with their covariance diag(σ_j²) + σ_ref²·11ᵀ, at any linearization point; the
    m + 1 rows determine it. Plain Gaussian rows (see ``GraphConfig.robust``). C++ factors: the Python
    ``CustomFactor`` on the correlated vector they replace was the TDoA graph's cost.
    """
    import gtsam

    rows = [(0.0, zs[0].p_WA_ref, zs[0].sigma_ref)] + [(z.range, z.p_WA, z.sigma) for z in zs]
    keys = clock_key if isinstance(clock_key, list) else [clock_key] * len(rows)
    return [gtsam.PseudorangeFactorArm(pose_key, key, value, np.asarray(p_wa, float), np.zeros(3), 0.0,
                                       gtsam.noiseModel.Isotropic.Sigma(1, sigma))
            for key, (value, p_wa, sigma) in zip(keys, rows, strict=True)]


def clock_sum_factor(row_key: int, clock_key: int, bias_key: int, at: tuple[float, float]):
    """The linear factor row = clock + bias [s] (to ``_SUM_SIGMA_S``), linearized at clock, bias = ``at`` and
    row = their sum: linear, so a ``LinearContainerFactor`` holds it exactly wherever GTSAM relinearizes it."""
    import gtsam

    one = np.ones((1, 1))
    point = gtsam.Values()
    for key, value in ((row_key, at[0] + at[1]), (clock_key, at[0]), (bias_key, at[1])):
        point.insert(key, float(value))
    return gtsam.LinearContainerFactor(
        gtsam.JacobianFactor(row_key, one, clock_key, -one, bias_key, -one, np.zeros(1),
                             gtsam.noiseModel.Isotropic.Sigma(1, _SUM_SIGMA_S)), point)

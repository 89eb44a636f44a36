"""Clocks of an unsynchronized network, and the measurement kinds they make of a radio's ToA ranges.

A deployed UE does not know the network's time. Its clock has an offset b_u and a drift ḃ_u that follow the
two-state oscillator model x = [b, ḃ], x_{k+1} = F x_k + w, F = [[1, T], [0, 1]],
Q = [[S_f·T + S_g·T³/3, S_g·T²/2], [S_g·T²/2, S_g·T]] with S_f = h0/2 and S_g = 2π²·h₋₂ (Brown & Hwang, 4th ed.,
§9.3), and each gNB transmits with its own synchronization error δ_i. A one-way ToA is then a pseudorange
d_i + c·(b_u − δ_i); DL-TDoA differences it against a reference gNB (b_u cancels, δ_i − δ_ref stays); Multi-RTT
combines a downlink and an uplink ToA (both clocks cancel; a processing-delay error per gNB stays). See
``RangeMeasurement.kind`` for the exact models.

Defaults (``ClockModel``) and where they come from:

* oscillator ``tcxo``: the high-quality TCXO's power-law coefficients h0 = 2e-21 s, h₋₂ = 2e-20 1/s (flicker
  h₋₁ left out, as the two-state model does); ``tcxo-low`` (h0 = 2e-19) and ``ocxo`` (2e-25, 6e-25) as
  alternatives. After 1 s the high-quality TCXO's offset has wandered by about 0.11 m (× c).
* the UE's offset at the start: N(0, 1.5 µs), the ±1.5 µs time-error budget of TDD cell phase synchronization
  taken as one σ (``ue_offset0_ns`` fixes it instead, e.g. 1e6 for a clock 1 ms off); its drift: N(0, 100 ppb),
  the ±0.1 ppm a UE's carrier keeps to the received one (TS 25.101 §6.3).
* gNB synchronization: TR 38.855 (Table 6.1.1-1) evaluates a truncated Gaussian with T1 = 0 or 50 ns. The
  default is T1 = 0 (its ideal-sync case), so that the measurement kinds differ by their clock handling alone;
  ``bs_sync_t1_ns = 50`` is its non-ideal case (7.5 m of range per 25 ns). The spread inside [−T1, T1] is not
  published: σ = T1/2 is assumed. ``bs_sync_wander_ns`` adds a random walk [ns/√s] on top.
* RTT: measured every ``rtt_every``-th epoch (the uplink costs a second reference signal), with a constant
  processing-delay error per gNB of σ ``rtt_delay_sigma_ns`` (0 by default: the Rx–Tx timing-error values are
  not published).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np

from ._errors import unknown_name
from ._measurement import MEASUREMENT_KINDS, RangeMeasurement
from ._scenario import SPEED_OF_LIGHT
from ._schema import Spec, check_fields, nonnegative

OSCILLATORS = {"tcxo": (2e-21, 2e-20), "tcxo-low": (2e-19, 2e-20), "ocxo": (2e-25, 6e-25)}
"""Oscillator classes by name: (h0 [s], h₋₂ [1/s]) of the power-law clock model."""


@dataclass(frozen=True, kw_only=True)
class ClockModel:
    """The UE clock and the gNBs' synchronization of a deployment (the module docstring gives the sources).

    Args:
        oscillator: the UE oscillator class (``OSCILLATORS``).
        ue_offset0_ns: the UE clock's offset at t = 0 [ns]; None: drawn from N(0, ``ue_offset0_sigma_ns``).
        ue_offset0_sigma_ns, ue_drift0_sigma_ppb: spreads of the drawn start offset [ns] and drift [ppb].
        bs_sync_t1_ns: T1 [ns]: each gNB's constant synchronization error is N(0, (T1/2)²) truncated to ±T1.
        bs_sync_wander_ns: a random walk on each gNB's error [ns/√s] (0: constant over the run).
        rtt_delay_sigma_ns: each gNB's constant processing-delay error of a round trip [ns].
        rtt_every: a round trip every this many ToA epochs.
        tdoa_reference: the id of the reference BS of ``tdoa``; None: the one closest to the start position.
    """

    oscillator: str = "tcxo"
    ue_offset0_ns: float | None = None
    ue_offset0_sigma_ns: float = 1500.0
    ue_drift0_sigma_ppb: float = 100.0
    bs_sync_t1_ns: float = 0.0
    bs_sync_wander_ns: float = 0.0
    rtt_delay_sigma_ns: float = 0.0
    rtt_every: int = 2
    tdoa_reference: str | None = None

    def __post_init__(self) -> None:
        check_fields(self, CLOCK_OPTIONS)

    @property
    def spectral_densities(self) -> tuple[float, float]:
        """(S_f [s], S_g [1/s]) of the oscillator: the white-frequency and random-walk-frequency densities."""
        h0, h_2 = OSCILLATORS[self.oscillator]
        return h0 / 2.0, 2.0 * math.pi ** 2 * h_2

    @property
    def bs_sync_sigma_ns(self) -> float:
        """The standard deviation of each gNB's synchronization error as drawn [ns]: N(0, (T1/2)²) truncated to ±T1
        has σ·√(1 − 2αφ(α)/(2Φ(α) − 1)) at α = 2, 0.880·T1/2 (what an estimator's bias prior should be)."""
        alpha = 2.0
        pdf = math.exp(-0.5 * alpha ** 2) / math.sqrt(2.0 * math.pi)
        return 0.5 * self.bs_sync_t1_ns * math.sqrt(1.0 - 2.0 * alpha * pdf / math.erf(alpha / math.sqrt(2.0)))

    def transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q) of the clock state [offset [s], drift [s/s]] over ``dt`` [s]."""
        s_f, s_g = self.spectral_densities
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = np.array([[s_f * dt + s_g * dt ** 3 / 3.0, s_g * dt ** 2 / 2.0], [s_g * dt ** 2 / 2.0, s_g * dt]])
        return F, Q


CLOCK_OPTIONS: Mapping[str, Spec] = MappingProxyType({
    "oscillator": Spec(str, choices=tuple(OSCILLATORS)),
    "ue_offset0_ns": Spec(float, -1e12, 1e12, optional=True, unit="ns"),
    **{name: nonnegative("ns", 1e9) for name in ("ue_offset0_sigma_ns", "bs_sync_t1_ns", "rtt_delay_sigma_ns")},
    "ue_drift0_sigma_ppb": nonnegative("ppb", 1e9), "bs_sync_wander_ns": nonnegative("ns/√s", 1e9),
    "rtt_every": Spec(int, 1, 1000), "tdoa_reference": Spec(str, optional=True)})
"""``ClockModel``'s fields: types and ranges (the deployment file's ``[clock]`` table is checked by them too)."""


def check_measurement(kind: str) -> str:
    """``kind`` if it is a measurement kind, else an error listing them (with a did-you-mean)."""
    if kind not in MEASUREMENT_KINDS:
        raise unknown_name("measurement", kind, MEASUREMENT_KINDS)
    return kind


class ClockTruth:
    """One run's true clocks: the UE's [offset, drift] and each gNB's synchronization error, advanced in time.

    Every draw comes from ``rng``, in a fixed order (start offset, drift, the gNBs' errors, then the process
    noise of each advance), so the same seed gives the same clocks.
    """

    def __init__(self, model: ClockModel, n_bs: int, rng: np.random.Generator) -> None:
        self.model = model
        self._rng = rng
        offset = (rng.normal(0.0, model.ue_offset0_sigma_ns) if model.ue_offset0_ns is None
                  else float(model.ue_offset0_ns))
        drift = rng.normal(0.0, model.ue_drift0_sigma_ppb)
        self._x = np.array([offset * 1e-9, drift * 1e-9])
        t1 = model.bs_sync_t1_ns
        sync = np.zeros(n_bs)
        if t1 > 0:
            sync = rng.normal(0.0, t1 / 2.0, n_bs)
            while np.any(out := np.abs(sync) > t1):  # truncated to [−T1, T1] by redrawing
                sync[out] = rng.normal(0.0, t1 / 2.0, int(out.sum()))
        self.sync0_s = sync * 1e-9
        self._sync = self.sync0_s.copy()
        self._rtt = rng.normal(0.0, model.rtt_delay_sigma_ns, n_bs) * 1e-9 if model.rtt_delay_sigma_ns > 0 else \
            np.zeros(n_bs)
        self.t = 0.0

    @property
    def rtt_delay_s(self) -> np.ndarray:
        """Each gNB's processing-delay error of a round trip [s]."""
        return self._rtt

    def at(self, t: float) -> tuple[float, float, np.ndarray]:
        """(UE offset [s], UE drift [s/s], the gNBs' sync errors (K,) [s]) at ``t``, not before the last call."""
        dt = t - self.t
        if dt < -1e-12:
            raise ValueError(f"the clock is at t={self.t:.6f} s, asked for t={t:.6f} s (time runs forward)")
        if dt > 0:
            F, Q = self.model.transition(dt)
            self._x = F @ self._x + self._rng.multivariate_normal(np.zeros(2), Q, method="cholesky") \
                if Q[0, 0] > 0 else F @ self._x
            if self.model.bs_sync_wander_ns > 0:
                self._sync = self._sync + self._rng.normal(0.0, self.model.bs_sync_wander_ns * 1e-9 * math.sqrt(dt),
                                                           len(self._sync))
            self.t = t
        return float(self._x[0]), float(self._x[1]), self._sync.copy()


class MeasurementMaker:
    """Turns each epoch's ToA ranges (the radio's, one list per epoch) into ``kind`` measurements.

    Args:
        kind: ``MEASUREMENT_KINDS``; ``toa`` passes the ranges through untouched (and draws nothing).
        model: the deployment's clocks. bs_ids: the deployment's BS ids (for ``tdoa_reference``).
        p_WA: (K, 3) the BS antennas. p_start: where the UE starts (the default TDoA reference is the closest).
        rng: the clocks' own stream (not the radio's: ``toa`` runs keep their bytes).
    """

    def __init__(self, kind: str, model: ClockModel, bs_ids: Sequence[str], p_WA: np.ndarray, p_start: np.ndarray,
                 rng: np.random.Generator) -> None:
        self.kind = check_measurement(kind)
        self.model = model
        self.clock = ClockTruth(model, len(bs_ids), rng) if kind != "toa" else None
        self.p_WA = np.asarray(p_WA, float)
        self._rng = rng
        if model.tdoa_reference is not None:
            if model.tdoa_reference not in bs_ids:
                raise unknown_name("clock.tdoa_reference BS", model.tdoa_reference, bs_ids)
            self.reference = list(bs_ids).index(model.tdoa_reference)
        else:
            self.reference = int(np.argmin(np.linalg.norm(np.asarray(p_WA, float) - np.asarray(p_start, float),
                                                          axis=1)))
        self._epoch = 0
        self.log: list[tuple[float, float, float]] = []  # per epoch measured: (t, UE offset [s], drift [s/s])
        self._clocks: dict[float, tuple[float, np.ndarray]] = {}  # per epoch: (UE offset, the gNBs' sync errors) [s]

    def _advance(self, t: float) -> tuple[float, np.ndarray]:
        """The clocks at epoch ``t`` (advanced to it once; a second call for ``t`` returns what the first drew)."""
        if t not in self._clocks:
            b, drift, sync = self.clock.at(t)
            self.log.append((t, b, drift))
            self._clocks[t] = (b, sync)
        return self._clocks[t]

    def offsets_m(self, t: float) -> np.ndarray | None:
        """(K,) what the clocks add to each BS's one-way ToA at epoch ``t``, c·(b_u − δ_i) [m], for a radio to put
        in before its sample grid (the UE samples on its own clock); None for ``toa`` (nothing drawn)."""
        if self.kind == "toa":
            return None
        b, sync = self._advance(t)
        return SPEED_OF_LIGHT * (b - sync)

    def __call__(self, zs: list[RangeMeasurement], true_m: Sequence[float] | None = None, *,
                 clocked: bool = False) -> list[RangeMeasurement]:
        """The epoch's measurements from its ToA ranges ``zs`` (one time); ``true_m``: the true distance per BS
        row (``rtt`` needs it for its uplink). ``clocked``: the radio has put ``offsets_m`` of this epoch into the
        ranges already (before its grid); else the clock terms are added to them here."""
        if self.kind == "toa" or not zs:
            return zs
        epoch, self._epoch = self._epoch, self._epoch + 1
        b, sync = self._advance(zs[0].t)
        c = SPEED_OF_LIGHT
        if self.kind == "rtt":
            if epoch % self.model.rtt_every:
                return []
            if true_m is None:
                raise ValueError("rtt measurements need the epoch's true distances (true_m)")
            up = self._rng.normal(0.0, 1.0, len(zs))  # the uplink ToA's error, as the downlink's σ declares
            down = [z.range - c * (b - sync[z.bs_id]) if clocked else z.range for z in zs]  # the clocks cancel
            return [replace(z, range=0.5 * (dl + true_m[z.bs_id] + z.sigma * u) + 0.5 * c *
                            self.clock.rtt_delay_s[z.bs_id], sigma=z.sigma / math.sqrt(2.0), quantization_m=0.0,
                            kind="rtt") for z, dl, u in zip(zs, down, up, strict=True)]
        # a radio that sampled on the UE's clock (``clocked``) keeps its cell: d + c·(b − δ_i) lies in it
        pr = [replace(z, kind="pseudorange") if clocked else
              replace(z, range=z.range + c * (b - sync[z.bs_id]), quantization_m=0.0, kind="pseudorange") for z in zs]
        if self.kind == "pseudorange":
            return pr
        ref = next((z for z in pr if z.bs_id == self.reference), None)
        if ref is None:  # the reference gave no range this epoch: the first that did stands in
            ref = pr[0]
        return [replace(z, range=z.range - ref.range, kind="tdoa", ref_id=ref.bs_id, p_WA_ref=ref.p_WA,
                        sigma_ref=ref.sigma, quantization_m=0.0) for z in pr if z is not ref]  # (no cell: a difference)

    def clock_term_m(self, z: RangeMeasurement) -> float:
        """What the clocks add to row ``z``'s noise-free value beyond ‖p − p_WA‖ (− ‖p − p_WA,ref‖ for tdoa) [m]:
        c·(b_u − δ_i) for a pseudorange, −c·(δ_i − δ_ref) for a difference, the processing delay for rtt."""
        if z.kind == "toa":
            return 0.0
        if z.kind == "rtt":
            return 0.5 * SPEED_OF_LIGHT * float(self.clock.rtt_delay_s[z.bs_id])
        b, sync = self._clocks[z.t]
        if z.kind == "tdoa":
            return -SPEED_OF_LIGHT * float(sync[z.bs_id] - sync[z.ref_id])
        return SPEED_OF_LIGHT * (b - float(sync[z.bs_id]))

    def summary(self) -> dict:
        """The drawn clocks for a result's JSON (None for ``toa``)."""
        if self.clock is None:
            return {"measurement": self.kind}
        log = np.array(self.log).reshape(-1, 3)
        return {"measurement": self.kind, "oscillator": self.model.oscillator,
                "ue_offset0_ns": float(log[0, 1] * 1e9) if len(log) else None,
                "ue_drift0_ppb": float(log[0, 2] * 1e9) if len(log) else None,
                "bs_sync_ns": (self.clock.sync0_s * 1e9).tolist(),
                "tdoa_reference": self.reference if self.kind == "tdoa" else None}


def clock_truth_at(log: list[tuple[float, float, float]], t: np.ndarray) -> np.ndarray:
    """The UE clock offset [s] of a ``MeasurementMaker.log`` at times ``t``, linear in between."""
    arr = np.array(log).reshape(-1, 3)
    return np.interp(np.asarray(t, float), arr[:, 0], arr[:, 1])

"""The range message every radio model emits and every estimator consumes."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

MEASUREMENT_KINDS = ("toa", "pseudorange", "tdoa", "rtt")
"""What a ``RangeMeasurement`` can measure (its ``kind``; see there)."""


@dataclass(frozen=True, slots=True)
class ToaDiagnostics:
    """What the signal-level receiver saw, for outlier handling downstream.

    Args:
        peak_index: index of the detected peak on the detector's (oversampled) delay grid.
        first_to_max: amplitude of the detected first peak over the strongest one (1: the LOS is the
            strongest path; small: a weak first path, where late outliers come from).
        snr_db: per-RE SNR of the strongest path estimated from the CIR [dB].
        sigma_floor: the range's σ is the detector's sub-sample resolution (it interpolates its peak), not its
            error: multipath scatters the range beyond it (the ESKF's ``robust_ranges`` learns by how much).
    """

    peak_index: int
    first_to_max: float
    snr_db: float
    sigma_floor: bool = False


def flag_los(ranges: list, loss_db) -> list:
    """``ranges`` (time, then BS order; every BS at each epoch) with the line-of-sight flag of their link's
    penetration loss ``loss_db`` (epochs, K) [dB] (0: line of sight); the ranges as they are for None."""
    if loss_db is None:
        return ranges
    loss = np.asarray(loss_db, float).reshape(-1, np.shape(loss_db)[-1])
    k = loss.shape[1]
    return [replace(z, los=bool(loss[i // k, z.bs_id] == 0)) for i, z in enumerate(ranges)]


@dataclass(frozen=True, slots=True)
class RangeMeasurement:
    """One range-type measurement from the UE antenna to a base station (``kind``: what it measures).

    Args:
        t: time of the ToA epoch [s].
        bs_id: row of the base station in its layout.
        p_WA: (3,) BS antenna position in W [m].
        range: measured range c·ToA [m].
        sigma: 1-sigma of the range error the model assumes [m].
        diagnostics: receiver diagnostics (signal-level radio only).
        quantization_m: width of the range cell when the error IS a pure integer-sample quantization (the
            ``quantized`` range model sets c/fs), else 0. The true range then lies in range ± quantization_m/2,
            blurred by the remaining noise sqrt(sigma² − quantization_m²/12). The signal-level radio leaves
            it at 0: multipath moves its errors out of the cell (a cell likelihood made an ESKF diverge on
            the industrial channels).
        los: whether the link was in line of sight (truth from the deployment's geometry, for scoring; None: not
            modelled, a site without obstacles). Estimators must not read it (unless an option makes them an oracle).
        kind: what ``range`` measures (``MEASUREMENT_KINDS``), with d_i = ‖p − p_WA‖, the UE clock offset b_u [s],
            BS i's synchronization error δ_i [s] and the radio's error n_i (σ = ``sigma``):

            * ``toa``: d_i + n_i, the UE clock known (the paper's);
            * ``pseudorange``: d_i + c·(b_u − δ_i) + n_i;
            * ``tdoa``: (pseudorange i) − (pseudorange of the reference BS ``ref_id``) = d_i − d_ref − c·(δ_i −
              δ_ref) + n_i − n_ref; all differences of one epoch share the reference's error, so their covariance
              is diag(σ_i²) + σ_ref²·11ᵀ (``sigma_ref``); the reference has no row of its own;
            * ``rtt``: a two-way range, d_i + (the BS's processing-delay error) + the mean of the downlink and
              uplink errors: no clock term.
        ref_id, p_WA_ref, sigma_ref: the reference BS of a ``tdoa`` row (its layout row, antenna position and
            range σ [m]); None / 0 for the other kinds.
    """

    t: float
    bs_id: int
    p_WA: np.ndarray
    range: float
    sigma: float
    diagnostics: ToaDiagnostics | None = None
    quantization_m: float = 0.0
    los: bool | None = None
    kind: str = "toa"
    ref_id: int | None = None
    p_WA_ref: np.ndarray | None = None
    sigma_ref: float = 0.0

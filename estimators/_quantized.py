"""The likelihood of a quantized range and the expectation-propagation sites built on it.

A range that declares ``quantization_m`` (the ``quantized`` model: an integer-sample ToA) says the true
range lies in the cell z ± cell/2, blurred by a small remaining noise. Filters use ``cell_posterior``
to fuse it with a Gaussian prior exactly (moment matching). Smoothers use ``QuantizedSites``: expectation
propagation (EP) replaces each such range by a Gaussian pseudo-measurement (its "site") so that the
smoothed marginal of the range equals its posterior under the cell likelihood given all other data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from toa5g.radio import RangeMeasurement

MIN_CELL_MASS = 1e-3
"""Below this prior probability of the measured cell the range is fused as a Gaussian (and gated) instead."""


def cell_posterior(m: float, P: float, z: float, cell: float, sigma_t: float) -> tuple[float, float] | None:
    """Mean and variance of a range with prior N(m, P) given that range + N(0, sigma_t²) lies in z ± cell/2.

    With τ² = P + σ_t², α, β the cell edges standardized by τ and Z = Φ(β) − Φ(α):
    E = m + (P/τ)(φ(α) − φ(β))/Z and V = P − (P²/τ²)[((φ(α) − φ(β))/Z)² − (αφ(α) − βφ(β))/Z].
    None when the cell is implausible under the prior (Z < MIN_CELL_MASS): the caller falls back to a Gaussian.
    """
    tau = math.sqrt(P + sigma_t ** 2)
    alpha, beta = (z - 0.5 * cell - m) / tau, (z + 0.5 * cell - m) / tau
    mass = 0.5 * (math.erf(beta / math.sqrt(2.0)) - math.erf(alpha / math.sqrt(2.0)))
    if mass < MIN_CELL_MASS:
        return None
    pa, pb = math.exp(-0.5 * alpha * alpha), math.exp(-0.5 * beta * beta)
    pa, pb = pa / math.sqrt(2.0 * math.pi), pb / math.sqrt(2.0 * math.pi)
    ratio = (pa - pb) / mass
    mean = m + P / tau * ratio
    var = P - (P * P / (tau * tau)) * (ratio * ratio - (alpha * pa - beta * pb) / mass)
    # a cell edge cannot tell more than one Gaussian measurement of the blur: keeps P positive definite
    return mean, min(max(var, P * sigma_t ** 2 / (P + sigma_t ** 2)), P)


def implied_site(prior_mean: float, prior_var: float, mean: float, var: float,
                 centre: float) -> tuple[float, float]:
    """The Gaussian site (precision, precision·value) that turns N(prior_mean, prior_var) into N(mean, var).

    When the update told (almost) nothing, a site of 1 km sigma at ``centre`` (the cell centre).
    """
    lam = 1.0 / var - 1.0 / prior_var
    if lam < 1e-6:
        return 1e-6, 1e-6 * centre
    return lam, mean / var - prior_mean / prior_var


def cell_blur_m(z: RangeMeasurement, floor_m: float) -> float:
    """The noise left inside the cell: sqrt(σ² − cell²/12), at least ``floor_m``."""
    return max(math.sqrt(max(z.sigma ** 2 - z.quantization_m ** 2 / 12.0, 0.0)), floor_m)


def range_marginals(p_W: np.ndarray, cov_p: np.ndarray, p_wa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of ranges ‖p − p_WA‖ for positions ``p_W`` (N, 3) with covariances ``cov_p``
    (N, 3, 3), linearized at the positions: (distance, uᵀ Σ u) with u the unit direction from the BS."""
    diff = np.asarray(p_W, float) - np.asarray(p_wa, float)
    dist = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(dist, 1e-9)[:, None]
    return dist, np.einsum("ni,nij,nj->n", u, cov_p, u)


class QuantizedSites:
    """Gaussian EP sites for a run's ranges; non-quantized ranges keep their own Gaussian.

    Start: every site is the range itself with its sigma (the plain Gaussian smoother), or the natural
    parameters (precision, precision·range) given as ``start``. ``update`` takes
    the smoothed marginal N(mean, var) of every range under the current sites and moves each quantized
    site towards cavity-times-cell moment matching, damped by ``damping`` in natural parameters.
    """

    def __init__(self, ranges: Sequence[RangeMeasurement], floor_m: float, damping: float,
                 start: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.z = np.array([m.range for m in ranges], float)
        self.cell = np.array([m.quantization_m for m in ranges], float)
        self.blur = np.array([cell_blur_m(m, floor_m) for m in ranges])
        if start is None:
            sig2 = np.array([m.sigma ** 2 for m in ranges], float)
            start = 1.0 / sig2, self.z / sig2
        # natural parameters (precision, precision·mean)
        self.lam, self.nu = np.array(start[0], float), np.array(start[1], float)
        self.damping = damping

    @classmethod
    def from_arrays(cls, z: np.ndarray, cell: np.ndarray, blur: np.ndarray, lam: np.ndarray, nu: np.ndarray,
                    damping: float) -> QuantizedSites:
        """Sites over ranges given as arrays (value, cell width, blur) with the natural parameters ``lam``, ``nu``
        (moved in place by ``update``)."""
        sites = cls.__new__(cls)
        sites.z, sites.cell, sites.blur = (np.asarray(a, float) for a in (z, cell, blur))
        sites.lam, sites.nu, sites.damping = lam, nu, damping
        return sites

    def measurements(self) -> tuple[np.ndarray, np.ndarray]:
        """(range, sigma) of each site."""
        return self.nu / self.lam, 1.0 / np.sqrt(self.lam)

    def update(self, mean: np.ndarray, var: np.ndarray) -> None:
        """One EP pass from the smoothed range marginals under the current sites."""
        lam_cav = 1.0 / var - self.lam
        eta = self.damping
        for j in np.flatnonzero((self.cell > 0) & (lam_cav > 1e-12)):
            v_c = 1.0 / lam_cav[j]
            m_c = v_c * (mean[j] / var[j] - self.nu[j])
            tilted = cell_posterior(m_c, v_c, self.z[j], self.cell[j], self.blur[j])
            if tilted is None:
                continue  # the cell is implausible given everything else: keep the old site
            m_t, v_t = tilted
            lam_new = max(1.0 / v_t - 1.0 / v_c, 1e-6)  # ≥ 1e-6: a site of at most 1 km sigma
            self.lam[j] = (1.0 - eta) * self.lam[j] + eta * lam_new
            self.nu[j] = (1.0 - eta) * self.nu[j] + eta * (m_t / v_t - m_c / v_c)
